"""Six planar walls of a box: velocity-controlled or servo-controlled to a target stress.

Wall w in 0..5 is, in order, x-, x+, y-, y+, z-, z+ (axis = w // 2, side = w % 2).
Its inward normal is +e_axis for the low wall and -e_axis for the high wall.
Stresses are compressive positive: the summed normal contact force on the wall over
the current face area (SPEC 6.4); strains from wall positions, compression positive.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem._pytree import pytree_dataclass, static_field
from jaxdem import neighbours
from jaxdem.geometry import PairGeometry
from jaxdem.laws import linear_contact
from jaxdem.state import Particles

AXIS = np.array([0, 0, 1, 1, 2, 2])
# +1 for low walls (inward normal +e_axis), -1 for high walls.
INWARD = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


@pytree_dataclass
class Walls:
    """Box walls (SI units, compression positive).

    position:      (6,) m     wall coordinate along its axis (x-, x+, y-, y+, z-, z+)
    initial:       (6,) m     positions at the start of loading (strain reference)
    velocity:      (6,) m/s   wall velocity along +axis (used as-is where not servo)
    active:        (6,) bool  inactive walls exert no force (a free face)
    servo:         (6,) bool  velocity follows the servo law towards target_stress
    target_stress: (6,) Pa
    gain:          ()         servo gain, below 1 (SPEC 6.4)
    max_speed:     ()  m/s    servo velocity cap
    integral_gain: ()         servo integral gain kappa (0 = PFC's proportional servo)
    servo_integral:(6,) m/s   accumulated integral part of the outward servo speed
    force:         (6,) N     normal force of the last step (compression positive)
    stiffness:     (6,) N/m   summed normal stiffness of the wall's contacts, last step
    overflow:      () bool    sticky: a wall had more candidate spheres than ``capacity``
    near:          (6, K) int32 candidate spheres of each wall, ascending, ``PAD`` after the
                              last (K = capacity): every sphere within 1.5 skin of the wall
                              at the last selection (``refresh``)
    near_at:       (6,) m     wall positions at that selection (inf: select at the next step)
    shear:         (6, K, 3) N sphere-wall shear force history, one row per candidate
    capacity:      static int most candidate spheres per wall (grown on the host on overflow)

    Candidates (a Verlet list for the walls): a sphere that touches a wall is within
    1.5 skin of it at the last selection, because selections happen whenever the neighbour
    list rebuilds (so a sphere has moved by at most skin since: skin / 2 since the list's
    build and skin / 2 from there to the selection) and whenever a wall has moved by more
    than skin / 2. The touching test itself is exact every step.
    """

    position: jnp.ndarray
    initial: jnp.ndarray
    velocity: jnp.ndarray
    active: jnp.ndarray
    servo: jnp.ndarray
    target_stress: jnp.ndarray
    gain: jnp.ndarray
    max_speed: jnp.ndarray
    integral_gain: jnp.ndarray
    servo_integral: jnp.ndarray
    force: jnp.ndarray
    stiffness: jnp.ndarray
    overflow: jnp.ndarray
    near: jnp.ndarray
    near_at: jnp.ndarray
    shear: jnp.ndarray
    capacity: int = static_field(default=64)


PAD = np.iinfo(np.int32).max  # padding of ``Walls.near`` (sorts after every sphere index)


def box_walls(lo, hi, dtype=jnp.float64, gain: float = 0.5, max_speed: float = 1.0, capacity: int = 64,
              integral_gain: float = 0.02) -> Walls:
    """Six fixed, active walls on the box [lo, hi] (each (3,) m), each able to touch
    ``capacity`` spheres before the overflow flag grows it."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(hi > lo):
        raise ValueError(f"box walls need lo < hi on every axis, got lo={lo}, hi={hi}")
    if not 0 < gain < 1:
        raise ValueError(f"servo gain must be in (0, 1), got {gain}")
    if not 0 <= integral_gain < 1:
        raise ValueError(f"servo integral gain must be in [0, 1), got {integral_gain}")
    pos = jnp.asarray(np.stack([lo, hi], axis=1).reshape(6), dtype)
    z = jnp.zeros(6, dtype)
    return Walls(
        position=pos, initial=pos, velocity=z, active=jnp.ones(6, bool), servo=jnp.zeros(6, bool),
        target_stress=z, gain=jnp.asarray(gain, dtype), max_speed=jnp.asarray(max_speed, dtype),
        integral_gain=jnp.asarray(integral_gain, dtype), servo_integral=z,
        force=z, stiffness=z, overflow=jnp.zeros((), bool),
        near=jnp.full((6, int(capacity)), PAD, jnp.int32), near_at=jnp.full(6, jnp.inf, dtype),
        shear=jnp.zeros((6, int(capacity), 3), dtype), capacity=int(capacity),
    )


def lengths(w: Walls) -> jnp.ndarray:
    """(3,) current box edge lengths (m)."""
    return w.position[1::2] - w.position[0::2]


def face_areas(w: Walls) -> jnp.ndarray:
    """(6,) current area of each face (m^2): the product of the other two edge lengths."""
    ell = lengths(w)
    a = jnp.stack([ell[1] * ell[2], ell[0] * ell[2], ell[0] * ell[1]])
    return jnp.repeat(a, 2)


def stresses(w: Walls) -> jnp.ndarray:
    """(6,) normal stress on each wall (Pa, compression positive)."""
    return w.force / face_areas(w)


def strains(w: Walls) -> jnp.ndarray:
    """(3,) normal strains along x, y, z from wall positions (compression positive)."""
    l0 = w.initial[1::2] - w.initial[0::2]
    return (l0 - lengths(w)) / l0


def _select(p: Particles, w: Walls, margin) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(6, K) candidates of each wall (gap below ``margin`` m, ascending, PAD after) and
    their counts (6,), by ``lax.top_k`` of the keys N - k (XLA's partial sort; a prefix
    count with ``jnp.nonzero`` is a serial scatter over N on CPU). float32 keys are exact
    below 2^24 particles."""
    n = p.n
    if n >= 2**24:
        raise ValueError(f"walls: {n} particles; the wall contact selection handles fewer than 2**24")
    axis = jnp.asarray(AXIS)
    inward = jnp.asarray(INWARD, p.pos.dtype)
    gap = inward[:, None] * (p.pos[:, axis].T - w.position[:, None]) - p.radius[None, :]  # (6, N)
    close = gap < margin
    key = jnp.where(close, (n - jnp.arange(n)).astype(jnp.float32), jnp.float32(-1))
    top, _ = jax.lax.top_k(key, w.capacity)
    near = jnp.where(top > 0, n - top.astype(jnp.int32), PAD)
    return near, jnp.sum(close, axis=1)


def refresh(w: Walls, p: Particles, skin, force) -> Walls:
    """Reselect the wall candidates if ``force`` (() bool: the neighbour list rebuilds in
    this step) or a wall moved by more than skin / 2 since the last selection; the shear
    history follows each sphere (a new candidate starts at zero). More candidates than
    ``capacity`` on a wall sets ``overflow``. Jit-able (``lax.cond``)."""
    moved = jnp.any(jnp.abs(w.position - w.near_at) > 0.5 * skin)

    def select(w):
        near, count = _select(p, w, 1.5 * skin)
        # Per wall, the old candidates (ascending, PAD last) are the keys of their history.
        shear = jax.vmap(lambda old, h, new: neighbours.history_by_key(old, h, new, new != PAD))(w.near, w.shear, near)
        return w.replace(near=near, near_at=w.position, shear=shear,
                         overflow=w.overflow | jnp.any(count > w.capacity))

    return jax.lax.cond(force | moved, select, lambda w: w, w)


def of_spheres(p: Particles, w: Walls, dt) -> PairGeometry:
    """Geometry of the sphere-wall pairs of the candidates ``w.near`` (6 K, wall-major).

    Body i is the wall (translating with its velocity), body j the sphere. Valid: the
    touching candidates of active walls. ``w`` must be refreshed (``refresh``).
    """
    k_cap = w.capacity
    dtype = p.pos.dtype
    axis = jnp.asarray(AXIS)
    inward = jnp.asarray(INWARD, dtype)
    real = w.near != PAD
    pick = jnp.where(real, w.near, 0)  # (6, K)
    x = p.pos[pick]  # (6, K, 3)
    r = p.radius[pick]
    normal6 = jnp.zeros((6, 3), dtype).at[jnp.arange(6), axis].set(inward)
    normal = jnp.broadcast_to(normal6[:, None, :], (6, k_cap, 3))
    coord = jnp.take_along_axis(x, jnp.broadcast_to(axis[:, None, None], (6, k_cap, 1)), axis=2)[..., 0]
    dist = inward[:, None] * (coord - w.position[:, None])
    overlap = r - dist
    valid = real & w.active[:, None] & (overlap > 0)
    cp = x - (r - 0.5 * jnp.maximum(overlap, 0.0))[..., None] * normal
    om = p.omega[pick]
    v_sphere = p.vel[pick] + jnp.cross(om, cp - x)
    e_axis = jnp.zeros((6, 3), dtype).at[jnp.arange(6), axis].set(1.0)
    v_wall = (w.velocity[:, None] * e_axis)[:, None, :]  # (6, 1, 3)
    du = (v_sphere - v_wall) * dt
    dtheta = om * dt
    flat = lambda a: a.reshape((6 * k_cap,) + a.shape[2:])
    vf = flat(valid)
    return PairGeometry(
        i=jnp.repeat(jnp.arange(6, dtype=jnp.int32), k_cap), j=flat(pick).astype(jnp.int32),
        valid=vf, normal=flat(normal), distance=flat(dist),
        overlap=jnp.where(vf, flat(overlap), -1.0), contact_point=flat(cp),
        r_min=flat(r), length=flat(r),
        du=jnp.where(vf[:, None], flat(du), 0.0), dtheta=jnp.where(vf[:, None], flat(dtheta), 0.0),
        frame_twist=jnp.where(vf, 0.5 * jnp.sum(flat(dtheta) * flat(normal), axis=-1), 0.0),
    )


def shear_history(w: Walls) -> linear_contact.History:
    """The wall contacts' history as the linear contact law takes it (6 K rows)."""
    return linear_contact.History(shear=w.shear.reshape(-1, 3))


def advance(w: Walls, normal_force: jnp.ndarray, stiffness: jnp.ndarray, dt) -> Walls:
    """Record wall forces, apply the servo law and move the walls by one step.

    normal_force (6,) N (compression positive), stiffness (6,) N/m.
    Servo (SPEC 6.4): outward speed G (sigma - sigma_target), G = gain A / (k_wall dt),
    so one step corrects the stress error by the fraction ``gain``; capped at max_speed.
    A proportional servo lags a target by a constant error while the sample dilates at a
    steady rate (ramp input); an integral term, ``integral_gain`` x the proportional speed
    accumulated each step, removes that lag. For an exact wall stiffness the loop
    e' = (1 - g) e - J, J' = J + kappa g e is stable for 0 < kappa < 1; we use small kappa.
    """
    area = face_areas(w)
    sigma = normal_force / area
    k = jnp.maximum(stiffness, 1e-12)
    on = w.servo & w.active
    proportional = jnp.clip(w.gain * area / (k * dt) * (sigma - w.target_stress), -w.max_speed, w.max_speed)
    integral = jnp.where(on, jnp.clip(w.servo_integral + w.integral_gain * proportional, -w.max_speed, w.max_speed), 0.0)
    speed_out = jnp.clip(proportional + integral, -w.max_speed, w.max_speed)
    # Outward is -axis for the low wall and +axis for the high wall.
    servo_velocity = -jnp.asarray(INWARD, w.position.dtype) * speed_out
    velocity = jnp.where(w.servo & w.active, servo_velocity, w.velocity)
    return w.replace(position=w.position + velocity * dt, velocity=velocity, force=normal_force, stiffness=stiffness,
                     servo_integral=integral)


def with_capacity(w: Walls, capacity: int) -> Walls:
    """The same walls with another candidate capacity and the overflow flag cleared; the
    candidates and their shear history are kept (cut or padded) and reselected at the next
    step, which carries the history over by sphere."""
    c = int(capacity)
    k = min(c, w.capacity)
    near = jnp.full((6, c), PAD, jnp.int32).at[:, :k].set(w.near[:, :k])
    shear = jnp.zeros((6, c, 3), w.shear.dtype).at[:, :k].set(w.shear[:, :k])
    return Walls(**{**{f: getattr(w, f) for f in w.__dataclass_fields__}, "capacity": c,
                    "overflow": jnp.zeros((), bool), "near": near, "shear": shear,
                    "near_at": jnp.full(6, jnp.inf, w.near_at.dtype)})


def reaction(geom: PairGeometry, force_on_sphere: jnp.ndarray, n: int) -> jnp.ndarray:
    """(6,) normal force on each wall from the sphere-wall forces (compression positive)."""
    fn = jnp.sum(force_on_sphere * geom.normal, axis=-1)  # push on the sphere away from the wall
    return jnp.sum(fn.reshape(6, -1), axis=1)  # the pairs are wall-major
