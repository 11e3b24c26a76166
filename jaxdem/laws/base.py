"""The one shape every force law has (YADE's Law2 / LAMMPS pair style, as pure functions).

A law is a module exposing::

    Params   # a pytree dataclass of its parameters (SI), documented with units
    History  # a pytree dataclass of per-pair history arrays, leading axis P
    def init_history(n_pairs: int, dtype) -> History
    def forces(geom: PairGeometry, history: History, params: Params, *, step=None) -> tuple[PairForces, History]
    def stiffness(geom: PairGeometry, history: History, params: Params) -> PairStiffness

``step`` is the current step index (int32 scalar); laws that log events (bond
breaks) require it, the others accept and ignore it, so the step can call every law
alike. ``init_history`` may take further per-pair data a law needs (the parallel
bond's per-bond strengths).

``forces`` is pure: new history out, nothing mutated. It must return exactly zero
force, moment, energy and stiffness (and unchanged-or-zero history) in slots where
``geom.valid`` is False or the law is not active, and must not produce NaN in values
or gradients there. The step knows laws only through this shape.
"""
from __future__ import annotations

import jax.numpy as jnp

from jaxdem._pytree import pytree_dataclass
from jaxdem.geometry import materialize


@pytree_dataclass
class PairForces:
    """What a law returns for P pairs.

    force:  (P, 3) N     force on body j at ``geom.contact_point`` (body i gets -force)
    moment: (P, 3) N m   pure moment on body j (body i gets -moment), lever arms excluded
    energy: (P,) J       elastic strain energy stored in the pair
    """

    force: jnp.ndarray
    moment: jnp.ndarray
    energy: jnp.ndarray


@pytree_dataclass
class PairStiffness:
    """Stiffness a law contributes to each body, for the critical timestep and servo gains.

    translational: (P,) N/m    normal (the larger) translational stiffness of the pair
    rotational:    (P,) N m/rad the larger rotational stiffness of the pair (0 if none)
    """

    translational: jnp.ndarray
    rotational: jnp.ndarray


def zeros_forces(n: int, dtype) -> PairForces:
    return PairForces(
        force=jnp.zeros((n, 3), dtype), moment=jnp.zeros((n, 3), dtype), energy=jnp.zeros((n,), dtype)
    )


def rotate_shear(vec: jnp.ndarray, normal: jnp.ndarray, twist: jnp.ndarray | None = None) -> jnp.ndarray:
    """Carry a stored shear vector (P, 3) with the contact plane as the normal turns.

    Projects out the new normal component and restores the magnitude (YADE ScGeom's
    approach; exact to first order in the rotation of the normal per step), then, if
    ``twist`` (P,) rad (or the pair ``(cos twist, sin twist)``, see
    ``geometry.frame_rotation``) is given, turns the result about the new normal by that angle:
    the frame's own spin about n over the step, dt/2 (w_i + w_j).n (PFC/YADE "twist"
    correction), so a rigidly rotating pair keeps its shear force.

    Safe at both precisions: a zero vector gives zero with finite (zero) gradients, and a
    vector (almost) along the new normal falls back to the plain projection instead of
    being blown up. In float32 the vector is scaled by its largest component before
    squaring, so small forces (1e-20 N) do not underflow; float64 squares it directly
    (|proj|^2 = |v|^2 - (v.n)^2, n a unit vector), exact for |v| above ~1e-150, which
    saves work in this hot function.
    """
    vn = jnp.sum(vec * normal, axis=-1, keepdims=True)
    proj = vec - vn * normal
    eps = jnp.finfo(vec.dtype).eps
    if vec.dtype == jnp.float64:
        usq = jnp.sum(vec * vec, axis=-1, keepdims=True)
        psq = usq - vn * vn
        ok = (usq > 0) & (psq > eps * usq)
    else:
        big = jnp.max(jnp.abs(vec), axis=-1, keepdims=True)
        has = big > 0
        u = vec / jnp.where(has, big, 1.0)
        pu = u - jnp.sum(u * normal, axis=-1, keepdims=True) * normal
        usq = jnp.sum(u * u, axis=-1, keepdims=True)
        psq = jnp.sum(pu * pu, axis=-1, keepdims=True)
        ok = has & (psq > eps)
    scale = jnp.where(ok, jnp.sqrt(jnp.where(ok, usq, 1.0) / jnp.where(ok, psq, 1.0)), 1.0)
    if twist is None:
        return proj * scale
    # Stored once: the cross product below reads every component of it.
    out = materialize(proj * scale)
    c, s_ = twist if isinstance(twist, tuple) else (jnp.cos(twist), jnp.sin(twist))
    c, s_ = c[..., None], s_[..., None]
    # Rodrigues about n; out is already in the plane normal to n.
    return out * c + jnp.cross(normal, out) * s_


def check_fields(params, where: str, rules) -> None:
    """Raise ValueError naming the first field of ``params`` that breaks its rule.

    rules: iterable of (field name, predicate on the array, description of the bound).
    Concrete (non-traced) parameters only.
    """
    for name, ok, what in rules:
        v = jnp.asarray(getattr(params, name))
        if not bool(jnp.all(ok(v))):
            raise ValueError(f"{where}: {name} = {v} must be {what}")
