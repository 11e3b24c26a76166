"""Six planar walls of a box: velocity-controlled or servo-controlled to a target stress.

Wall w in 0..5 is, in order, x-, x+, y-, y+, z-, z+ (axis = w // 2, side = w % 2).
Its inward normal is +e_axis for the low wall and -e_axis for the high wall.
Stresses are compressive positive: the summed normal contact force on the wall over
the current face area (docs/model.md §7); strains from wall positions, compression positive.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import _host as host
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
    target_stress: (6,) Pa    (a following wall: the followed axis's stress of the last step)
    follow:        (6,) int32 axis whose current stress a servo wall follows as its target
                              (-1: its own ``target_stress``); the biaxial test's y walls
                              follow z, so sigma_y = sigma_z at every step
    gain:          ()         servo gain, below 1 (docs/model.md §7)
    max_speed:     ()  m/s    servo velocity cap
    integral_gain: ()         servo integral gain kappa (0 = PFC's proportional servo)
    servo_integral:(6,) m/s   accumulated integral part of the outward servo speed
    force:         (6,) N     normal force of the last step (compression positive)
    stiffness:     (6,) N/m   summed normal stiffness of the wall's contacts, last step
    overflow:      () bool    sticky: the walls had more candidate spheres than ``capacity``
    near:          (K,) int32 candidate sphere-wall pairs as wall * N + sphere, ascending, ``PAD``
                              after the last (K = capacity): every sphere within 1.5 skin of an
                              active wall at the last selection (``refresh``)
    near_at:       (6,) m     wall positions at that selection (inf: select at the next step)
    near_active:   (6,) bool  ``active`` at that selection (a change reselects)
    shear:         (K, 3) N   sphere-wall shear force history, one row per candidate pair
    capacity:      static int most candidate pairs of all walls together (grown on the host
                              on overflow; ``fit_capacity`` sizes it for the active walls)

    Candidates (a Verlet list for the walls): a sphere that touches a wall is within
    1.5 skin of it at the last selection, because selections happen whenever the neighbour
    list rebuilds (so a sphere has moved by at most skin since: skin / 2 since the list's
    build and skin / 2 from there to the selection), whenever a wall has moved by more
    than skin / 2 and whenever a wall is switched on or off. Inactive walls have no
    candidates (a uniaxial test evaluates its two platens' spheres only). The touching
    test itself is exact every step.
    """

    position: jnp.ndarray
    initial: jnp.ndarray
    velocity: jnp.ndarray
    active: jnp.ndarray
    servo: jnp.ndarray
    target_stress: jnp.ndarray
    follow: jnp.ndarray
    gain: jnp.ndarray
    max_speed: jnp.ndarray
    integral_gain: jnp.ndarray
    servo_integral: jnp.ndarray
    force: jnp.ndarray
    stiffness: jnp.ndarray
    overflow: jnp.ndarray
    near: jnp.ndarray
    near_at: jnp.ndarray
    near_active: jnp.ndarray
    shear: jnp.ndarray
    capacity: int = static_field(default=64)


PAD = np.iinfo(np.int32).max  # padding of ``Walls.near`` (sorts after every pair)


def box_walls(lo, hi, dtype=jnp.float64, gain: float = 0.5, max_speed: float = 1.0, capacity: int = 64,
              integral_gain: float = 0.02) -> Walls:
    """Six fixed, active walls on the box [lo, hi] (each (3,) m), with room for ``capacity``
    candidate sphere-wall pairs before the overflow flag grows it (``scene.init_state`` fits it)."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(hi > lo):
        raise ValueError(f"box walls need lo < hi on every axis, got lo={lo}, hi={hi}")
    if not 0 < gain < 1:
        raise ValueError(f"servo gain must be in (0, 1), got {gain}")
    if not 0 <= integral_gain < 1:
        raise ValueError(f"servo integral gain must be in [0, 1), got {integral_gain}")
    pos = jnp.asarray(np.stack([lo, hi], axis=1).reshape(6).astype(dtype))
    z = host.zeros(6, dtype)
    return Walls(
        position=pos, initial=pos, velocity=z, active=host.ones(6, bool), servo=host.zeros(6, bool),
        target_stress=z, follow=host.full(6, -1, np.int32), gain=jnp.asarray(np.asarray(gain, dtype)),
        max_speed=jnp.asarray(np.asarray(max_speed, dtype)),
        integral_gain=jnp.asarray(np.asarray(integral_gain, dtype)), servo_integral=z,
        force=z, stiffness=z, overflow=host.zeros((), bool),
        near=host.full((int(capacity),), PAD, np.int32), near_at=host.full(6, np.inf, dtype),
        near_active=host.ones(6, bool), shear=host.zeros((int(capacity), 3), dtype), capacity=int(capacity),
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


def _close(p: Particles, w: Walls, margin, xp=jnp) -> jnp.ndarray:
    """(6, N) bool: sphere within ``margin`` m of an active wall (``xp=numpy``: on the host)."""
    pos, radius, position, active = (xp.asarray(a) for a in (p.pos, p.radius, w.position, w.active))
    axis = xp.asarray(AXIS)
    inward = xp.asarray(INWARD, pos.dtype)
    gap = inward[:, None] * (pos[:, axis].T - position[:, None]) - radius[None, :]
    return (gap < margin) & active[:, None]


def _select(p: Particles, w: Walls, margin) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(K,) candidate pairs wall * N + sphere (ascending, PAD after) of the spheres within
    ``margin`` m of an active wall, and their count () (``neighbours.compact``)."""
    n = p.n
    if 6 * n >= PAD:
        raise ValueError(f"walls: {n} particles; the wall candidates handle fewer than {PAD // 6}")
    index, count = neighbours.compact(_close(p, w, margin).reshape(-1), w.capacity)
    return jnp.where(index < 6 * n, index, PAD).astype(jnp.int32), count


def refresh(w: Walls, p: Particles, skin, force) -> Walls:
    """Reselect the wall candidates if ``force`` (() bool: the neighbour list rebuilds in
    this step), a wall moved by more than skin / 2 since the last selection or a wall was
    switched on or off; the shear history follows each pair (a new candidate starts at
    zero). More candidates than ``capacity`` set ``overflow``. Jit-able (``lax.cond``)."""
    moved = jnp.any(jnp.abs(w.position - w.near_at) > 0.5 * skin) | jnp.any(w.active != w.near_active)

    def select(w):
        near, count = _select(p, w, 1.5 * skin)
        # The old candidates (ascending, PAD last) are the keys of their history.
        shear = neighbours.history_by_key(w.near, w.shear, near, near != PAD)
        return w.replace(near=near, near_at=w.position, near_active=w.active, shear=shear,
                         overflow=w.overflow | (count > w.capacity))

    return jax.lax.cond(force | moved, select, lambda w: w, w)


def fit_capacity(w: Walls, p: Particles, skin: float, factor: float = 1.5) -> Walls:
    """The walls with a capacity for ``factor`` times the candidates of the active walls
    now (at least 64, a multiple of 8), host side. Kept as it is if that is within a factor
    2 above the fitted size (no recompilation for small changes); candidates reselected at
    the next step either way."""
    if not float(skin) > 0:
        raise ValueError(f"walls.fit_capacity: skin must be > 0 m, got {skin!r}")
    if not factor >= 1:
        raise ValueError(f"walls.fit_capacity: factor must be >= 1, got {factor!r}")
    count = int(np.sum(_close(p, w, 1.5 * float(skin), np)))
    fitted = neighbours.vector_multiple(max(64, int(np.ceil(factor * count))))
    if fitted <= w.capacity <= 2 * fitted:
        return w.replace(near_at=host.full(6, np.inf, w.near_at.dtype))
    return with_capacity(w, fitted)


def layer_capacity(w: Walls, radius) -> int:
    """The most spheres of ``radius`` (N,) m that can touch the active faces: a face holds at
    most area / (pi r_min^2) non-overlapping spheres (plus 16 per face), host side. For
    scenes whose candidates will grow far beyond today's (genesis: radii expanding)."""
    r_min = float(np.min(np.asarray(radius)))
    areas = np.asarray(face_areas(w))[np.asarray(w.active)]
    per_face = np.minimum(np.ceil(areas / (np.pi * r_min**2)) + 16, np.asarray(radius).size)
    return max(64, int(per_face.sum()))


def of_spheres(p: Particles, w: Walls, dt) -> PairGeometry:
    """Geometry of the sphere-wall pairs of the candidates ``w.near`` (K).

    Body i is the wall (translating with its velocity), body j the sphere. Valid: the
    touching candidates of active walls. ``w`` must be refreshed (``refresh``).
    """
    n = p.n
    dtype = p.pos.dtype
    real = w.near != PAD
    flat = jnp.where(real, w.near, 0)
    wall, sphere = flat // n, flat % n
    axis = jnp.asarray(AXIS)[wall]
    inward = jnp.asarray(INWARD, dtype)[wall]
    e_axis = jnp.eye(3, dtype=dtype)[axis]  # (K, 3)
    normal = inward[:, None] * e_axis
    x = p.pos[sphere]
    r = p.radius[sphere]
    coord = jnp.sum(x * e_axis, axis=-1)
    dist = inward * (coord - w.position[wall])
    overlap = r - dist
    valid = real & w.active[wall] & (overlap > 0)
    cp = x - (r - 0.5 * jnp.maximum(overlap, 0.0))[:, None] * normal
    om = p.omega[sphere]
    v_sphere = p.vel[sphere] + jnp.cross(om, cp - x)
    du = (v_sphere - w.velocity[wall][:, None] * e_axis) * dt
    dtheta = om * dt
    return PairGeometry(
        i=wall.astype(jnp.int32), j=sphere.astype(jnp.int32), valid=valid, normal=normal, distance=dist,
        overlap=jnp.where(valid, overlap, -1.0), contact_point=cp, r_min=r, length=r,
        du=jnp.where(valid[:, None], du, 0.0), dtheta=jnp.where(valid[:, None], dtheta, 0.0),
        frame_twist=jnp.where(valid, 0.5 * jnp.sum(dtheta * normal, axis=-1), 0.0),
    )


def shear_history(w: Walls) -> linear_contact.History:
    """The wall contacts' history as the linear contact law takes it (K rows)."""
    return linear_contact.History(shear=w.shear)


def advance(w: Walls, normal_force: jnp.ndarray, stiffness: jnp.ndarray, dt) -> Walls:
    """Record wall forces, apply the servo law and move the walls by one step.

    normal_force (6,) N (compression positive), stiffness (6,) N/m.
    Servo (docs/model.md §7): outward speed G (sigma - sigma_target), G = gain A / (k_wall dt),
    so one step corrects the stress error by the fraction ``gain``; capped at max_speed.
    A proportional servo lags a target by a constant error while the sample dilates at a
    steady rate (ramp input); an integral term, ``integral_gain`` x the proportional speed
    accumulated each step, removes that lag. For an exact wall stiffness the loop
    e' = (1 - g) e - J, J' = J + kappa g e is stable for 0 < kappa < 1; we use small kappa.
    A wall with ``follow`` >= 0 takes as its target the mean stress of the followed axis's
    two walls in this step (a moving target: the integral term removes the lag of a
    steadily rising one, as for a dilating sample).
    """
    area = face_areas(w)
    sigma = normal_force / area
    axis_sigma = 0.5 * (sigma[0::2] + sigma[1::2])
    target = jnp.where(w.follow >= 0, axis_sigma[jnp.clip(w.follow, 0, 2)], w.target_stress)
    k = jnp.maximum(stiffness, 1e-12)
    on = w.servo & w.active
    error = sigma - target
    proportional = jnp.clip(w.gain * area / (k * dt) * error, -w.max_speed, w.max_speed)
    integral = jnp.where(on, jnp.clip(w.servo_integral + w.integral_gain * proportional, -w.max_speed, w.max_speed), 0.0)
    speed_out = jnp.clip(proportional + integral, -w.max_speed, w.max_speed)
    # Outward is -axis for the low wall and +axis for the high wall.
    servo_velocity = -jnp.asarray(INWARD, w.position.dtype) * speed_out
    velocity = jnp.where(w.servo & w.active, servo_velocity, w.velocity)
    return w.replace(position=w.position + velocity * dt, velocity=velocity, force=normal_force, stiffness=stiffness,
                     servo_integral=integral, target_stress=target)


def with_capacity(w: Walls, capacity: int) -> Walls:
    """The same walls with room for ``capacity`` candidate pairs (rounded up by
    ``neighbours.vector_multiple``) and the overflow flag cleared; the candidates and their
    shear history are kept (cut or padded) and reselected at the next step, which carries
    the history over by pair."""
    if int(capacity) != capacity or capacity < 1:
        raise ValueError(f"walls.with_capacity: capacity must be a positive integer, got {capacity!r}")
    c = neighbours.vector_multiple(capacity)
    k = min(c, w.capacity)
    near = np.full((c,), PAD, np.int32)
    near[:k] = np.asarray(w.near)[:k]
    shear = np.zeros((c, 3), w.shear.dtype)
    shear[:k] = np.asarray(w.shear)[:k]
    return Walls(**{**{f: getattr(w, f) for f in w.__dataclass_fields__}, "capacity": c,
                    "overflow": host.zeros((), bool), "near": jnp.asarray(near), "shear": jnp.asarray(shear),
                    "near_at": host.full(6, np.inf, w.near_at.dtype)})


def reaction(geom: PairGeometry, force_on_sphere: jnp.ndarray, n: int) -> jnp.ndarray:
    """(6,) normal force on each wall from the sphere-wall forces (compression positive)."""
    fn = jnp.sum(force_on_sphere * geom.normal, axis=-1)  # push on the sphere away from the wall
    return jax.ops.segment_sum(fn, geom.i, num_segments=6)  # padded rows carry zero force
