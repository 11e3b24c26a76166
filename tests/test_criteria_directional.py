"""Directional strength: the lab frame, a single joint set in closed form, optimisation vs brute force."""
import math

import numpy as np
import pytest

from criteria import directional as dr
from criteria.fracture_tensor import LAB_FRAME, fracture_tensor, principal_components
from criteria.joints import JointSet, parse_system, unit_normal
from criteria.rockmass import CRITERIA, eq13

LO, HI = np.zeros(3), np.full(3, 0.16)
SC, S2, S3, SI = 5.64e6, 2.0e6, 1.0e6, 9.0e6
THETA = np.array([0.675, 3.16, 0.6])
EQ13 = CRITERIA["eq13"]


def test_frames_are_orthonormal_and_include_the_lab_frame():
    rng = np.random.default_rng(0)
    Q = np.asarray(dr.loading_frame(*rng.uniform(0, 6.3, (3, 10))))
    np.testing.assert_allclose(Q @ np.swapaxes(Q, -1, -2), np.broadcast_to(np.eye(3), (10, 3, 3)), atol=1e-12)
    lab = np.abs(np.asarray(dr.loading_frame(0.0, math.pi / 2, math.pi / 2)))
    np.testing.assert_allclose(lab, np.asarray(LAB_FRAME), atol=1e-12)


def test_lab_direction_reproduces_the_lab_strength():
    F = fracture_tensor(parse_system("030/30+075/45", 0.042, 3), LO, HI)
    F11, F22, F33 = principal_components(F)
    ref = float(eq13(F22, F33, S2, S3, SC, *THETA, sigma_I=SI).sigma_J)
    got = float(dr.strength(F, EQ13, THETA, S2, S3, SC, SI, 0.0, math.pi / 2, math.pi / 2))
    assert got == pytest.approx(ref, rel=1e-12)


def test_single_set_weakest_and_strongest_directions_in_closed_form():
    # F = c n n^T: the strength depends on c (e2.n)^2 and c (e3.n)^2; f(s3) >= f(s2), so the
    # weakest frame puts sigma_3 along n (sigma_1 in the joint plane), S_r = exp(-c f(s3));
    # sigma_1 along n gives S_r = 1.
    js = JointSet(120.0, 35.0, 0.042, 3)
    F = fracture_tensor(js, LO, HI)
    c = float(np.trace(np.asarray(F)))
    f3 = THETA[0] / (THETA[1] * (S3 / SC) ** THETA[2] + 1)
    w = dr.weakest_direction(F, EQ13, THETA, S2, S3, SC, SI)
    assert w.sigma_J == pytest.approx(SI * math.exp(-c * f3), rel=1e-6)
    n = np.asarray(unit_normal(120.0, 35.0))
    assert abs(w.frame[0] @ n) < 1e-3 and abs(abs(w.frame[2] @ n) - 1) < 1e-6
    # Normal to the joints: full intact strength, whatever psi.
    trend, plunge = math.atan2(-n[0], -n[1]), math.asin(n[2])  # the lower-hemisphere end of the normal
    s = np.asarray(dr.strength(F, EQ13, THETA, S2, S3, SC, SI, trend, plunge, np.linspace(0, 3, 5)))
    np.testing.assert_allclose(s, SI, rtol=1e-9)


def test_weakest_direction_beats_a_dense_brute_force_search():
    F = fracture_tensor(parse_system("030/15+075/45", 0.042, 3), LO, HI)
    T, P, S = np.meshgrid(np.radians(np.arange(0, 360, 3)), np.radians(np.arange(0, 91, 3)),
                          np.radians(np.arange(0, 180, 6)), indexing="ij")
    brute = float(np.min(np.asarray(dr.strength(F, EQ13, THETA, S2, S3, SC, SI, T, P, S))))
    w = dr.weakest_direction(F, EQ13, THETA, S2, S3, SC, SI)
    assert w.sigma_J <= brute * (1 + 1e-9)
    assert w.sigma_J > 0.98 * brute  # a 3-degree grid is within a couple of percent of the optimum
    assert 0 <= w.plunge <= math.pi / 2 + 1e-12


def test_strength_map_shapes_and_trace_bound():
    F = fracture_tensor(parse_system("030/45", 0.042, 3), LO, HI)
    trend, plunge, s = dr.strength_map(F, EQ13, THETA, S2, S3, SC, SI, n_trend=13, n_plunge=5)
    assert s.shape == (5, 13) and trend.shape == (13,) and plunge.shape == (5,)
    # Bounds: weakest cannot beat all of the trace on sigma_3; never above intact strength.
    f3 = THETA[0] / (THETA[1] * (S3 / SC) ** THETA[2] + 1)
    assert np.all(s <= SI + 1e-6) and np.all(s >= SI * math.exp(-float(np.trace(np.asarray(F))) * f3) * (1 - 1e-9))
