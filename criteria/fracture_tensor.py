"""Fracture tensor of a joint system (Oda 1982; Kulatilake et al. 1993; docs/model.md §11).

    F_ij = (1/V) sum over fractures with centre in V of 2 pi r^3 n_i n_j,  r = sqrt(A/pi)

The tensor is dimensionless, in (x east, y north, z up). Its components in the
principal stress frame are F11 (along sigma_1), F22 (sigma_2), F33 (sigma_3); the lab
frame of docs/model.md §1 has sigma_1 along z, sigma_2 along y, sigma_3 along x.
"""
from __future__ import annotations

import math
from typing import Iterable

import jax
import jax.numpy as jnp

from criteria.joints import JointSet, joint_areas, joint_planes, _box

__all__ = ["fracture_tensor", "LAB_FRAME", "stress_frame", "rotate", "principal_components"]

# Rows: directions of sigma_1, sigma_2, sigma_3 in (x, y, z) for the lab tests of docs/model.md §1.
LAB_FRAME = jnp.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


def fracture_tensor(joint_sets: JointSet | Iterable[JointSet], lo, hi) -> jax.Array:
    """Fracture tensor (3, 3) of the joint sets in the box [lo, hi] (corners in m).

    Persistent joints use the exact clipped-polygon area; disc joints their radius, counted
    only when the disc centre lies in the box.
    """
    sets = (joint_sets,) if isinstance(joint_sets, JointSet) else tuple(joint_sets)
    for s in sets:
        if not isinstance(s, JointSet):
            raise ValueError(f"fracture_tensor: expected JointSet objects, got {type(s).__name__}")
    lo, hi = _box(lo, hi)
    volume = jnp.prod(hi - lo)
    F = jnp.zeros((3, 3))
    for s in sets:  # a handful of sets, not a hot loop
        normals, _ = joint_planes(s, lo, hi)
        r = jnp.sqrt(joint_areas(s, lo, hi) / math.pi)
        F = F + jnp.einsum("k,ki,kj->ij", 2.0 * math.pi * r**3, normals, normals)
    return F / volume


def stress_frame(sigma1_dir, sigma2_dir) -> jax.Array:
    """Orthonormal frame (3, 3), rows along sigma_1, sigma_2, sigma_3, from two directions in (x, y, z).

    sigma2_dir is made orthogonal to sigma1_dir (Gram-Schmidt); sigma_3 completes the frame.
    """
    e1 = jnp.asarray(sigma1_dir, dtype=float)
    e2 = jnp.asarray(sigma2_dir, dtype=float)
    if e1.shape != (3,) or e2.shape != (3,):
        raise ValueError(f"stress_frame: directions must have shape (3,), got {e1.shape} and {e2.shape}")
    n1 = float(jnp.linalg.norm(e1))
    if n1 == 0.0:
        raise ValueError("stress_frame: sigma_1 direction is the zero vector")
    e1 = e1 / n1
    e2 = e2 - jnp.dot(e2, e1) * e1
    n2 = float(jnp.linalg.norm(e2))
    if n2 < 1e-9 * max(1.0, float(jnp.linalg.norm(jnp.asarray(sigma2_dir, dtype=float)))):
        raise ValueError("stress_frame: sigma_2 direction is parallel to the sigma_1 direction")
    e2 = e2 / n2
    return jnp.stack([e1, e2, jnp.cross(e1, e2)])


def rotate(F, frame) -> jax.Array:
    """The tensor in a rotated frame, F' = Q F Q^T; the rows of ``frame`` (Q, shape (..., 3, 3)) are the new axes."""
    Q = jnp.asarray(frame, dtype=float)
    return Q @ jnp.asarray(F) @ jnp.swapaxes(Q, -1, -2)


def principal_components(F, frame=LAB_FRAME) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(F11, F22, F33): the diagonal of F in the principal stress frame (rows: sigma_1, sigma_2, sigma_3 axes)."""
    d = jnp.diagonal(rotate(F, frame), axis1=-2, axis2=-1)
    return d[..., 0], d[..., 1], d[..., 2]
