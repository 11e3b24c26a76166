"""Linear contact law (docs/model.md §4; PFC "linear", YADE FrictPhys): every touching pair.

Normal force, compression positive, no tension: F_n = max(0, k_n * overlap), acting
along +normal on body j (it pushes j away from i). Incremental shear force
F_s <- rotate_shear(F_s, n) - k_s du_s, with du_s = du - (du.n) n the tangential part of
the relative contact displacement increment; Coulomb limit |F_s| <= mu F_n, scaled back
onto the limit on slip. Stiffnesses k_n = A E_c / L with A = pi r_min^2, L =
``geom.length``, and k_s = k_n / k_ratio.

The stored shear force is reset to zero in slots that are not touching (overlap <= 0)
or not valid, so a contact that opens forgets its shear.
"""
from __future__ import annotations

import jax.numpy as jnp

from jaxdem import _host as host
from jaxdem._pytree import pytree_dataclass
from jaxdem.geometry import PairGeometry, frame_rotation, materialize, safe_norm
from jaxdem.laws.base import PairForces, PairStiffness, check_fields, rotate_shear


@pytree_dataclass
class Params:
    """Linear contact parameters (scalars or arrays broadcastable to (P,)).

    E_c:      Pa  effective contact modulus (k_n = pi r_min^2 E_c / L)
    k_ratio:  -   normal to shear stiffness ratio k_n / k_s (k_r in PFC)
    friction: -   Coulomb friction coefficient mu
    """

    E_c: jnp.ndarray
    k_ratio: jnp.ndarray
    friction: jnp.ndarray


@pytree_dataclass
class History:
    """shear: (P, 3) N  stored shear force on body j (in the contact plane)."""

    shear: jnp.ndarray


def check_params(params: Params, where: str = "linear contact Params") -> Params:
    """Raise ValueError naming the bad value (concrete parameters only); returns params."""
    check_fields(params, where, (
        ("E_c", lambda v: v > 0, "> 0 Pa"),
        ("k_ratio", lambda v: v > 0, "> 0"),
        ("friction", lambda v: v >= 0, ">= 0"),
    ))
    return params


def init_history(n_pairs: int, dtype=jnp.float64) -> History:
    """Zero shear history for ``n_pairs`` slots."""
    return History(shear=host.zeros((n_pairs, 3), dtype))


def _normal_stiffness(geom: PairGeometry, params: Params, touching: jnp.ndarray) -> jnp.ndarray:
    """k_n (P,) N/m where touching; 1 elsewhere so later divisions stay finite."""
    dtype = geom.overlap.dtype
    length = jnp.where(touching, geom.length, 1.0)
    k_n = jnp.pi * geom.r_min**2 * jnp.asarray(params.E_c, dtype) / length
    return jnp.where(touching, k_n, 1.0)


def forces(geom: PairGeometry, history: History, params: Params, *, step=None) -> tuple[PairForces, History]:
    """Contact forces on body j and the new shear history. ``step`` is ignored.

    Returns PairForces (force (P, 3) N at ``geom.contact_point``, moment (P, 3) zero,
    energy (P,) J = F_n^2 / (2 k_n) + |F_s|^2 / (2 k_s)) and History.
    """
    dtype = geom.overlap.dtype
    n = geom.normal
    touching = geom.valid & (geom.overlap > 0)
    k_n = _normal_stiffness(geom, params, touching)
    k_s = k_n / jnp.asarray(params.k_ratio, dtype)
    f_n = jnp.where(touching, k_n * geom.overlap, 0.0)

    du_s = geom.du - jnp.sum(geom.du * n, axis=-1, keepdims=True) * n
    f_s = rotate_shear(history.shear, n, frame_rotation(geom)) - k_s[:, None] * du_s
    cap = jnp.asarray(params.friction, dtype) * f_n
    mag = safe_norm(f_s)
    slip = mag > cap
    f_s = f_s * jnp.where(slip, cap / jnp.where(slip, mag, 1.0), 1.0)[:, None]
    # Stored once: the history, the force and the energy read it (else XLA computes the
    # chain above twice, for the history and for the force).
    f_s = materialize(jnp.where(touching[:, None], f_s, 0.0))

    fs_sq = jnp.sum(f_s * f_s, axis=-1)
    energy = jnp.where(touching, f_n**2 / (2.0 * k_n) + fs_sq / (2.0 * k_s), 0.0)
    out = PairForces(force=f_n[:, None] * n + f_s, moment=jnp.zeros_like(f_s), energy=energy)
    return out, History(shear=f_s)


def stiffness(geom: PairGeometry, history: History, params: Params) -> PairStiffness:
    """Translational k_n (N/m) where touching, else 0; rotational 0 (no moments)."""
    touching = geom.valid & (geom.overlap > 0)
    k_n = jnp.where(touching, _normal_stiffness(geom, params, touching), 0.0)
    return PairStiffness(translational=k_n, rotational=jnp.zeros_like(k_n))
