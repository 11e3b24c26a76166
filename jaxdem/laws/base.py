"""The one shape every force law has (YADE's Law2 / LAMMPS pair style, as pure functions).

A law is a module exposing::

    Params   # a pytree dataclass of its parameters (SI), documented with units
    History  # a pytree dataclass of per-pair history arrays, leading axis P
    def init_history(n_pairs: int, dtype) -> History
    def forces(geom: PairGeometry, history: History, params: Params) -> tuple[PairForces, History]
    def stiffness(geom: PairGeometry, history: History, params: Params) -> PairStiffness

``forces`` is pure: new history out, nothing mutated. It must return exactly zero
force, moment, energy and stiffness (and unchanged-or-zero history) in slots where
``geom.valid`` is False or the law is not active, and must not produce NaN in values
or gradients there. The step knows laws only through this shape.
"""
from __future__ import annotations

import jax.numpy as jnp

from jaxdem._pytree import pytree_dataclass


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


def rotate_shear(vec: jnp.ndarray, normal: jnp.ndarray) -> jnp.ndarray:
    """Carry a stored shear vector (P, 3) with the contact plane as the normal turns.

    Projects out the new normal component and restores the magnitude (YADE ScGeom's
    approach; exact to first order in the rotation of the normal per step).
    """
    mag = jnp.sqrt(jnp.sum(vec * vec, axis=-1) + 1e-300)
    proj = vec - jnp.sum(vec * normal, axis=-1, keepdims=True) * normal
    pmag = jnp.sqrt(jnp.sum(proj * proj, axis=-1) + 1e-300)
    scale = jnp.where(pmag > 0, mag / pmag, 0.0)
    return proj * scale[..., None]
