"""Macro properties of a parameter set, as in the paper's Table 1.

UCS, E and nu from a uniaxial test, the tensile strength from a Brazilian test, and
cohesion and friction angle from a Mohr-Coulomb fit to the peaks of the uniaxial test
and triaxial tests at sigma_3 = 0.2, 0.4, 0.6 x UCS (the database's confining grid).
"""
from __future__ import annotations

import jax.numpy as jnp

from jaxdem.sample import Sample
from jaxdem.lab import measure
from jaxdem.lab.registry import run_test
from jaxdem.lab.results import LabResult
from jaxdem.params import MicroParams

CONFINEMENT_FRACTIONS = (0.2, 0.4, 0.6)


def macro_properties(sample: Sample, params: MicroParams = MicroParams(), out=None, progress: bool = False,
                     dtype=jnp.float64, **test_kw) -> tuple[dict, list[LabResult]]:
    """Run the tests behind Table 1 and return (properties, the LabResults).

    Properties: UCS_MPa, tensile_MPa, E_GPa, nu, cohesion_MPa, friction_deg (and the
    Mohr-Coulomb C0_MPa, q and the triaxial points used)."""
    uni = run_test("uniaxial", sample, params, out=out, progress=progress, dtype=dtype, **test_kw)
    ucs = uni.summary["peak_MPa"]
    bra = run_test("brazilian", sample, params, out=out, progress=progress, dtype=dtype, **test_kw)
    tri = [run_test("triaxial", sample, params, sigma3_MPa=f * ucs, out=out, progress=progress, dtype=dtype, **test_kw)
           for f in CONFINEMENT_FRACTIONS]
    s3 = [0.0] + [t.summary["sigma3_MPa"] for t in tri]
    s1 = [ucs] + [t.summary["peak_MPa"] for t in tri]
    mc = measure.mohr_coulomb_fit(s3, s1)
    props = {
        "UCS_MPa": ucs, "tensile_MPa": bra.summary["peak_MPa"], "E_GPa": uni.summary["E_GPa"],
        "nu": uni.summary["nu"], "cohesion_MPa": mc["cohesion"], "friction_deg": mc["friction_deg"],
        "C0_MPa": mc["C0"], "q": mc["q"], "triaxial_sigma3_MPa": s3, "triaxial_peak_MPa": s1,
        "particles": sample.n_particles,
    }
    return props, [uni, bra, *tri]
