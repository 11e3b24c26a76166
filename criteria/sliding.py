"""Slip on a plane of weakness: the sigma_1 at which a cohesionless joint starts to slide.

Jaeger's single plane of weakness in three dimensions, along the lab tests' loading paths:
principal stresses (sigma_3, sigma_2, sigma_1) on (x, y, z), as the campaign loads them.
A reference with no fitted coefficient for a jointed block's strength: a block whose
joint can slide freely is no stronger than this, a block whose joints cannot slide keeps
the intact rock's mechanisms (docs/database.md, "Slip on the joints").

Derivation. On a plane of unit normal n under the stress S, the traction is t = S n, the
normal stress sigma_n = n . t and the shear stress tau with tau^2 = |t|^2 - sigma_n^2.
Coulomb slip without cohesion begins where tau = mu sigma_n, i.e. where

    f(s) = |t|^2 - (1 + mu^2) sigma_n^2 = 0        (sigma_n > 0, compression positive).

Along a path S(s) = S0 + s D (polyaxial and triaxial: S0 = diag(sigma_3, sigma_2, 0),
D = diag(0, 0, 1), s = sigma_1 from sigma_2 up; biaxial: S0 = diag(sigma_3, 0, 0),
D = diag(0, 1, 1), s = sigma_1 = sigma_2 from sigma_3 up), t = t0 + s d with t0 = S0 n,
d = D n, so f is the quadratic A s^2 + B s + C with

    A = |d|^2 - k (n . d)^2,  B = 2 t0 . d - 2 k (n . t0)(n . d),  C = |t0|^2 - k (n . t0)^2,

k = 1 + mu^2. Slip starts at the path's start s0 where f(s0) >= 0 (the plane slides under
the confinement alone), else at the first root above s0, else never (inf). Where the
path starts at zero stress (S0 = 0: uniaxial, or biaxial with sigma_3 = 0) f = A s^2:
the plane slides as soon as it is loaded (at s0) when A > 0, i.e. when tau / sigma_n > mu along D, and
never otherwise. Checking f at s0 alone misses no earlier slip: before the axial loading
sigma_1 = sigma_2 are raised together from sigma_3, along which tau / sigma_n only rises.
In 2D (n in the x-z plane at beta from z) this is Jaeger's
sigma_1 - sigma_3 = 2 mu sigma_3 / ((1 - mu cot beta) sin 2 beta).
"""
from __future__ import annotations

import numpy as np

from . import joints

__all__ = ["slip_sigma1", "system_slip_sigma1"]


def slip_sigma1(normal, sigma2, sigma3, mu: float, biaxial=False) -> np.ndarray:
    """sigma_1 (the stresses' unit) at which a cohesionless plane of unit ``normal`` (3,)
    starts to slide with friction coefficient ``mu``, along the polyaxial path (sigma_2,
    sigma_3 held) or, where ``biaxial``, the biaxial one (sigma_2 = sigma_1; sigma2 ignored);
    inf where it never slides. sigma2, sigma3, biaxial broadcast; compression positive."""
    if not (mu > 0 and np.isfinite(mu)):
        raise ValueError(f"slip_sigma1: friction coefficient mu = {mu!r} must be a finite number > 0")
    n = np.asarray(normal, dtype=float)
    if n.shape != (3,) or not abs(float(np.linalg.norm(n)) - 1.0) < 1e-9:
        raise ValueError(f"slip_sigma1: normal {n.tolist()} must be a unit 3-vector (|n| = {np.linalg.norm(n):.6g})")
    s2, s3, bi = np.broadcast_arrays(np.asarray(sigma2, float), np.asarray(sigma3, float), np.asarray(biaxial, bool))
    bad = ~np.isfinite(s3) | (s3 < 0) | (~bi & ~(s2 >= s3))
    if bad.any():
        i = np.unravel_index(np.argmax(bad), bad.shape)
        raise ValueError(f"slip_sigma1: sigma_3 = {float(s3[i]):g}, sigma_2 = {float(s2[i]):g}: the confinements must satisfy "
                         f"0 <= sigma_3 <= sigma_2 (sigma_2 ignored on the biaxial path)")
    # f is homogeneous of degree 2 in (s, S0): solved in units of the path's start (no underflow).
    scale = np.where(bi, s3, s2)
    scale = np.where(scale > 0, scale, 1.0)
    s2, s3 = s2 / scale, s3 / scale
    zero = np.zeros_like(s3)
    s0 = np.where(bi, s3, s2)
    t0 = np.stack([s3, np.where(bi, 0.0, s2), zero], -1) * n
    d = np.stack([zero, np.where(bi, 1.0, 0.0), zero + 1.0], -1) * n
    k = 1.0 + mu * mu
    nt0, nd = t0 @ n, d @ n
    A = np.einsum("...i,...i", d, d) - k * nd * nd
    B = 2.0 * np.einsum("...i,...i", t0, d) - 2.0 * k * nt0 * nd
    C = np.einsum("...i,...i", t0, t0) - k * nt0 * nt0
    with np.errstate(invalid="ignore", divide="ignore"):
        root = np.sqrt(np.where(B * B - 4 * A * C >= 0, B * B - 4 * A * C, np.nan))
        roots = np.stack([(-B - root) / (2 * A), (-B + root) / (2 * A), np.where(A == 0, -C / B, np.nan)], -1)
    above = np.where(np.isfinite(roots) & (roots > s0[..., None]), roots, np.inf).min(-1)
    at_start = A * s0 * s0 + B * s0 + C >= -1e-12 * (abs(A) * s0 * s0 + abs(B) * s0 + abs(C))  # to round-off
    unloaded = ~np.any(t0 != 0, axis=-1)
    return scale * np.where(unloaded, np.where(A > 0, s0, np.inf), np.where(at_start, s0, above))


def system_slip_sigma1(system: str, sigma2, sigma3, mu: float, biaxial=False) -> np.ndarray:
    """The first slip of any set of a joint system such as '030/45+075/30' (``slip_sigma1``
    over the sets' normals, ``joints.unit_normal``: x east, y north, z up)."""
    sets = [joints.parse_orientation(p) for p in str(system).split("+")]
    return np.min([slip_sigma1(np.asarray(joints.unit_normal(a, d)), sigma2, sigma3, mu, biaxial)
                   for a, d in sets], axis=0)
