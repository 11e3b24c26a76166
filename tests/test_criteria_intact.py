"""Intact true-triaxial criteria: uniaxial points, the defining equations at the solution,
agreement with Mohr-Coulomb in triaxial compression, implicit gradients, and fitting."""
import math

import jax
import numpy as np
import pytest

from criteria import data as cd
from criteria import fit
from criteria import intact as it

C, PHI = 2.0e6, math.radians(22.0)
C0 = 2 * C * math.cos(PHI) / (1 - math.sin(PHI))  # Mohr-Coulomb UCS from c and phi
S3 = np.array([0.0, 0.0, 1.0, 1.0, 2.0, 3.0, 3.0]) * 1e6
S2 = np.array([0.0, 2.0, 1.0, 4.0, 6.0, 3.0, 8.0]) * 1e6

CASES = {  # name: (function, params, its own uniaxial strength written out independently)
    "mohr-coulomb": (it.mohr_coulomb, (C, PHI), C0),
    "hoek-brown": (it.hoek_brown, (C0, 10.0), C0),
    "drucker-prager": (it.drucker_prager, (1.0e6, 0.5), 1.0e6 / (1 / math.sqrt(3) - 0.5 / 3)),
    "mogi": (it.mogi, (C0, 0.8), C0),
    "mogi-linear": (it.mogi_linear, (1.0e6, 0.5), 1.0e6 / (math.sqrt(2) / 3 - 0.5 / 2)),
    "lade": (it.modified_lade, (C, PHI), C0),
    "wiebols-cook": (it.wiebols_cook, (C0, PHI), C0),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_uniaxial_point(name):
    f, p, ucs = CASES[name]
    assert float(f(0.0, 0.0, *p)) == pytest.approx(ucs, rel=1e-12)


def _residuals(name, s1, s2, s3):
    """Each criterion's defining equation, written out from docs/model.md §12.2 (zero on the envelope)."""
    J1 = (s1 + s2 + s3) / 3
    sqJ2 = np.sqrt(((s1 - s2) ** 2 + (s1 - s3) ** 2 + (s2 - s3) ** 2) / 6)
    tau = np.sqrt((s1 - s2) ** 2 + (s2 - s3) ** 2 + (s3 - s1) ** 2) / 3
    sm2 = (s1 + s3) / 2
    if name == "drucker-prager":
        return (sqJ2 - (1.0e6 + 0.5 * J1)) / 1e6
    if name == "mogi":
        n = 0.8
        A = (math.sqrt(2) / 3) * C0 / (C0 / 2) ** n  # through the uniaxial point (C0, 0, 0)
        return (tau - A * sm2**n) / 1e6
    if name == "mogi-linear":
        return (tau - (1.0e6 + 0.5 * sm2)) / 1e6
    if name == "lade":
        S = C / math.tan(PHI)
        eta = 4 * math.tan(PHI) ** 2 * (9 - 7 * math.sin(PHI)) / (1 - math.sin(PHI))
        return (s1 + s2 + s3 + 3 * S) ** 3 / ((s1 + S) * (s2 + S) * (s3 + S)) - (27 + eta)
    if name == "wiebols-cook":
        mu, q = math.tan(PHI), math.tan(math.pi / 4 + PHI / 2) ** 2
        C1 = (1 + 0.6 * mu) * C0
        Cc = math.sqrt(27) / (2 * C1 + (q - 1) * s3 - C0) * (
            (C1 + (q - 1) * s3 - C0) / (2 * C1 + (2 * q + 1) * s3 - C0) - (q - 1) / (q + 2))
        B = math.sqrt(3) * (q - 1) / (q + 2) - Cc / 3 * (2 * C0 + (q + 2) * s3)
        A = C0 / math.sqrt(3) - C0 / 3 * B - C0**2 / 9 * Cc
        return (sqJ2 - (A + B * J1 + Cc * J1**2)) / 1e6
    raise KeyError(name)


@pytest.mark.parametrize("name", ["drucker-prager", "mogi", "mogi-linear", "lade", "wiebols-cook"])
def test_solution_satisfies_the_defining_equation(name):
    f, p, _ = CASES[name]
    s1 = np.asarray(f(S2, S3, *p))
    assert np.all(s1 > S2)
    np.testing.assert_allclose(_residuals(name, s1, S2, S3), 0.0, atol=1e-9)


def test_lade_and_wiebols_cook_equal_mohr_coulomb_in_triaxial_compression():
    # Both are calibrated on Mohr-Coulomb for sigma_2 = sigma_3 (Ewy 1999; Zhou 1994).
    s = np.array([0.0, 0.5, 3.0, 20.0]) * 1e6
    for phi in (math.radians(10), PHI, math.radians(35)):
        mc = np.asarray(it.mohr_coulomb(s, s, C, phi))
        np.testing.assert_allclose(it.modified_lade(s, s, C, phi), mc, rtol=1e-10)
        np.testing.assert_allclose(it.wiebols_cook(s, s, float(it.mohr_coulomb_C0(C, phi)), phi), mc, rtol=1e-10)


def test_intermediate_stress_effect():
    s2 = np.linspace(1e6, 5e6, 5)
    assert np.all(np.diff(np.broadcast_to(it.mohr_coulomb(s2, 1e6, C, PHI), s2.shape)) == 0)
    for name in ("mogi", "lade", "wiebols-cook", "drucker-prager"):
        f, p, _ = CASES[name]
        assert np.all(np.diff(np.asarray(f(s2, 1e6, *p))) > 0), name


@pytest.mark.parametrize("name", sorted(CASES))
def test_gradients_match_finite_differences(name):
    f, p, _ = CASES[name]
    p = np.asarray(p, dtype=float)
    g = np.asarray(jax.grad(lambda t: f(3e6, 1e6, *t))(p))
    for i in range(len(p)):
        h = np.zeros_like(p)
        h[i] = 1e-6 * p[i]
        fd = (float(f(3e6, 1e6, *(p + h))) - float(f(3e6, 1e6, *(p - h)))) / (2 * h[i])
        assert g[i] == pytest.approx(fd, rel=1e-5), (name, i)


def test_vectorised_and_jittable():
    out = jax.jit(jax.vmap(lambda a, b: it.modified_lade(a, b, C, PHI)))(S2, S3)
    np.testing.assert_allclose(out, it.modified_lade(S2, S3, C, PHI), rtol=1e-14)


@pytest.mark.parametrize("name", ["drucker-prager", "mogi", "mogi-linear", "lade", "wiebols-cook"])
def test_biaxial_strength_lies_on_the_envelope(name):
    # The biaxial strength s puts (s, s, sigma_3) on the envelope: the defining equation holds there.
    f, p, _ = CASES[name]
    s3 = np.array([0.0, 1.0, 3.0]) * 1e6
    sb = np.asarray(f(0.0 * s3, s3, *p, biaxial=True))
    assert np.all(sb > s3)
    np.testing.assert_allclose(_residuals(name, sb, sb, s3), 0.0, atol=1e-9)
    # ... and it is at least the uniaxial-path strength at sigma_2 = sigma_3 (intermediate-stress effect).
    assert np.all(sb >= np.asarray(f(s3, s3, *p)) * (1 - 1e-12))


@pytest.mark.parametrize("name", sorted(CASES))
def test_fit_recovers_its_own_parameters(name):
    # Noise-free data from the criterion itself on a polyaxial grid: the global optimum is the
    # truth (SSE = 0), so a converged fit must find it to a small multiple of the solver precision.
    f, p, _ = CASES[name]
    s3 = np.repeat([0.0, 1.0, 2.0, 3.0], 4) * 1e6
    s2 = s3 + np.tile([0.0, 1.0, 2.5, 4.0], 4) * 1e6
    d = cd.make(np.asarray(f(s2, s3, *p)), s2, s3)
    r = fit.fit_gd(it.CRITERIA[name], d, starts=4, steps=600)
    np.testing.assert_allclose(r.theta, p, rtol=1e-5)
    assert r.r2 == pytest.approx(1.0, abs=1e-10)


def test_sigma_I_from_a_fitted_criterion():
    theta = np.array([C, PHI])
    np.testing.assert_allclose(it.sigma_I("lade", theta, S2, S3), it.modified_lade(S2, S3, C, PHI), rtol=1e-15)
    with pytest.raises(ValueError, match="'lade2' is not one of"):
        it.sigma_I("lade2", theta, S2, S3)
    with pytest.raises(ValueError, match="expected 2 coefficients"):
        it.sigma_I("lade", [1.0, 2.0, 3.0], S2, S3)


def test_mohr_coulomb_c_phi_inverts_C0_and_q():
    c, phi = 1.7e6, np.radians(37.0)
    C0 = float(it.mohr_coulomb_C0(c, phi))
    q = (1 + np.sin(phi)) / (1 - np.sin(phi))
    c2, phi2 = it.mohr_coulomb_c_phi(C0, q)
    assert float(c2) == pytest.approx(c, rel=1e-12) and float(phi2) == pytest.approx(phi, rel=1e-12)
