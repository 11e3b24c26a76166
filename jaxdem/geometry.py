"""Pair geometry: what every force law sees of two bodies in contact.

Conventions (shared by all laws, see ``jaxdem.laws.base``):

* A pair is (i, j). ``normal`` is the unit vector from body i to body j.
* ``overlap`` = R_i + R_j - distance, positive when the spheres overlap.
* ``du`` is the increment over one step of the displacement of the contact point
  of j relative to that of i, rotations included:
  ``du = dt * [(v_j + w_j x (c - x_j)) - (v_i + w_i x (c - x_i))]``.
  Hence ``du . normal > 0`` when the pair opens.
* ``dtheta = dt * (w_j - w_i)`` is the relative rotation increment.
* ``frame_twist = dt/2 * (w_i + w_j) . normal`` is the spin of the contact frame
  about the normal over the step; laws pass it to ``rotate_shear`` so stored shear
  vectors follow a rigid rotation of the pair (``None``: not tracked, taken as 0).
* Forces and moments returned by a law act on body j; body i gets the opposite.

For a sphere-wall pair, body i is the wall (zero velocity except its own
translation), ``r_min = R`` and ``length = R`` (docs/model.md §4: L = R for a wall).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxdem._pytree import pytree_dataclass


@pytree_dataclass
class PairGeometry:
    """Geometry of P pairs (padded slots have ``valid`` False).

    Fields (shape, SI units):
      i, j:          (P,) int32    body indices (meaningful only where valid)
      valid:         (P,) bool     slot holds a real pair
      normal:        (P, 3)        unit normal from i to j (a safe unit vector in padded slots)
      distance:      (P,) m        centre distance (or sphere-wall distance)
      overlap:       (P,) m        R_i + R_j - distance (positive in contact)
      contact_point: (P, 3) m      point where forces act
      r_min:         (P,) m        min(R_i, R_j) (sphere radius for a wall)
      length:        (P,) m        R_i + R_j (R for a wall), the L of k = A E / L
      du:            (P, 3) m      relative displacement increment of the contact point (j minus i)
      dtheta:        (P, 3) rad    relative rotation increment (j minus i)
      frame_twist:   (P,) rad      frame spin about normal over the step (optional, None = 0)
      arm:           (P,) m        sphere-sphere pairs: contact point = x_i + arm * normal, so the
                                   lever arms are arm n (from i) and (arm - distance) n (from j)
                                   (optional, None: levers from ``contact_point``)
      twist_cos_sin: (P, 2)        cos and sin of ``frame_twist``, computed once for all the
                                   laws' rotated vectors (optional, None: from frame_twist)
    """

    i: jnp.ndarray
    j: jnp.ndarray
    valid: jnp.ndarray
    normal: jnp.ndarray
    distance: jnp.ndarray
    overlap: jnp.ndarray
    contact_point: jnp.ndarray
    r_min: jnp.ndarray
    length: jnp.ndarray
    du: jnp.ndarray
    dtheta: jnp.ndarray
    frame_twist: jnp.ndarray | None = None
    arm: jnp.ndarray | None = None
    twist_cos_sin: jnp.ndarray | None = None


def frame_rotation(geom: PairGeometry):
    """What ``laws.base.rotate_shear`` takes as ``twist``: (cos, sin) arrays (P,) where the
    geometry holds them, else the angle ``frame_twist`` (or None)."""
    if geom.twist_cos_sin is not None:
        return geom.twist_cos_sin[:, 0], geom.twist_cos_sin[:, 1]
    return geom.frame_twist


def materialize(x: jnp.ndarray) -> jnp.ndarray:
    """x, computed once and stored (a fusion boundary for XLA's CPU backend).

    XLA fuses a chain of elementwise operations into each of its consumers and recomputes
    it there; a chain read by many consumers (a law's final force, read by the torque
    cross products, both sides of the scatter, the energy) is then evaluated many times
    over, and inside concatenations as unvectorised branches. ``optimization_barrier`` is
    dropped by the CPU compiler; a reduction is not: x is returned as the sum over a
    trailing axis of (x, 0 x), whose loop-invariant operand the compiler evaluates once.
    Exact for finite x (x * 1 + x * 0 = x; -0.0 becomes +0.0); non-finite x gives NaN.
    """
    w = jnp.asarray([1.0, 0.0], x.dtype)
    return jnp.sum(x[..., None] * w, axis=-1)


# Below this |angle| (rad), cos and sin are their Taylor series to x^4 and x^5: the next
# terms, x^6 / 720 and x^7 / 5040, are below 2e-21 and 2e-25, under float64's rounding.
_SERIES_ANGLE = 1e-3


def twist_cos_sin(angle: jnp.ndarray) -> jnp.ndarray:
    """(P, 2) cos and sin of the frame twist angles (P,) rad, stored once.

    A stable quasi-static step turns a contact frame by 1e-9 to 1e-6 rad, where float64
    cos and sin (range reduction and a polynomial each) cost as much as a whole law; when
    every angle is below ``_SERIES_ANGLE`` the short series give the same numbers (to
    rounding) at a fraction of the cost. Otherwise (one fast spin is enough) jnp.cos and
    jnp.sin are used for all pairs.
    """
    def series(x):
        x2 = x * x
        return jnp.stack([1.0 - x2 * (0.5 - x2 / 24.0), x * (1.0 - x2 * (1.0 / 6.0 - x2 / 120.0))], axis=-1)

    def exact(x):
        return jnp.stack([jnp.cos(x), jnp.sin(x)], axis=-1)

    small = jnp.all(jnp.abs(angle) < _SERIES_ANGLE)
    return jax.lax.cond(small, series, exact, angle)


def safe_norm(v: jnp.ndarray, axis: int = -1, eps: float = 1e-30) -> jnp.ndarray:
    """Euclidean norm whose gradient is finite (zero) at v = 0."""
    sq = jnp.sum(v * v, axis=axis)
    safe = jnp.where(sq > eps, sq, 1.0)
    return jnp.where(sq > eps, jnp.sqrt(safe), 0.0)


def of_pairs(pos, vel, omega, radius, i, j, valid, dt) -> PairGeometry:
    """Geometry of sphere-sphere pairs (i, j).

    Args:
      pos, vel, omega: (N, 3) positions (m), velocities (m/s), angular velocities (rad/s).
      radius: (N,) m.
      i, j, valid: (P,) pair indices and mask.
      dt: timestep (s).
    Padded slots get a harmless geometry (far apart, +z normal) so no NaN reaches
    a gradient.
    """
    d = pos[j] - pos[i]
    dist = safe_norm(d)
    ok = valid & (dist > 0)
    safe_dist = jnp.where(ok, dist, 1.0)
    normal = materialize(jnp.where(ok[:, None], d / safe_dist[:, None], jnp.array([0.0, 0.0, 1.0], d.dtype)))
    ri, rj = radius[i], radius[j]
    overlap = jnp.where(valid, ri + rj - dist, -1.0)
    # Contact point: middle of the overlap region, on the line of centres.
    arm = ri - 0.5 * jnp.maximum(overlap, 0.0)
    cp = pos[i] + arm[:, None] * normal
    vc_i = vel[i] + jnp.cross(omega[i], cp - pos[i])
    vc_j = vel[j] + jnp.cross(omega[j], cp - pos[j])
    du = (vc_j - vc_i) * dt
    dtheta = (omega[j] - omega[i]) * dt
    twist = jnp.where(valid, 0.5 * dt * jnp.sum((omega[i] + omega[j]) * normal, axis=-1), 0.0)
    # Stored once: every law of the pair turns its vectors by it (up to three per bond slot).
    twist_cs = twist_cos_sin(twist)
    return PairGeometry(
        i=i, j=j, valid=valid, normal=normal, distance=dist, overlap=overlap,
        contact_point=cp, r_min=jnp.minimum(ri, rj), length=ri + rj,
        du=materialize(jnp.where(valid[:, None], du, 0.0)), dtheta=materialize(jnp.where(valid[:, None], dtheta, 0.0)),
        frame_twist=twist, arm=arm, twist_cos_sin=twist_cs,
    )
