"""Two-particle tests of the linear contact and parallel bond laws against closed form.

Every case builds its geometry with ``jaxdem.geometry.of_pairs`` from two spheres and
runs the law incrementally over steps (a ``lax.scan``). Slot 0 holds the pair (0, 1);
slot 1 is a padded slot (valid False, i = j = 0) that must stay exactly zero.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem  # noqa: F401  (enables float64)
from jaxdem.geometry import of_pairs
from jaxdem.laws import linear_contact as lc
from jaxdem.laws import parallel_bond as pb
from jaxdem.laws.base import rotate_shear

R = 1e-3  # m
DT = 1e-6  # s
I = jnp.array([0, 0], jnp.int32)
J = jnp.array([1, 0], jnp.int32)
VALID = jnp.array([True, False])
N_DIR = np.array([2.0, -1.0, 0.5]) / np.linalg.norm([2.0, -1.0, 0.5])  # pair normal
A_PERP = np.cross(N_DIR, [0.0, 0.0, 1.0])
A_PERP /= np.linalg.norm(A_PERP)  # an axis across the normal
CP = lc.Params(E_c=1e9, k_ratio=2.5, friction=0.5)
BP = pb.Params(Ebar_c=2e9, k_ratio_bar=2.0, radius_multiplier=0.8, beta=1.0)
BIG = 1e15  # Pa, a strength that is never reached


SCAN_STEPS = 256  # runs of fewer steps scan this many, the history frozen after the last real step


def run(law, params, hist, pos, vel, om, radius=(R, R), dtype=jnp.float64, twist=True,
        i=I, j=J, valid=VALID, first_step=0):
    """Scan ``law.forces`` over steps; pos/vel/om are (S, 2, 3). Returns (hist, (f, h, g)).

    Every run of up to SCAN_STEPS steps (its last row repeated, the history kept from its
    last real step) is one compiled program per law and signature, not one per run length;
    under differentiation (traced parameters) the run is scanned as it is."""
    traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves((params, hist, pos, vel, om)))
    if traced:
        xs = tuple(jnp.asarray(a, dtype) for a in (pos, vel, om))
    else:  # padded in numpy: eager jnp ops would compile a program per run length
        xs = tuple(np.asarray(a, dtype) for a in (pos, vel, om))
    n = xs[0].shape[0]
    if not traced and n < SCAN_STEPS:
        xs = tuple(np.concatenate([a, np.repeat(a[-1:], SCAN_STEPS - n, axis=0)]) for a in xs)
    hist, out = _scan(law, twist, params, hist, xs, jnp.asarray(radius, dtype), i, j, valid,
                      jnp.asarray(first_step, jnp.int32), jnp.asarray(n, jnp.int32))
    if traced:
        return hist, jax.tree.map(lambda a: a[:n], out)
    return hist, jax.tree.map(lambda a: jnp.asarray(np.asarray(a)[:n]), out)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _scan(law, twist, params, hist, xs, radius, i, j, valid, first_step, n):
    dt = jnp.asarray(DT, radius.dtype)

    def body(h, x):
        p, v, w, k = x
        g = of_pairs(p, v, w, radius, i, j, valid, dt)
        if not twist:
            g = g.replace(frame_twist=None, twist_cos_sin=None)
        f, h2 = law.forces(g, h, params, step=k)
        h2 = jax.tree.map(lambda a, b: jnp.where(k < first_step + n, a, b), h2, h)
        return h2, (f, h2, g)

    steps = first_step + jnp.arange(xs[0].shape[0], dtype=jnp.int32)
    return jax.lax.scan(body, hist, xs + (steps,))


def motion(n_steps, dist=2 * R, v_rel=None, w_i=None, w_j=None):
    """Sphere 0 at the origin, sphere 1 at ``dist`` along N_DIR moving with v_rel (m/s);
    constant spins w_i, w_j (rad/s). Positions at step k are those after k steps."""
    k = np.arange(n_steps)[:, None]
    v = np.zeros(3) if v_rel is None else np.asarray(v_rel, float)
    pos = np.zeros((n_steps, 2, 3))
    pos[:, 1] = dist * N_DIR + k * DT * v
    vel = np.zeros((n_steps, 2, 3))
    vel[:, 1] = v
    om = np.zeros((n_steps, 2, 3))
    om[:, 0] = np.zeros(3) if w_i is None else w_i
    om[:, 1] = np.zeros(3) if w_j is None else w_j
    return pos, vel, om


def bond_section(params=BP, r=R, length=2 * R):
    rb = params.radius_multiplier * r
    area = math.pi * rb**2
    inertia = math.pi * rb**4 / 4
    kn = params.Ebar_c / length
    return rb, area, inertia, 2 * inertia, kn, kn / params.k_ratio_bar


def bond_hist(n=2, sigma_c=BIG, c=BIG, dtype=jnp.float64):
    return pb.init_history(n, dtype, tensile_strength=sigma_c, cohesion=c)


def assert_padded_zero(f):
    assert np.all(np.asarray(f.force)[:, 1] == 0)
    assert np.all(np.asarray(f.moment)[:, 1] == 0)
    assert np.all(np.asarray(f.energy)[:, 1] == 0)


# ----------------------------------------------------------------------------- linear contact

@pytest.mark.parametrize("radii", [(R, R), (R, 1.5 * R)])
def test_contact_normal_force_is_k_n_overlap_without_tension(radii):
    overlaps = np.array([3e-6, 1e-5, 0.0, -1e-5])  # the last two: touching, gap
    dist = sum(radii) - overlaps
    pos = np.zeros((4, 2, 3))
    pos[:, 1] = dist[:, None] * N_DIR
    zero = np.zeros((4, 2, 3))
    _, (f, h, _) = run(lc, CP, lc.init_history(2), pos, zero, zero, radius=radii)
    k_n = math.pi * min(radii) ** 2 * CP.E_c / sum(radii)
    expect = np.maximum(k_n * overlaps, 0.0)[:, None] * N_DIR  # on j, away from i
    np.testing.assert_allclose(f.force[:, 0], expect, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(f.energy[:, 0], np.maximum(overlaps, 0) ** 2 * k_n / 2, rtol=1e-9)
    assert_padded_zero(f)
    g = of_pairs(jnp.asarray(pos[0]), jnp.zeros((2, 3)), jnp.zeros((2, 3)), jnp.asarray(radii), I, J, VALID, DT)
    st = lc.stiffness(g, lc.init_history(2), CP)
    np.testing.assert_allclose(st.translational, [k_n, 0.0], rtol=1e-12)
    assert np.all(np.asarray(st.rotational) == 0)


def shear_by_spin(n_steps, w, overlap=1e-5):
    """Both spheres spin at w about A_PERP: centres fixed, no frame twist; the contact
    points slide by w dt dist per step along -(A_PERP x n), with no relative rotation."""
    return motion(n_steps, dist=2 * R - overlap, w_i=w * A_PERP, w_j=w * A_PERP)


def test_contact_shear_grows_elastically_then_slips_at_mu_fn():
    overlap, w, steps = 1e-5, 250.0, 60
    pos, vel, om = shear_by_spin(steps, w, overlap)
    # then reverse the sliding for 20 steps: unloading is elastic from the slip limit
    om = np.concatenate([om, -om[:20]])
    pos, vel = np.concatenate([pos, pos[:20]]), np.concatenate([vel, vel[:20]])
    _, (f, h, _) = run(lc, CP, lc.init_history(2), pos, vel, om)
    k_n = math.pi * R**2 * CP.E_c / (2 * R)
    k_s = k_n / CP.k_ratio
    f_n = k_n * overlap
    cap = CP.friction * f_n
    ds = w * DT * (2 * R - overlap)  # slide per step
    t_dir = np.cross(A_PERP, N_DIR)  # shear force on j opposes its slide
    k = np.arange(1, steps + 1)
    mag = np.minimum(k_s * ds * k, cap)
    mag = np.concatenate([mag, cap - k_s * ds * np.arange(1, 21)])
    np.testing.assert_allclose(f.force[:, 0], f_n * N_DIR + mag[:, None] * t_dir, rtol=1e-9, atol=1e-9 * f_n)
    first_slip = int(np.argmax(k_s * ds * k > cap))
    assert 5 < first_slip < steps - 5  # the case does cover both regimes
    np.testing.assert_allclose(np.linalg.norm(h.shear[first_slip:steps, 0], axis=-1), cap, rtol=1e-12)
    np.testing.assert_allclose(f.energy[:, 0], f_n**2 / (2 * k_n) + mag**2 / (2 * k_s), rtol=1e-9)
    assert_padded_zero(f)


def test_contact_shear_history_resets_when_the_pair_opens():
    pos, vel, om = shear_by_spin(10, 50.0)
    hist, _ = run(lc, CP, lc.init_history(2), pos, vel, om)
    assert float(jnp.linalg.norm(hist.shear[0])) > 0
    gap_pos, zero, _ = motion(1, dist=2 * R + 1e-6)
    hist, (f, _, _) = run(lc, CP, hist, gap_pos, zero, zero)
    assert np.all(np.asarray(hist.shear) == 0) and np.all(np.asarray(f.force) == 0)


def rigid_rotation(n_steps, pos0, axis, w):
    """Positions, velocities and spins of the pair rotating rigidly at w (rad/s) about
    ``axis`` through the midpoint: the contact points do not move relative to each other."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    c = pos0.mean(axis=0)
    pos = np.zeros((n_steps, 2, 3))
    for k in range(n_steps):  # loop over steps (two rows each), not particles
        pos[k] = c + rotate(pos0 - c, axis, w * DT * k)
    vel = np.cross(w * axis, pos - c)
    om = np.broadcast_to(w * axis, pos.shape).copy()
    return pos, vel, om


def rotate(v, axis, angle):
    """Rodrigues rotation of row vectors v about unit ``axis``."""
    v = np.asarray(v, float)
    return (v * math.cos(angle) + np.cross(axis, v) * math.sin(angle)
            + np.outer(v @ axis, axis) * (1 - math.cos(angle)))


@pytest.mark.parametrize("law", ["contact", "bond"])
def test_shear_history_rotates_with_a_rigidly_rotating_pair(law):
    load_steps, rot_steps, w = 10, 500, 1000.0  # 1e-3 rad per step, 0.5 rad in all
    axis = N_DIR + 0.7 * A_PERP + 0.5 * np.cross(N_DIR, A_PERP)  # parts along and across n
    pos, vel, om = shear_by_spin(load_steps, 50.0, overlap=1e-5)
    if law == "contact":
        mod, params, hist0 = lc, CP, lc.init_history(2)
    else:
        mod, params, hist0 = pb, BP, bond_hist()
        om = om.copy()
        om[:, 1] *= 2.0  # shear plus some bending, so both stored vectors are non-zero
    hist, (f0, _, _) = run(mod, params, hist0, pos, vel, om)
    rpos, rvel, rom = rigid_rotation(rot_steps + 1, pos[-1], axis, w)
    _, (f, h, g) = run(mod, params, hist, rpos[1:], rvel[1:], rom[1:])
    unit = axis / np.linalg.norm(axis)
    angle = w * DT * rot_steps
    stored = h.shear[:, 0] if law == "contact" else h.bending_moment[:, 0]
    before = np.asarray(hist.shear[0] if law == "contact" else hist.bending_moment[0])
    expect = rotate(before[None], unit, angle)[0]
    # projection + twist: first order per step; measured error 5e-5 of |F_s| after 0.5 rad
    tol = 5e-4 * np.linalg.norm(before)
    np.testing.assert_allclose(stored[-1], expect, atol=tol)
    np.testing.assert_allclose(f.force[-1, 0], rotate(f0.force[-1:, 0], unit, angle)[0],
                               atol=2e-3 * np.linalg.norm(f0.force[-1, 0]))
    if law == "bond":
        np.testing.assert_allclose(f.moment[-1, 0], rotate(f0.moment[-1:, 0], unit, angle)[0],
                                   atol=2e-3 * np.linalg.norm(f0.moment[-1, 0]))
    # the stored vector keeps its magnitude and stays in the contact plane
    np.testing.assert_allclose(np.linalg.norm(stored, axis=-1), np.linalg.norm(before), rtol=1e-9)
    np.testing.assert_allclose(np.sum(np.asarray(stored) * np.asarray(g.normal[:, 0]), axis=-1), 0,
                               atol=1e-9 * np.linalg.norm(before))
    # without the frame-twist correction the stored vector lags the pair: the test can fail
    h_nt, _ = run(mod, params, hist, rpos[1:], rvel[1:], rom[1:], twist=False)
    lagging = h_nt.shear[0] if law == "contact" else h_nt.bending_moment[0]
    assert np.linalg.norm(np.asarray(lagging) - expect) > 10 * tol


# ----------------------------------------------------------------------------- parallel bond

def test_bond_tension_and_compression_stiffness():
    v = 0.02  # m/s opening speed: 2e-8 m per step
    for sign in (1.0, -1.0):
        pos, vel, om = motion(30, v_rel=sign * v * N_DIR)
        _, (f, h, g) = run(pb, BP, bond_hist(), pos, vel, om)
        _, area, _, _, kn, _ = bond_section()
        opening = sign * v * DT * np.arange(1, 31)
        np.testing.assert_allclose(f.force[:, 0], -(kn * area * opening)[:, None] * N_DIR, rtol=1e-9)
        np.testing.assert_allclose(h.normal_force[:, 0], -kn * area * opening, rtol=1e-9)
        np.testing.assert_allclose(f.energy[:, 0], kn * area * opening**2 / 2, rtol=1e-9)
        assert np.all(np.asarray(f.moment) == 0)
        assert_padded_zero(f)
    st = pb.stiffness(jax.tree.map(lambda a: a[-1], g), jax.tree.map(lambda a: a[-1], h), BP)
    _, area, inertia, polar, kn, ks = bond_section()
    np.testing.assert_allclose(st.translational, [kn * area, 0.0], rtol=1e-12)
    np.testing.assert_allclose(st.rotational, [max(kn * inertia, ks * polar), 0.0], rtol=1e-12)


def test_bond_shear_stiffness():
    w, steps = 50.0, 25
    pos, vel, om = shear_by_spin(steps, w, overlap=0.0)
    _, (f, h, _) = run(pb, BP, bond_hist(), pos, vel, om)
    _, area, _, _, _, ks = bond_section()
    s = w * DT * 2 * R * np.arange(1, steps + 1)
    np.testing.assert_allclose(f.force[:, 0], (ks * area * s)[:, None] * np.cross(A_PERP, N_DIR), rtol=1e-9)
    np.testing.assert_allclose(f.moment[:, 0], 0, atol=1e-12 * ks * area * s[-1] * R)
    assert np.all(np.asarray(h.twist_moment) == 0)


def test_bond_bending_stiffness():
    """Opposite spins across the normal: relative rotation 2 w dt per step, no slide."""
    w, steps = 50.0, 25
    pos, vel, om = motion(steps, w_i=-w * A_PERP, w_j=w * A_PERP)
    _, (f, h, _) = run(pb, BP, bond_hist(), pos, vel, om)
    _, _, inertia, _, kn, _ = bond_section()
    theta = 2 * w * DT * np.arange(1, steps + 1)
    expect = -(kn * inertia * theta)[:, None] * A_PERP
    np.testing.assert_allclose(f.moment[:, 0], expect, rtol=1e-9, atol=1e-12 * np.abs(expect).max())
    np.testing.assert_allclose(f.force[:, 0], 0, atol=1e-12)
    np.testing.assert_allclose(f.energy[:, 0], kn * inertia * theta**2 / 2, rtol=1e-9)


def test_bond_twist_stiffness_and_equal_opposite_moments():
    w, steps = 50.0, 25
    pos, vel, om = motion(steps, w_i=-w * N_DIR, w_j=w * N_DIR)
    _, (f, h, g) = run(pb, BP, bond_hist(), pos, vel, om)
    _, _, _, polar, _, ks = bond_section()
    theta = 2 * w * DT * np.arange(1, steps + 1)
    np.testing.assert_allclose(f.moment[:, 0], -(ks * polar * theta)[:, None] * N_DIR, rtol=1e-9)
    np.testing.assert_allclose(f.force[:, 0], 0, atol=1e-12)
    # the same pair listed as (1, 0): the moment on body 0 is the opposite one
    _, (fr, _, _) = run(pb, BP, bond_hist(), pos, vel, om, i=jnp.array([1, 0]), j=jnp.array([0, 0]))
    np.testing.assert_allclose(fr.moment[:, 0], -np.asarray(f.moment[:, 0]), rtol=1e-12)


@pytest.mark.parametrize("mod,params,hist", [(lc, CP, lc.init_history(2)), (pb, BP, bond_hist())])
def test_swapping_i_and_j_gives_opposite_forces_and_moments(mod, params, hist):
    """Newton's third law: the law for (j, i) puts on i exactly minus what (i, j) puts on j,
    at the same contact point, so the pair exerts no net force or moment on itself
    (about the midpoint or any other point)."""
    rng = np.random.default_rng(3)
    steps = 20
    pos, vel, om = motion(steps, dist=2.4 * R - 1e-5, v_rel=rng.normal(size=3) * 0.01,
                          w_i=rng.normal(size=3) * 30, w_j=rng.normal(size=3) * 30)
    radii = (R, 1.4 * R)
    _, (f, _, g) = run(mod, params, hist, pos, vel, om, radius=radii)
    _, (fr, _, gr) = run(mod, params, hist, pos, vel, om, radius=radii, i=jnp.array([1, 0]), j=jnp.array([0, 0]))
    np.testing.assert_allclose(gr.contact_point[:, 0], g.contact_point[:, 0], rtol=1e-12)
    scale = float(jnp.max(jnp.abs(f.force[:, 0])))
    assert scale > 0
    np.testing.assert_allclose(fr.force[:, 0], -np.asarray(f.force[:, 0]), atol=1e-9 * scale)
    np.testing.assert_allclose(fr.moment[:, 0], -np.asarray(f.moment[:, 0]),
                               atol=1e-9 * max(float(jnp.max(jnp.abs(f.moment))), 1e-30))
    np.testing.assert_allclose(fr.energy[:, 0], f.energy[:, 0], rtol=1e-9)


def first_at_or_above(values, limit):
    """Index of the first step whose closed-form value reaches ``limit``."""
    idx = np.nonzero(values >= limit)[0]
    assert idx.size, "the loading does not reach the strength"
    return int(idx[0])


def test_bond_tensile_break_exactly_at_strength():
    v, steps = 0.02, 120
    _, area, _, _, kn, _ = bond_section()
    dd = v * DT
    sigma_c = kn * dd * 57.4  # reached during the 58th step: not on a step boundary
    pos, vel, om = motion(steps, v_rel=v * N_DIR)
    hist, (f, h, g) = run(pb, BP, bond_hist(sigma_c=sigma_c, c=BIG), pos, vel, om)
    opening = dd * np.arange(1, steps + 1)
    k_break = first_at_or_above(kn * opening, sigma_c)
    assert k_break == 57
    assert opening[k_break] >= sigma_c / kn > opening[k_break - 1]  # analytic break opening
    np.testing.assert_allclose(f.force[:k_break, 0], -(kn * area * opening[:k_break])[:, None] * N_DIR, rtol=1e-9)
    assert np.all(np.asarray(f.force[k_break:]) == 0) and np.all(np.asarray(f.moment[k_break:]) == 0)
    assert np.all(np.asarray(h.intact[:k_break, 0]) == 1) and np.all(np.asarray(h.intact[k_break:, 0]) == 0)
    assert int(hist.break_step[0]) == k_break and int(hist.break_mode[0]) == pb.MODE_TENSILE
    np.testing.assert_allclose(hist.break_position[0], g.contact_point[k_break, 0], rtol=1e-12)
    np.testing.assert_allclose(hist.break_position[0], R * N_DIR, rtol=1e-12)  # surface of sphere 0 (gap)
    # the padded slot logs nothing
    assert int(hist.break_step[1]) == -1 and int(hist.break_mode[1]) == 0 and float(hist.intact[1]) == 1

    # broken is permanent: close the gap and compress well past the start, no bond force
    back_pos = pos[-1] + np.zeros((steps + 40, 2, 3))
    back_pos[:, 1] -= dd * np.arange(steps + 40)[:, None] * N_DIR
    hist2, (f2, h2, g2) = run(pb, BP, hist, back_pos, -vel[:1].repeat(steps + 40, 0), om[:1].repeat(steps + 40, 0),
                              first_step=steps)
    assert float(g2.overlap[-1, 0]) > 0  # the spheres now overlap
    assert np.all(np.asarray(f2.force) == 0) and np.all(np.asarray(f2.energy) == 0)
    assert float(hist2.intact[0]) == 0 and int(hist2.break_step[0]) == k_break
    st = pb.stiffness(jax.tree.map(lambda a: a[-1], g2), hist2, BP)
    assert np.all(np.asarray(st.translational) == 0) and np.all(np.asarray(st.rotational) == 0)


@pytest.mark.parametrize("phi_deg", [0.0, 30.0])
def test_bond_shear_break_exactly_at_strength(phi_deg):
    w, steps = 50.0, 150
    params = BP.replace(friction_angle_bar_deg=phi_deg)
    _, area, _, _, _, ks = bond_section()
    ds = w * DT * 2 * R
    f0 = 0.3 * ks * area * ds * 60  # a compressive preload, N
    c = ks * ds * 60.6
    tau_c = c + f0 / area * math.tan(math.radians(phi_deg))
    pos, vel, om = shear_by_spin(steps, w, overlap=0.0)
    hist0 = bond_hist(sigma_c=c, c=c).replace(normal_force=jnp.array([f0, 0.0]))
    hist, (f, h, g) = run(pb, params, hist0, pos, vel, om)
    tau = ks * ds * np.arange(1, steps + 1)
    k_break = first_at_or_above(tau, tau_c)
    assert k_break == (60 if phi_deg == 0 else 70)  # 60.6 and 60.6 + 18 tan(30 deg) slides
    np.testing.assert_allclose(np.linalg.norm(f.force[:k_break, 0] - f0 * N_DIR, axis=-1), area * tau[:k_break],
                               rtol=1e-9)
    assert np.all(np.asarray(f.force[k_break:]) == 0)
    assert int(hist.break_step[0]) == k_break and int(hist.break_mode[0]) == pb.MODE_SHEAR


@pytest.mark.parametrize("kind,beta", [("bending", 1.0), ("bending", 0.5), ("twist", 1.0), ("twist", 0.5)])
def test_bond_moment_contributes_to_edge_stress_with_beta(kind, beta):
    """Pure bending: sigma_bar = beta kn R_bar theta (tensile break); pure twist:
    tau_bar = beta ks R_bar theta (shear break). beta = 0 would never break."""
    w, steps = 50.0, 200
    axis = A_PERP if kind == "bending" else N_DIR
    pos, vel, om = motion(steps, w_i=-w * axis, w_j=w * axis)
    rb, _, _, _, kn, ks = bond_section()
    k_rot = kn if kind == "bending" else ks
    theta = 2 * w * DT * np.arange(1, steps + 1)
    strength = k_rot * rb * 2 * w * DT * 73.3  # the beta = 1 break is in step 74
    params = BP.replace(beta=beta)
    hist, (f, h, _) = run(pb, params, bond_hist(sigma_c=strength, c=strength), pos, vel, om)
    k_break = first_at_or_above(beta * k_rot * rb * theta, strength)
    assert k_break == (73 if beta == 1.0 else 146)
    assert int(hist.break_step[0]) == k_break
    assert int(hist.break_mode[0]) == (pb.MODE_TENSILE if kind == "bending" else pb.MODE_SHEAR)
    assert np.all(np.asarray(f.moment[k_break:]) == 0) and np.all(np.asarray(f.moment[k_break - 1, 0]) != 0)
    hist0, _ = run(pb, BP.replace(beta=0.0), bond_hist(sigma_c=strength, c=strength), pos, vel, om)
    assert float(hist0.intact[0]) == 1 and int(hist0.break_step[0]) == -1


def test_bond_tensile_wins_when_both_criteria_trip_in_one_step():
    """Bending (tensile edge stress) and a shear slide, with strengths set so that both
    criteria are first met in the same step (step 20): logged as tensile."""
    w = 50.0
    rb, _, _, _, kn, ks = bond_section()
    steps = 40
    # j spins at 2w, i at 0 about A_PERP: relative rotation 2 w dt, slide w dt * 2R per step
    pos, vel, om = motion(steps, w_j=2 * w * A_PERP)
    theta = 2 * w * DT * np.arange(1, steps + 1)
    slide = w * DT * 2 * R * np.arange(1, steps + 1)
    sigma, tau = kn * rb * theta, ks * slide
    k_t = first_at_or_above(sigma, sigma[20] * 0.999)
    strength_t, strength_s = sigma[20] * 0.999, tau[20] * 0.999
    hist, _ = run(pb, BP, bond_hist(sigma_c=strength_t, c=strength_s), pos, vel, om)
    assert k_t == 20 and first_at_or_above(tau, strength_s) == 20
    assert int(hist.break_step[0]) == 20 and int(hist.break_mode[0]) == pb.MODE_TENSILE


def smooth_tension(eps, steps, dd_per_step, sigma_c):
    pos, vel, om = motion(steps, v_rel=dd_per_step / DT * N_DIR)
    return run(pb, BP.replace(softening=eps), bond_hist(sigma_c=sigma_c, c=BIG), pos, vel, om)


def test_smooth_softening_follows_its_closed_form_and_converges_to_brittle():
    _, area, _, _, kn, _ = bond_section()
    sigma_c = 5e6
    delta_c = sigma_c / kn  # brittle break opening
    steps, dd = 1500, 1.5 * delta_c / 1200
    opening = dd * np.arange(1, steps + 1)
    _, (fb, hb, _) = smooth_tension(0.0, steps, dd, sigma_c)
    brittle_peak = float(np.max(np.linalg.norm(fb.force[:, 0], axis=-1)))
    brittle_break = opening[int(np.argmax(np.asarray(hb.intact[:, 0]) == 0))]
    peak_err, break_err = [], []
    for eps in (0.2, 0.05, 0.0125):
        hist, (f, h, _) = smooth_tension(eps, steps, dd, sigma_c)
        x = kn * opening / sigma_c
        s = np.clip((x - 1) / eps, 0, 1)
        intact = 1 - s * s * (3 - 2 * s)
        np.testing.assert_allclose(h.intact[:, 0], intact, atol=1e-9)
        np.testing.assert_allclose(f.force[:, 0], -(intact * kn * area * opening)[:, None] * N_DIR,
                                   rtol=1e-9, atol=1e-9 * sigma_c * area)
        peak = float(np.max(np.linalg.norm(f.force[:, 0], axis=-1)))
        k_break = int(np.argmax(np.asarray(h.intact[:, 0]) == 0))
        broke = opening[k_break]
        assert int(hist.break_step[0]) == k_break and int(hist.break_mode[0]) == pb.MODE_TENSILE
        # continuous peak: 1 + eps^2/12 + O(eps^3) times sigma_c A_bar, at an opening of
        # (1 + eps^2/6) delta_c; the steps resolve it to dd / delta_c
        res = 2 * dd / delta_c
        assert (1 - res) * sigma_c * area <= peak <= (1 + eps**2 / 8) * sigma_c * area
        assert abs(broke - (1 + eps) * delta_c) <= dd * (1 + 1e-9)
        peak_err.append((peak - brittle_peak) / brittle_peak)
        break_err.append((broke - brittle_break) / delta_c)
        assert 0 <= peak_err[-1] <= eps**2 / 8 + res
        assert eps - res <= break_err[-1] <= eps + res
    assert break_err[0] > break_err[1] > break_err[2]


def test_smooth_damage_never_heals():
    """Load into the softening branch, unload, reload: intact stays at its minimum while
    unloading (secant unloading, F = intact kbar_n A_bar opening)."""
    _, area, _, _, kn, _ = bond_section()
    sigma_c, eps = 5e6, 0.2
    dd = sigma_c / kn / 100
    pos, vel, om = motion(110, v_rel=dd / DT * N_DIR)  # to 1.1 delta_c: half way down
    hist, (f, h, _) = run(pb, BP.replace(softening=eps), bond_hist(sigma_c=sigma_c, c=BIG), pos, vel, om)
    damaged = float(hist.intact[0])
    assert 0 < damaged < 1
    back = motion(60, v_rel=-dd / DT * N_DIR)
    hist2, (f2, h2, _) = run(pb, BP.replace(softening=eps), hist, back[0] + (pos[-1] - back[0][0]), back[1], back[2])
    np.testing.assert_allclose(h2.intact[:, 0], damaged, rtol=0, atol=0)
    opening = dd * (110 - np.arange(1, 61))
    np.testing.assert_allclose(f2.force[:, 0], -(damaged * kn * area * opening)[:, None] * N_DIR, rtol=1e-9)
    assert int(hist2.break_step[0]) == -1


# ----------------------------------------------------------------------------- gradients, NaN, dtypes

def central_fd(fun, x, rel=1e-6):
    h = rel * x
    return (fun(x + h) - fun(x - h)) / (2 * h)


def contact_response(E_c, friction, steps=12):
    pos, vel, om = shear_by_spin(steps, 250.0)
    _, (f, _, _) = run(lc, lc.Params(E_c=E_c, k_ratio=2.5, friction=friction), lc.init_history(2), pos, vel, om)
    return jnp.sum(f.force[-1, 0] * jnp.array([0.3, -0.5, 0.8])) + 1e3 * f.energy[-1, 0]


def bond_response(Ebar_c, lam, eps=0.0, steps=20):
    rng = np.random.default_rng(7)
    pos, vel, om = motion(steps, v_rel=0.01 * N_DIR + 0.01 * A_PERP, w_i=rng.normal(size=3) * 20,
                          w_j=rng.normal(size=3) * 20)
    params = pb.Params(Ebar_c=Ebar_c, k_ratio_bar=2.0, radius_multiplier=lam, softening=eps)
    _, (f, _, _) = run(pb, params, bond_hist(sigma_c=5e5 if eps else BIG, c=BIG), pos, vel, om)
    c = jnp.array([0.3, -0.5, 0.8])
    return jnp.sum(f.force[-1, 0] * c) + 1e3 * jnp.sum(f.moment[-1, 0] * c) + 1e3 * f.energy[-1, 0]


@pytest.mark.parametrize("regime,friction", [("elastic", 0.5), ("slipping", 0.05)])
def test_contact_gradient_matches_finite_differences(regime, friction):
    """12 steps of sliding: below the slip limit (d/d mu = 0) or slipping since step 3.
    Both derivatives come from one reverse pass (one compile)."""
    grads = jax.grad(contact_response, argnums=(0, 1))(1e9, friction)
    for x, arg in ((1e9, 0), (friction, 1)):
        def fun(v):
            return contact_response(*((v, friction) if arg == 0 else (1e9, v)))
        g = float(grads[arg])
        fd = float(central_fd(fun, x))
        if regime == "elastic" and arg == 1:
            assert g == 0 and abs(fd) < 1e-9
        else:
            assert g != 0
            np.testing.assert_allclose(g, fd, rtol=1e-6)


@pytest.mark.parametrize("eps", [0.0, 0.3])
def test_bond_gradient_matches_finite_differences(eps):
    grads = jax.grad(bond_response, argnums=(0, 1))(2e9, 0.8, eps)  # one reverse pass, one compile
    for arg, x in ((0, 2e9), (1, 0.8)):
        def fun(v):
            return bond_response(*((v, 0.8) if arg == 0 else (2e9, v)), eps=eps)
        g = float(grads[arg])
        fd = float(central_fd(fun, x))
        assert g != 0
        np.testing.assert_allclose(g, fd, rtol=1e-6)


def test_bond_response_is_in_the_softening_branch_for_the_gradient_case():
    rng = np.random.default_rng(7)
    pos, vel, om = motion(20, v_rel=0.01 * N_DIR + 0.01 * A_PERP, w_i=rng.normal(size=3) * 20,
                          w_j=rng.normal(size=3) * 20)
    params = pb.Params(Ebar_c=2e9, k_ratio_bar=2.0, radius_multiplier=0.8, softening=0.3)
    hist, _ = run(pb, params, bond_hist(sigma_c=5e5, c=BIG), pos, vel, om)
    assert 0 < float(hist.intact[0]) < 1


def test_no_nan_in_padded_slots_and_at_zero_shear():
    """Slots: touching pair at rest (zero shear), padded (i = j, valid False),
    separated valid pair. Values and gradients w.r.t. parameters and kinematics finite."""
    pos = jnp.array([[0.0, 0, 0], [2 * R - 1e-6, 0, 0], [0, 5 * R, 0]])
    zero = jnp.zeros((3, 3))
    rad = jnp.full((3,), R)
    i, j, valid = jnp.array([0, 0, 0]), jnp.array([1, 0, 2]), jnp.array([True, False, True])

    def total(p, v, w, E, Eb, lam, eps):
        g = of_pairs(p, v, w, rad, i, j, valid, DT)
        fc, hc = lc.forces(g, lc.init_history(3), lc.Params(E_c=E, k_ratio=2.5, friction=0.5))
        hist = pb.init_history(3, jnp.float64, 1e6, 1e6)
        fb, hb = pb.forces(g, hist, pb.Params(Ebar_c=Eb, k_ratio_bar=2.0, radius_multiplier=lam, softening=eps), step=0)
        leaves = jax.tree.leaves((fc, hc, fb, hb, lc.stiffness(g, hc, lc.Params(E, 2.5, 0.5)),
                                  pb.stiffness(g, hb, pb.Params(Eb, 2.0, lam))))
        return sum(jnp.sum(x.astype(jnp.float64) ** 2) for x in leaves if jnp.issubdtype(x.dtype, jnp.floating))

    value_and_grad = jax.jit(jax.value_and_grad(total, argnums=(0, 1, 2, 3, 4, 5)))
    for eps in (0.0, 0.1):
        val, grads = value_and_grad(pos, zero, zero, 1e9, 2e9, 0.8, eps)
        assert np.isfinite(float(val))
        for gr in grads:
            assert np.all(np.isfinite(np.asarray(gr)))
    g = of_pairs(pos, zero, zero, rad, i, j, valid, DT)
    fc, _ = lc.forces(g, lc.init_history(3), CP)
    fb, _ = pb.forces(g, pb.init_history(3, jnp.float64, 1e6, 1e6), BP, step=0)
    for f in (fc, fb):
        assert np.all(np.asarray(f.force[1]) == 0) and float(f.energy[1]) == 0


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_rotate_shear_is_safe_at_zero_and_for_tiny_vectors(dtype):
    n = jnp.asarray([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]], dtype)
    tiny = jnp.asarray([[1e-30, 0.0, 0.0], [1e-30, 0.0, 0.0]], dtype)  # squares underflow in float32
    out = rotate_shear(tiny, n)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(out, np.float64), axis=-1), 1e-30, rtol=1e-6)
    np.testing.assert_allclose(np.sum(np.asarray(out, np.float64) * np.asarray(n, np.float64), axis=-1), 0, atol=1e-36)
    z = jnp.zeros((2, 3), dtype)
    assert np.all(np.asarray(rotate_shear(z, n, jnp.ones(2, dtype))) == 0)
    jac = jax.jit(jax.jacobian(lambda v: rotate_shear(v, n, jnp.ones(2, dtype))))(z)
    assert np.all(np.isfinite(np.asarray(jac)))


def test_float32_agrees_with_float64():
    """Shear-to-slip contact and a mixed bond load, 60 steps: float32 within 1e-4 of the
    largest force (float32 resolves the 1e-5 m overlap of a 1e-3 m sphere to ~1e-5)."""
    out = {}
    rng = np.random.default_rng(11)
    wi, wj = rng.normal(size=3) * 20, rng.normal(size=3) * 20
    for dtype in (jnp.float32, jnp.float64):
        pos, vel, om = shear_by_spin(60, 250.0)
        _, (fc, _, _) = run(lc, CP, lc.init_history(2, dtype), pos, vel, om, dtype=dtype)
        pos, vel, om = motion(60, v_rel=0.01 * N_DIR + 0.01 * A_PERP, w_i=wi, w_j=wj)
        _, (fb, hb, _) = run(pb, BP, bond_hist(dtype=dtype), pos, vel, om, dtype=dtype)
        assert fc.force.dtype == dtype and fb.moment.dtype == dtype and hb.intact.dtype == dtype
        out[dtype] = [np.asarray(a, np.float64) for a in (fc.force, fb.force, fb.moment)]
    for a32, a64 in zip(out[jnp.float32], out[jnp.float64]):
        np.testing.assert_allclose(a32, a64, atol=1e-4 * np.max(np.abs(a64)))


def test_draw_strengths_and_bad_input():
    key = jax.random.PRNGKey(0)
    s = pb.draw_strengths(key, 20000, 100e6, 40e6)
    assert s.shape == (20000,) and s.dtype == jnp.float64
    assert float(jnp.min(s)) >= 1e-3 * 100e6
    np.testing.assert_allclose(float(jnp.mean(s)), 100e6, rtol=0.01)
    np.testing.assert_allclose(float(jnp.std(s)), 40e6, rtol=0.03)
    assert pb.draw_strengths(key, 4, 1e6, 1e5, jnp.float32).dtype == jnp.float32
    with pytest.raises(ValueError, match="mean_Pa"):
        pb.draw_strengths(key, 3, -1.0, 1.0)
    with pytest.raises(ValueError, match="tensile_strength"):
        pb.init_history(3, jnp.float64, tensile_strength=jnp.ones(2), cohesion=1.0)
    with pytest.raises(ValueError, match="friction"):
        lc.check_params(lc.Params(E_c=1e9, k_ratio=2.5, friction=-0.1))
    with pytest.raises(ValueError, match="beta"):
        pb.check_params(BP.replace(beta=1.5))
    assert pb.check_params(BP) is BP


def test_twist_cos_sin_series_equals_cos_sin_to_rounding_and_falls_back():
    """Frame twists below 1e-3 rad take the short series: equal to numpy's cos and sin to
    float64 rounding (2 ulp); one angle above the threshold switches every pair to
    jnp.cos / jnp.sin; gradients are finite and match -sin, cos."""
    from jaxdem.geometry import twist_cos_sin

    rng = np.random.default_rng(3)
    small = np.concatenate([rng.uniform(-1e-3, 1e-3, 2000), 10.0 ** rng.uniform(-12, -3, 500), [0.0]])
    cs = np.asarray(twist_cos_sin(jnp.asarray(small)))
    np.testing.assert_allclose(cs[:, 0], np.cos(small), rtol=4.5e-16, atol=0)
    np.testing.assert_allclose(cs[:, 1], np.sin(small), rtol=4.5e-16, atol=1e-300)
    big = np.append(small, 0.7)
    cs = np.asarray(twist_cos_sin(jnp.asarray(big)))
    np.testing.assert_array_equal(cs[:, 0], np.asarray(jnp.cos(jnp.asarray(big))))
    np.testing.assert_array_equal(cs[:, 1], np.asarray(jnp.sin(jnp.asarray(big))))
    x = jnp.asarray(small[:50])
    g = jax.grad(lambda a: jnp.sum(twist_cos_sin(a) * jnp.asarray([1.0, 2.0])))(x)
    np.testing.assert_allclose(np.asarray(g), -np.sin(small[:50]) + 2 * np.cos(small[:50]), rtol=1e-12)
