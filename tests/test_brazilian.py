"""Brazilian test: the formula, the stop criterion on synthetic curves, the jaws, a small disc."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import jaxdem  # noqa: F401  (float64)
from jaxdem.io import load_sample
from jaxdem.sample import Sample
from jaxdem.lab.brazilian import (BRAZILIAN_CONFIRM_STRAIN, ISRM_CONTACT_ARC_DEG, JAW_MIN_PARTICLES, JAW_SPAN_DIAMETERS,
                                  isrm_disc, isrm_jaw_arc_deg, jaw_members)
from jaxdem.lab.measure import brazilian_tensile
from jaxdem.lab.registry import run_test
from jaxdem.lab.samples import disc_sample
from jaxdem.lab.stages import PostPeak, post_peak_update

DATA = Path(__file__).parent / "data" / "cube_N300_seed0.h5"


@pytest.fixture(scope="module")
def sample():
    return load_sample(DATA)


def _stop_row(end: PostPeak, load, strain, cracks) -> int | None:
    info: dict = {}
    for k, (s, e, c) in enumerate(zip(load, strain, cracks)):
        if post_peak_update(end, info, float(s), float(e), int(c)):
            return k
    return None


def _seating_then_split():
    """A disc curve: rise to 1 MPa at 0.2 %, a local crushing drop to 0.5 MPa (bonds at a
    contact break), recovery, the split at 2 MPa at 0.6 %, then 0.1 MPa residual."""
    e = np.arange(0, 0.012, 1e-5)
    s = np.where(e < 0.002, e / 0.002, 0.0)
    s = np.where((e >= 0.002) & (e < 0.0025), 0.5, s)  # local drop, lasts 0.05 % strain
    s = np.where((e >= 0.0025) & (e < 0.006), 0.5 + 1.5 * (e - 0.0025) / 0.0035, s)
    s = np.where(e >= 0.006, 0.1, s) * 1e6
    cracks = np.where(e < 0.002, 0, np.where(e < 0.006, 5, 100))
    return s, e, cracks


def test_post_peak_stops_after_the_split_not_at_a_local_drop():
    s, e, c = _seating_then_split()
    # The cube criterion (no confirmation) stops at the first row of the local drop.
    k0 = _stop_row(PostPeak(drop_to=0.8, strain_limit=0.03), s, e, c)
    assert e[k0] == pytest.approx(0.002)
    # The Brazilian one rides through it and stops 0.2 % past the split.
    k = _stop_row(PostPeak(drop_to=0.8, strain_limit=0.03, confirm_strain=BRAZILIAN_CONFIRM_STRAIN), s, e, c)
    assert e[k] == pytest.approx(0.006 + BRAZILIAN_CONFIRM_STRAIN, abs=1.5e-5)
    assert s[: k + 1].max() == pytest.approx(2e6, rel=1e-2)
    # A drop before any bond broke (seating) never counts, and a curve that never drops
    # runs to the strain limit.
    assert _stop_row(PostPeak(drop_to=0.8, strain_limit=0.01, confirm_strain=0.002), s, e, np.zeros_like(c)) \
        == int(np.argmax(e > 0.01))
    rising = e * 1e9
    assert e[_stop_row(PostPeak(strain_limit=0.005, confirm_strain=0.002), rising, e, np.arange(e.size))] > 0.005


def test_brazilian_formula_and_hondros_arc_by_superposition():
    d, t, p = 0.05, 0.025, 3e4
    assert brazilian_tensile(p, d, t) == pytest.approx(2 * p / (np.pi * d * t), rel=1e-15)
    # Arc loading: superpose diametral point-load pairs dP at angle phi from the load axis;
    # each gives at the centre 2 dP / (pi D t) across its line and -6 dP / (pi D t) along it
    # (Timoshenko & Goodier). Radial pressure q over |phi| <= alpha, resultant P along z.
    for arc in (10.0, 20.0, 40.0):
        a = np.radians(arc) / 2
        phi = np.linspace(-a, a, 20001)
        w = np.cos(phi)  # radial pressure, uniform: dP ~ dphi; z-resultant ~ cos(phi) dphi
        q = p / np.trapezoid(w, phi)
        sxx = np.trapezoid(2 * q / (np.pi * d * t) * (np.cos(phi) ** 2 - 3 * np.sin(phi) ** 2), phi)
        assert brazilian_tensile(p, d, t, arc) == pytest.approx(sxx, rel=1e-8)
    assert brazilian_tensile(p, d, t, 20.0) / brazilian_tensile(p, d, t) == pytest.approx(0.9645, abs=1e-4)


def test_jaws_are_the_outer_layer_of_the_loaded_arcs(sample):
    disc, d, t = disc_sample(sample)
    arc = 40.0
    m = jaw_members(disc, d, arc)
    c = 0.5 * (disc.box_lo + disc.box_hi)
    x = disc.pos - c
    polar = np.degrees(np.arctan2(np.abs(x[:, 0]), np.abs(x[:, 2])))
    rim = np.hypot(x[:, 0], x[:, 2]) + disc.radius
    for g, sign in ((0, -1), (1, 1)):
        sel = m == g
        assert sel.sum() >= 3
        assert np.all(np.sign(x[sel, 2]) == sign) and np.all(polar[sel] <= arc / 2)
        assert np.all(rim[sel] >= d / 2 - 2 * disc.radius.mean())
    # Every outer particle of the arcs is in a jaw: the jaw fits the whole rough surface.
    outer = (rim >= d / 2 - 2 * disc.radius.mean()) & (polar <= arc / 2)
    assert np.array_equal(outer, m >= 0)
    # A wider arc holds more particles; an arc of no width is refused.
    assert (jaw_members(disc, d, 60.0) >= 0).sum() > (m >= 0).sum()
    with pytest.raises(ValueError, match="jaw arc"):
        jaw_members(disc, d, 0.0)


def test_small_disc_splits_along_the_loaded_diameter(sample):
    """127-particle disc (t/D = 1) between 60 deg jaws at 1 /s (speed; the value is not converged):
    the test ends on its criterion after the load dropped for good, and the cracks up to
    the peak lie along the loaded diameter (a split, not crushing at the jaws, which
    would put them at |z| ~ R)."""
    r = run_test("brazilian", sample, strain_rate=1.0, thickness_ratio=1.0, jaw_arc_deg=60.0)
    s = r.summary
    rows = r.stages[-1].rows
    f, e = rows["jaw_force_N"], rows["jaw_strain"]
    assert s["loading_ended_by"] == "criterion" and e[-1] < 0.03
    # The jaws' load fills the z columns that plots and result files read.
    assert np.array_equal(rows["force_N"][:, 2], f) and np.array_equal(rows["wall_strain"][:, 2], e)
    assert np.allclose(rows["stress_Pa"][:, 2], 2 * f / (np.pi * s["disc_D_m"] * s["disc_t_m"]), rtol=1e-12)
    kp = int(np.argmax(f))
    d, t = s["disc_D_m"], s["disc_t_m"]
    assert s["peak_force_N"] == f[kp]
    assert s["hondros_centre_MPa"] == pytest.approx(brazilian_tensile(f[kp], d, t, s["jaw_arc_deg"]) / 1e6,
                                                    rel=1e-12)
    assert s["peak_MPa"] == pytest.approx(2 * f[kp] / (np.pi * d * t) / 1e6, rel=1e-12)
    assert s["disc_t_over_D"] == pytest.approx(1.0, abs=2e-3)
    # Stopped because the load stayed below 0.8 x peak for the confirmation strain.
    low = f < 0.8 * f[kp]
    k0 = len(low) - np.argmax(~low[::-1])  # first row of the final low run
    assert k0 > kp and e[-1] - e[k0] >= BRAZILIAN_CONFIRM_STRAIN - 1e-12
    h = r.state.bonds.history
    bs, bp = np.asarray(h.break_step), np.asarray(h.break_position)
    pre = (bs >= 0) & (bs <= rows["step"][kp])
    c = 0.5 * (sample.box_lo + sample.box_hi)
    radius = s["disc_D_m"] / 2
    assert pre.sum() >= 3
    assert np.mean(np.abs(bp[pre, 0] - c[0]) < 0.4 * radius) >= 0.8
    assert np.mean(np.abs(bp[pre, 2] - c[2]) < 0.8 * radius) >= 0.8
    assert s["cracks_tensile"] > s["cracks_shear"]


def test_isrm_disc_has_t_over_d_one_half_and_bad_ratios_are_refused(sample):
    disc, d, t = isrm_disc(sample)
    assert d == pytest.approx(sample.box_hi[0] - sample.box_lo[0], rel=1e-12) and t == pytest.approx(0.5 * d, rel=1e-12)
    x = disc.pos - 0.5 * (sample.box_lo + sample.box_hi)
    assert np.all(np.abs(x[:, 1]) + disc.radius <= t / 2 + 1e-12)  # wholly inside the thickness
    assert np.all(np.hypot(x[:, 0], x[:, 2]) + disc.radius <= d / 2 + 1e-12)
    assert disc.n_particles < isrm_disc(sample, 1.0)[0].n_particles
    for bad in (0.0, -0.5, 1.5, float("nan")):
        with pytest.raises(ValueError, match="t/D"):
            isrm_disc(sample, bad)
    with pytest.raises(ValueError, match="jaw_arc_deg"):
        run_test("brazilian", sample, jaw_arc_deg="wide")


def _ring(step_deg: float, r: float, d: float = 0.16) -> Sample:
    """Particles of radius r on the rim of a disc of diameter d (axis y), every step_deg."""
    phi = np.radians(np.arange(0, 360, step_deg))
    rho = d / 2 - r
    pos = np.stack([rho * np.sin(phi), np.zeros_like(phi), rho * np.cos(phi)], 1)
    return Sample(pos=pos, radius=np.full(phi.size, r), box_lo=np.full(3, -d / 2), box_hi=np.full(3, d / 2),
                  bond_i=np.zeros(0, np.int32), bond_j=np.zeros(0, np.int32), bond_score=np.zeros(0), seed=0)


def test_isrm_jaw_arc_is_ten_degrees_or_the_resolution_limit(sample):
    d = 0.16
    # Fine rim (a particle every 1 deg, 1 mm radius): the ISRM contact arc of 10 deg.
    assert isrm_jaw_arc_deg(_ring(1.0, 1e-3), d) == ISRM_CONTACT_ARC_DEG
    # Coarser particles (8 mm radius): 2.5 mean diameters along the rim, 2.5 x 16 mm / 80 mm rad.
    assert isrm_jaw_arc_deg(_ring(1.0, 8e-3), d) == pytest.approx(np.degrees(2.5 * 0.016 / 0.08), rel=1e-12)
    # Sparse rim (a particle every 20 deg): widened to hold 3 per jaw (poles at 0 and +-20 deg).
    assert isrm_jaw_arc_deg(_ring(20.0, 1e-3), d) == pytest.approx(40.0, rel=1e-9)
    # The 300-particle cube's t/D = 0.5 disc: the rule's arc holds >= 3 particles per jaw
    # and an arc 1 % narrower does not (it was widened for them), or the arc is the span.
    disc, dd, _ = isrm_disc(sample)
    arc = isrm_jaw_arc_deg(disc, dd)
    span = np.degrees(JAW_SPAN_DIAMETERS * 2 * disc.radius.mean() / (dd / 2))
    m = jaw_members(disc, dd, arc)
    assert np.bincount(m[m >= 0], minlength=2).min() >= JAW_MIN_PARTICLES and arc >= span
    if arc > span:
        with pytest.raises(ValueError, match="particles"):
            jaw_members(disc, dd, 0.99 * arc)


def test_jaw_summary_reports_isrm_2p_over_pi_d_t_and_hondros_beside_it():
    """The summary of a jaw-loaded disc: sigma_t = 2 P / (pi D t) of the recorded peak
    load P, Hondros' centre stress for the arc beside it, t/D from the disc."""
    from jaxdem.lab import brazilian
    from jaxdem.lab.stages import StageResult

    f = np.array([0.0, 4e3, 9e3, 7e3, 2e3])
    rows = {"jaw_force_N": f, "jaw_strain": np.linspace(0, 4e-3, 5), "broken_tensile": np.arange(5),
            "broken_shear": np.zeros(5, int)}
    d, t, arc = 0.163, 0.0815, 29.1
    s = brazilian.summary(StageResult("axial", rows, 5, "criterion"), d, t, arc, [4, 8])
    assert s["peak_force_N"] == 9e3 and s["strain_at_peak"] == pytest.approx(2e-3)
    assert s["peak_MPa"] == pytest.approx(2 * 9e3 / (np.pi * d * t) / 1e6, rel=1e-12)
    a = np.radians(arc) / 2
    assert s["hondros_centre_MPa"] == pytest.approx(s["peak_MPa"] * (np.sin(2 * a) - a) / np.sin(a), rel=1e-12)
    assert s["disc_t_over_D"] == pytest.approx(0.5, rel=1e-12) and "2 P / (pi D t)" in s["tensile_definition"]
    # The test's defaults are the ISRM disc and the ISRM-rule jaws.
    import inspect
    defaults = {k: v.default for k, v in inspect.signature(brazilian.run).parameters.items()}
    assert defaults["thickness_ratio"] == 0.5 and defaults["jaw_arc_deg"] == "isrm"


def test_a_fixed_timestep_above_the_critical_one_is_refused(sample):
    """The Brazilian runs on the lab tests' timestep rule (``TimestepRule.of_run``): a
    fixed dt above the disc's critical timestep is refused before it can blow up."""
    from jaxdem.lab.brazilian import isrm_disc
    from jaxdem.lab.compression import prepare
    from jaxdem.params import MicroParams
    from jaxdem.timestep import TimestepError
    disc, _, _ = isrm_disc(sample, 1.0)
    _, _, dt_crit = prepare(disc, MicroParams(), np.float64, None, 1.0)
    with pytest.raises(TimestepError, match="critical timestep"):
        run_test("brazilian", sample, strain_rate=1.0, thickness_ratio=1.0, jaw_arc_deg=60.0, dt=1.5 * dt_crit)
