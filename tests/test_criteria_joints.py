"""Joint-set geometry and the fracture tensor against closed forms and brute force."""
import math

import jax
import numpy as np
import pytest

from criteria.fracture_tensor import LAB_FRAME, fracture_tensor, principal_components, rotate, stress_frame
from criteria.joints import JointSet, clipped_area, joint_areas, joint_planes, parse_orientation, parse_system, unit_normal

EDGE = 0.16
LO, HI = np.zeros(3), np.full(3, EDGE)


def test_unit_normal_convention():
    # Dip direction east (090), dip 90: a vertical plane striking north, normal points east.
    np.testing.assert_allclose(unit_normal(90.0, 90.0), [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(unit_normal(0.0, 90.0), [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(unit_normal(123.0, 0.0), [0.0, 0.0, 1.0], atol=1e-15)
    n = unit_normal(30.0, 15.0)
    d, a = math.radians(15.0), math.radians(30.0)
    np.testing.assert_allclose(n, [math.sin(d) * math.sin(a), math.sin(d) * math.cos(a), math.cos(d)])


def test_horizontal_persistent_joint_closed_form():
    # One horizontal joint through a cube: A = edge^2, only F_zz = 2 pi r^3 / V, r = sqrt(A/pi).
    F = np.asarray(fracture_tensor(JointSet(0.0, 0.0, 0.042, 1), LO, HI))
    r = math.sqrt(EDGE**2 / math.pi)
    expected = np.zeros((3, 3))
    expected[2, 2] = 2 * math.pi * r**3 / EDGE**3
    np.testing.assert_allclose(F, expected, atol=1e-14)
    F11, F22, F33 = principal_components(F)
    assert float(F11) == pytest.approx(expected[2, 2]) and float(F22) == 0.0 and float(F33) == 0.0


def test_three_horizontal_joints_in_a_box_of_any_edges():
    lo, hi = np.array([-0.1, 0.0, 0.2]), np.array([0.2, 0.05, 0.4])
    F = np.asarray(fracture_tensor(JointSet(0.0, 0.0, 0.05, 3), lo, hi))
    A = 0.3 * 0.05
    assert F[2, 2] == pytest.approx(3 * 2 * math.pi * (A / math.pi) ** 1.5 / (0.3 * 0.05 * 0.2), rel=1e-12)
    # Spacing larger than half the height puts the outer joints outside: only the middle one counts.
    F1 = np.asarray(fracture_tensor(JointSet(0.0, 0.0, 0.15, 3), lo, hi))
    assert F1[2, 2] == pytest.approx(F[2, 2] / 3, rel=1e-12)


def test_planes_are_spaced_along_the_normal_about_the_centre():
    js = JointSet(75.0, 45.0, 0.042, 3)
    n, p = (np.asarray(x) for x in joint_planes(js, LO, HI))
    offsets = (p - 0.5 * (LO + HI)) @ n[0]
    np.testing.assert_allclose(offsets, [-0.042, 0.0, 0.042], atol=1e-15)
    n4, p4 = (np.asarray(x) for x in joint_planes(JointSet(75.0, 45.0, 0.042, 4), LO, HI))
    np.testing.assert_allclose((p4 - 0.5 * (LO + HI)) @ n4[0], [-0.063, -0.021, 0.021, 0.063], atol=1e-15)


@pytest.mark.parametrize("normal,point,area", [
    ([0, 0, 1.0], [0.08, 0.08, 0.08], EDGE**2),
    ([0, 0, 1.0], [0.08, 0.08, EDGE], EDGE**2),                       # on a face
    ([0, 0, 1.0], [0.08, 0.08, EDGE + 1e-3], 0.0),                    # misses the box
    (unit_normal(0.0, 45.0), [0.08, 0.08, 0.08], EDGE**2 * math.sqrt(2)),  # diagonal rectangle
    (np.ones(3) / math.sqrt(3), [0.08, 0.08, 0.08], 3 * math.sqrt(3) / 4 * EDGE**2),  # regular hexagon
    (np.ones(3) / math.sqrt(3), [0.0, 0.0, EDGE], math.sqrt(3) / 2 * EDGE**2),  # triangle through 3 corners
])
def test_clipped_area_closed_forms(normal, point, area):
    assert float(clipped_area(np.asarray(normal, float), np.asarray(point, float), LO, HI)) == pytest.approx(
        area, rel=1e-12, abs=1e-15)


def _area_brute_force(n, p, lo, hi, k=1500):
    """Project onto the coordinate plane with the largest |n_i|; count midpoints whose plane height lies in the box."""
    i = int(np.argmax(np.abs(n)))
    a, b = [j for j in range(3) if j != i]
    u = lo[a] + (np.arange(k) + 0.5) / k * (hi[a] - lo[a])
    v = lo[b] + (np.arange(k) + 0.5) / k * (hi[b] - lo[b])
    U, V = np.meshgrid(u, v, indexing="ij")
    h = (n @ p - n[a] * U - n[b] * V) / n[i]
    inside = (h >= lo[i]) & (h <= hi[i])
    return inside.mean() * (hi[a] - lo[a]) * (hi[b] - lo[b]) / abs(n[i])


def test_clipped_area_matches_brute_force_for_random_planes():
    rng = np.random.default_rng(3)
    lo, hi = np.array([0.0, -0.05, 0.1]), np.array([0.16, 0.07, 0.3])
    for _ in range(6):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        p = lo + rng.uniform(0.2, 0.8, 3) * (hi - lo)
        ref = _area_brute_force(n, p, lo, hi)
        # 1500^2 samples: the boundary-cell error is about perimeter x cell / area ~ 4/1500 ~ 3e-3.
        assert float(clipped_area(n, p, lo, hi)) == pytest.approx(ref, rel=5e-3)


def test_disc_joints_count_only_with_centre_inside():
    r = 0.02
    js = JointSet(0.0, 0.0, 0.07, 3, radius_m=r)  # centres at z = 0.01, 0.08, 0.15: all inside
    assert np.asarray(joint_areas(js, LO, HI)) == pytest.approx([math.pi * r**2] * 3)
    F = np.asarray(fracture_tensor(js, LO, HI))
    assert F[2, 2] == pytest.approx(3 * 2 * math.pi * r**3 / EDGE**3, rel=1e-12)
    js_out = JointSet(0.0, 0.0, 0.09, 3, radius_m=r)  # outer centres at z = -0.01 and 0.17: outside
    assert np.asarray(joint_areas(js_out, LO, HI)) == pytest.approx([0.0, math.pi * r**2, 0.0])


def test_trace_and_eigenvalues_invariant_under_rotation():
    F = fracture_tensor(parse_system("030/30+075/45", 0.042, 3), LO, HI)
    rng = np.random.default_rng(0)
    for _ in range(5):
        Q = stress_frame(rng.normal(size=3), rng.normal(size=3))
        np.testing.assert_allclose(np.asarray(Q @ Q.T), np.eye(3), atol=1e-12)
        Fp = np.asarray(rotate(F, Q))
        assert np.trace(Fp) == pytest.approx(float(np.trace(F)), rel=1e-12)
        np.testing.assert_allclose(np.linalg.eigvalsh(Fp), np.linalg.eigvalsh(np.asarray(F)), rtol=1e-10, atol=1e-12)
        assert sum(float(x) for x in principal_components(F, Q)) == pytest.approx(float(np.trace(F)), rel=1e-12)


def test_lab_frame_components_and_rotation_to_another_loading_direction():
    F = np.asarray(fracture_tensor(JointSet(30.0, 45.0, 0.042, 3), LO, HI))
    F11, F22, F33 = (float(x) for x in principal_components(F))
    assert (F11, F22, F33) == pytest.approx((F[2, 2], F[1, 1], F[0, 0]))
    np.testing.assert_allclose(np.asarray(LAB_FRAME) @ np.array([0, 0, 1.0]), [1, 0, 0])
    # A single set is F = c n n^T; with sigma_1 along the normal, F11 = trace, F22 = F33 = 0.
    n = np.asarray(unit_normal(30.0, 45.0))
    G11, G22, G33 = (float(x) for x in principal_components(F, stress_frame(n, [0.0, 0.0, 1.0])))
    assert G11 == pytest.approx(np.trace(F), rel=1e-12) and abs(G22) < 1e-12 and abs(G33) < 1e-12


def test_fracture_tensor_is_jittable_per_area():
    f = jax.jit(jax.vmap(clipped_area, in_axes=(0, 0, None, None)))
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    p = np.array([[0.08, 0.08, z] for z in (0.0, 0.05, 0.16, 0.2)])
    np.testing.assert_allclose(np.asarray(f(n, p, LO, HI)), [EDGE**2, EDGE**2, EDGE**2, 0.0], rtol=1e-12)


@pytest.mark.parametrize("kwargs,match", [
    (dict(dip_direction_deg=361.0, dip_deg=10.0, spacing_m=0.04), "dip direction 361.0"),
    (dict(dip_direction_deg=-1.0, dip_deg=10.0, spacing_m=0.04), "dip direction -1.0"),
    (dict(dip_direction_deg=30.0, dip_deg=91.0, spacing_m=0.04), "dip 91.0"),
    (dict(dip_direction_deg=30.0, dip_deg=float("nan"), spacing_m=0.04), "dip nan"),
    (dict(dip_direction_deg=30.0, dip_deg=10.0, spacing_m=0.0), "spacing 0.0"),
    (dict(dip_direction_deg=30.0, dip_deg=10.0, spacing_m=0.04, count=0), "count 0"),
    (dict(dip_direction_deg=30.0, dip_deg=10.0, spacing_m=0.04, count=2.5), "count 2.5"),
    (dict(dip_direction_deg=30.0, dip_deg=10.0, spacing_m=0.04, radius_m=-1.0), "radius -1.0"),
])
def test_joint_set_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        JointSet(**kwargs)


def test_parse_orientation_and_system():
    assert parse_orientation("030/15") == (30.0, 15.0)
    assert parse_orientation(" 75.5 / 45 ") == (75.5, 45.0)
    sets = parse_system("030/15+075/45", 0.042, 3)
    assert [(s.dip_direction_deg, s.dip_deg, s.count) for s in sets] == [(30.0, 15.0, 3), (75.0, 45.0, 3)]
    assert sets[0].label == "030/15"
    for bad, match in [("30-15", "not of the form"), ("030/95", "dip 95"), ("400/10", "dip direction 400"),
                       ("030/15+", "not of the form"), ("", "not of the form")]:
        with pytest.raises(ValueError, match=match):
            parse_system(bad, 0.042, 3) if "+" in bad or bad == "" else parse_orientation(bad)


def test_box_validation():
    with pytest.raises(ValueError, match="must exceed lo"):
        fracture_tensor(JointSet(0.0, 0.0, 0.04), HI, LO)
    with pytest.raises(ValueError, match="parallel"):
        stress_frame([0, 0, 1.0], [0, 0, 2.0])


def test_clipped_polygon_vertices_lie_on_the_plane_and_give_the_area():
    from criteria.joints import clipped_area, clipped_polygon, unit_normal

    lo, hi = np.zeros(3), np.array([0.16, 0.12, 0.1])
    n = np.asarray(unit_normal(30.0, 45.0))
    x0 = 0.5 * (lo + hi)
    v = clipped_polygon(n, x0, lo, hi)
    assert v.shape[1] == 3 and len(v) >= 3
    np.testing.assert_allclose((v - x0) @ n, 0.0, atol=1e-15)
    assert np.all(v >= lo - 1e-15) and np.all(v <= hi + 1e-15)
    rel = v - v.mean(0)
    shoelace = 0.5 * abs(np.sum(np.cross(rel, np.roll(rel, -1, 0)) @ n))
    np.testing.assert_allclose(shoelace, float(clipped_area(n, x0, lo, hi)), rtol=1e-12)
    # A horizontal plane through the box: the rectangle of its x-y section.
    h = clipped_polygon(np.array([0.0, 0.0, 1.0]), x0, lo, hi)
    assert len(h) == 4
    np.testing.assert_allclose(0.5 * abs(np.sum(np.cross(h - h.mean(0), np.roll(h - h.mean(0), -1, 0))[:, 2])),
                               0.16 * 0.12, rtol=1e-12)
    assert clipped_polygon(np.array([0.0, 0.0, 1.0]), np.array([0, 0, 0.5]), lo, hi).shape == (0, 3)
