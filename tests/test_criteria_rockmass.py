"""Rock mass criteria (Eqs. 5-15): limits, reductions between forms, Eq. 15, hand-computed values."""
import math

import jax
import numpy as np
import pytest

from criteria import rockmass as rm

SC = 5.64e6
S2 = np.array([0.0, 1.1e6, 2.3e6, 4.0e6])
S3 = np.array([0.0, 0.0, 1.1e6, 2.3e6])

ALL = {
    "kulatilake2006": lambda F22, F33, s2, s3, **k: rm.kulatilake2006(F22, s2, SC, 0.6, 2.0, 0.7, **k),
    "he2016": lambda F22, F33, s2, s3, **k: rm.he2016(F22, F33, s2, s3, SC, 0.6, 2.0, 0.7, 1.5, 0.4, **k),
    "eq10": lambda F22, F33, s2, s3, **k: rm.eq10(F22, F33, s2, s3, SC, 0.6, 2.0, 0.7, 0.4, 1.5, 0.4, **k),
    "eq11": lambda F22, F33, s2, s3, **k: rm.eq11(F22, F33, s2, s3, SC, 0.5, 0.9, 0.3, 1.2, **k),
    "eq13": lambda F22, F33, s2, s3, **k: rm.eq13(F22, F33, s2, s3, SC, 0.675, 3.16, 0.6, **k),
    "eq14": lambda F22, F33, s2, s3, **k: rm.eq14(F22, F33, s2, s3, SC, 0.404, 0.972, **k),
}


@pytest.mark.parametrize("name", sorted(ALL))
def test_unjointed_block_has_full_strength(name):
    out = ALL[name](0.0 * S2, 0.0 * S2, S2, S3, sigma_I=np.full(4, 7e6))
    np.testing.assert_array_equal(np.asarray(out.S_r), np.ones(4))
    np.testing.assert_array_equal(np.asarray(out.sigma_J), np.full(4, 7e6))


@pytest.mark.parametrize("name", sorted(ALL))
def test_strength_ratio_between_0_and_1_and_falls_with_joint_intensity(name):
    a = np.asarray(ALL[name](0.5, 0.3, S2, S3).S_r)
    b = np.asarray(ALL[name](1.0, 0.6, S2, S3).S_r)
    assert np.all((a > 0) & (a < 1)) and np.all(b < a)
    assert ALL[name](0.5, 0.3, S2, S3).sigma_J is None


@pytest.mark.parametrize("name", ["eq13", "eq14", "he2016"])
def test_eq15_equal_confinement_depends_on_F22_plus_F33_only(name):
    s = np.array([0.0, 0.7e6, 2.0e6, 3.4e6])
    splits = [(2.0, 0.0), (1.3, 0.7), (0.5, 1.5), (0.0, 2.0)]
    vals = [np.asarray(ALL[name](F22, F33, s, s).S_r) for F22, F33 in splits]
    for v in vals[1:]:
        np.testing.assert_allclose(v, vals[0], rtol=1e-14)
    # ... but not when sigma_2 != sigma_3 (the criterion is not trivially a function of the sum).
    if name != "he2016":
        assert abs(float(ALL[name](2.0, 0.0, 3e6, 1e6).S_r) - float(ALL[name](0.0, 2.0, 3e6, 1e6).S_r)) > 1e-3


def test_eq13_by_hand():
    F22, F33, s2, s3 = 0.7, 0.4, 2.0e6, 1.0e6
    lam, p, q = 0.675, 3.16, 0.6
    expo = lam * (F33 / (p * (s3 / SC) ** q + 1) + F22 / (p * (s2 / SC) ** q + 1))
    out = rm.eq13(F22, F33, s2, s3, SC, lam, p, q, sigma_I=10e6)
    assert float(out.S_r) == pytest.approx(math.exp(-expo), rel=1e-14)
    assert float(out.sigma_J) == pytest.approx(10e6 * math.exp(-expo), rel=1e-14)


def test_eq14_by_hand():
    F22, F33, s2, s3 = 0.7, 0.4, 2.0e6, 1.0e6
    expo = 0.404 * (math.exp(-0.972 * s3 / SC) * F33 + math.exp(-0.972 * s2 / SC) * F22)
    assert float(rm.eq14(F22, F33, s2, s3, SC, 0.404, 0.972).S_r) == pytest.approx(math.exp(-expo), rel=1e-14)


def test_special_cases_reduce_to_each_other():
    F22, F33 = np.array([0.3, 1.2, 0.8, 0.0]), np.array([0.1, 0.5, 0.0, 0.9])
    # Eq. 13 is Eq. 10 with equal coefficients; Eq. 14 is Eq. 11 likewise.
    np.testing.assert_allclose(rm.eq13(F22, F33, S2, S3, SC, 0.6, 2.0, 0.7).S_r,
                               rm.eq10(F22, F33, S2, S3, SC, 0.6, 2.0, 0.7, 0.6, 2.0, 0.7).S_r, rtol=1e-15)
    np.testing.assert_allclose(rm.eq14(F22, F33, S2, S3, SC, 0.4, 0.9).S_r,
                               rm.eq11(F22, F33, S2, S3, SC, 0.4, 0.9, 0.4, 0.9).S_r, rtol=1e-15)
    # He 2016 with F33 = 0 and p3 = 0 is Kulatilake 2006.
    np.testing.assert_allclose(rm.he2016(F22, 0.0, S2, S3, SC, 0.6, 2.0, 0.7, 0.0, 0.4).S_r,
                               rm.kulatilake2006(F22, S2, SC, 0.6, 2.0, 0.7).S_r, rtol=1e-15)
    # The general form with the power-law f is Eq. 10.
    f2 = lambda s: rm.power_decay(s, 0.6, 2.0, 0.7)  # noqa: E731
    f3 = lambda s: rm.power_decay(s, 0.4, 1.5, 0.4)  # noqa: E731
    np.testing.assert_allclose(rm.general(f2, f3, F22, F33, S2, S3, SC).S_r,
                               rm.eq10(F22, F33, S2, S3, SC, 0.6, 2.0, 0.7, 0.4, 1.5, 0.4).S_r, rtol=1e-15)


def test_confinement_raises_the_strength_ratio():
    s = np.linspace(0.0, 5e6, 6)
    for name in ("eq13", "eq14", "eq10", "eq11", "he2016"):
        v = np.asarray(ALL[name](0.8, 0.5, s + 1e6, s).S_r)
        assert np.all(np.diff(v) > 0), name


def test_gradients_finite_at_zero_confinement():
    g = jax.grad(lambda t: rm.eq13(0.7, 0.4, 0.0, 0.0, SC, *t).S_r)(np.array([0.675, 3.16, 0.6]))
    assert np.all(np.isfinite(np.asarray(g)))
    assert float(g[2]) == 0.0  # s^q = 0 at s = 0 whatever q
