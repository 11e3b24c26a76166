"""Gradients through whole runs (jaxdem.grad) against central finite differences, float64.

One small bonded sample (FCC lattice, 63 spheres, 240 bonds) between z platens closing
at a constant speed, lateral faces free, local damping 0.7 smoothed with kappa = 1. All
cases share two compiled functions (one objective, one run length, one set of names)
plus one long run for the exploding case, so the module takes about a minute and a half.
"""
from __future__ import annotations

import numpy as np
import pytest

import jaxdem  # noqa: F401  (enables float64)
from jaxdem import genesis, grad
from jaxdem.bench import uniaxial_platens
from jaxdem.params import MicroParams
from jaxdem.timestep import critical_timestep

N_RECORDS, RECORD_EVERY = 12, 50  # 600 steps
NAMES = grad.DEFAULT_NAMES + ("bond_strength_mean",)
PEAK = grad.peak_axial_stress(0.0)  # the max itself; monotonic elastic loading: the last record


@pytest.fixture(scope="module")
def sample():
    return grad.lattice_sample(2, seed=0, radius_spread=0.02, jitter=0.01)


def scene(sample, strength_mean, platen_speed):
    """(params, state, dt): bond strengths N(mean, (mean/4)^2), platens at +-speed m/s."""
    p = MicroParams(bond_strength_mean=strength_mean, bond_strength_std=0.25 * strength_mean, friction=0.5)
    st = uniaxial_platens(genesis.to_state(sample, p), platen_speed)
    dt = 0.5 * critical_timestep(st, p.model(1.0))
    return p, st, dt


def test_bad_names_and_options_are_rejected(sample):
    p, st, dt = scene(sample, 1e12, 0.05)
    with pytest.raises(ValueError, match="unknown micro-parameter 'E'"):
        grad.micro_gradient(st, p, PEAK, 2, 2, dt, names=("E",))
    with pytest.raises(ValueError, match="dt = -1"):
        grad.micro_gradient(st, p, PEAK, 2, 2, -1.0)
    with pytest.raises(ValueError, match="bond_strength_std"):
        grad.micro_gradient(st, MicroParams(bond_strength_std=0.0), PEAK, 2, 2, dt, names=("bond_strength_mean",))
    with pytest.raises(ValueError, match="on_bad"):
        grad.micro_gradient(st, p, PEAK, 2, 2, dt, on_bad="loud")


def test_elastic_gradient_matches_central_differences(sample):
    """Unbreakable bonds: reverse mode through 600 steps equals central differences.

    Measured relative errors: below 1e-5 for E_c, Ebar_c, k_ratio_bar, lambda_bar and the
    strength (0 both ways: nothing breaks); k_ratio and mu change the stress by 3e-4 and
    5e-5 per unit log change, so their differences need a larger step (1e-4) to rise
    above round-off and agree to ~1e-3 and ~1e-2.
    """
    p, st, dt = scene(sample, 1e12, 0.05)
    # Padded neighbour slots and zero shear vectors are present from the first step.
    assert int(np.sum(~np.asarray(st.nlist.valid))) > 0
    r = grad.micro_gradient(st, p, PEAK, N_RECORDS, RECORD_EVERY, dt, names=NAMES, on_bad="raise", verify_step=1e-7)
    assert r.ok and r.finite and r.check < 1e-4  # the directional difference agrees too
    fd = grad.finite_difference(st, p, PEAK, N_RECORDS, RECORD_EVERY, dt, names=NAMES,
                                rel_step={"k_ratio": 1e-4, "friction": 1e-4, **{n: 1e-7 for n in NAMES[:2]},
                                          "k_ratio_bar": 1e-7, "radius_multiplier": 1e-7})
    tol = {"E_c": 1e-4, "Ebar_c": 1e-4, "k_ratio_bar": 1e-4, "radius_multiplier": 1e-4,
           "k_ratio": 5e-3, "friction": 3e-2}
    for name, t in tol.items():
        assert r.gradient[name] == pytest.approx(fd[name], rel=t), name
    assert r.gradient["bond_strength_mean"] == 0.0 and fd["bond_strength_mean"] == 0.0
    # Physics: stiffer contacts and bonds stiffen the sample; the log-sensitivities of the
    # stiffness moduli add up to about 1 (stress ~ modulus x strain at fixed strain).
    assert r.gradient["E_c"] > 0 and r.gradient["Ebar_c"] > 0
    assert 0.8 < r.sensitivity["E_c"] + r.sensitivity["Ebar_c"] < 1.2
    assert r.log_gradient["E_c"] == pytest.approx(p.E_c * r.gradient["E_c"])


def test_smooth_breakage_converges_to_brittle_peak(sample):
    """Weak bonds: the peak axial stress with softening eps tends to the brittle one as eps -> 0,
    from above (a softened bond carries up to (1 + eps) times its brittle load)."""
    p, st, dt = scene(sample, 0.3e6, 0.05)
    brittle = grad.value(st, p, PEAK, N_RECORDS, RECORD_EVERY, dt, names=NAMES, softening=0.0)
    eps = [0.3, 0.1, 0.03, 0.01]
    gap = [grad.value(st, p, PEAK, N_RECORDS, RECORD_EVERY, dt, names=NAMES, softening=e) - brittle for e in eps]
    assert all(g >= 0 for g in gap), gap
    assert all(a > b for a, b in zip(gap, gap[1:])), gap  # monotone convergence
    assert gap[-1] < 0.01 * brittle
    assert gap[0] > 0.03 * brittle  # the softening is not a no-op


def test_peak_gradient_with_softening_is_finite_and_matches_fd(sample):
    """eps = 0.3: d peak / d strength and d peak / d Ebar_c exist and match central
    differences (measured 0.4 % and 0.5 %; the differences themselves move by up to 6 %
    between steps 1e-3 and 1e-5, hence 3 %). Brittle: d peak / d strength is exactly 0 in
    reverse mode (the break is a step function) although the peak depends on it."""
    p, st, dt = scene(sample, 0.3e6, 0.05)
    r = grad.micro_gradient(st, p, PEAK, N_RECORDS, RECORD_EVERY, dt, names=NAMES, softening=0.3, on_bad="raise")
    assert r.finite and all(np.isfinite(list(r.gradient.values())))
    fd = grad.finite_difference(st, p, PEAK, N_RECORDS, RECORD_EVERY, dt, names=NAMES, softening=0.3)
    for name in ("bond_strength_mean", "Ebar_c"):
        assert r.gradient[name] == pytest.approx(fd[name], rel=0.03), name
    assert r.gradient["bond_strength_mean"] > 0  # stronger bonds, higher peak
    brittle = grad.micro_gradient(st, p, PEAK, N_RECORDS, RECORD_EVERY, dt, names=NAMES, softening=0.0)
    assert brittle.gradient["bond_strength_mean"] == 0.0


def test_directional_check_flags_a_gradient_that_misses_the_macroscopic_slope(sample):
    """eps = 1e-3: the gradient is exact for tiny steps but set by single bond failures;
    over a 1 % change of the parameters along it the peak moves differently (measured:
    1.70e4 Pa per unit ln p by AD, 2.02e4 Pa by the difference, mismatch 0.16 against the
    default tolerance 0.1), and the report's directional check says so."""
    p, st, dt = scene(sample, 0.3e6, 0.05)
    with pytest.warns(RuntimeWarning, match="disagrees with a finite difference"):
        r = grad.micro_gradient(st, p, PEAK, N_RECORDS, RECORD_EVERY, dt, names=NAMES, softening=1e-3,
                                verify_step=1e-2)
    assert r.finite and not r.ok and r.check > 0.1
    with pytest.raises(grad.GradientError, match="disagrees"):
        r.raise_if_bad()


def test_exploding_gradient_through_long_failure_is_reported(sample):
    """A long run far through failure with eps -> 0: the gradient of the final axial stress
    blows up; the report says so (warns, or raises with on_bad='raise') instead of
    returning it silently."""
    p, st, dt = scene(sample, 0.3e6, 0.2)
    with pytest.warns(RuntimeWarning, match="exploding gradient"):
        r = grad.micro_gradient(st, p, grad.axial_stress, 20, 150, dt, names=NAMES, softening=1e-3)
    assert not r.ok and max(r.sensitivity.values()) > 1e3
    with pytest.raises(grad.GradientError, match="exploding gradient"):
        r.raise_if_bad()
