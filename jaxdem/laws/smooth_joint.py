"""Smooth joint and modified smooth joint (docs/model.md §6; Pierce et al. 2007, PFC "smoothjoint";
Mehranpour and Kulatilake 2017, Eq. 2).

Replaces the rock model on a pair whose spheres lie on opposite sides of a joint plane.
Forces are resolved on the joint plane, not along the line of centres, so the spheres
slide past each other along the plane. No moments.

Per-pair data. The joint's unit normal n_j is per-pair state carried in ``History.normal``
(a pair may belong to a different joint each; zero rows: no joint, the law is off). It is
set by the step from ``jaxdem.joints.pair_joint`` whenever the pair list is (re)built,
for every slot, so contacts that form later across a joint get it too. Keeping it in
History leaves the shared ``forces(geom, history, params, *, step=None)`` signature
intact and lets the neighbour list carry it with the rest of the pair's history. Its
sign does not matter: when the contact starts, the law orients it from body i towards
body j (it flips n_j where n_j . geom.normal < 0) and keeps that orientation in
``History.orientation`` while the contact lives, so a pair sliding far along the plane
never sees its normal flip. Below, n is the oriented normal.

Area and stiffness: A = pi (lambda r_min)^2; per unit area k_n, k_s (Pa/m).

Normal force, compression positive, from the joint closure c (m) along n (PFC's surface
gap, g_s = -c). On the step a contact starts, c = ``geom.overlap``; then
c <- c - du.n each step, so the pair's opening is remembered while it is open and
closing it again gives back exactly the same force (no ratcheting of an incremental
force clipped at zero). No tension: F_n = F(max(c, 0)).

* Smooth joint (B = 0): F = k_n A c, i.e. F_n <- F_n - k_n A du_n while closed.
* Modified smooth joint (B > 0, Eq. 2): the tangent stiffness is
  k_n(sigma_n) = max(k_n,min, B sigma_n), sigma_n = F_n / A, with ``k_n`` the minimum.
  Integrating dsigma/dc = max(k_n,min, B sigma) from sigma(0) = 0 gives the closed form
  the law uses (exact for any step size, and the same curve on unloading)::

      sigma = k_n,min c                                    c <= 1/B
      sigma = (k_n,min / B) exp(B c - 1)                    c >  1/B

  so above sigma* = k_n,min / B the stress grows exponentially with closure (log stress
  linear in closure, slope B): the joint normal stiffness test's K_n = B sigma_n. The
  exponent is capped at 60 (a stress e^59 sigma*, far beyond any rock) to stay finite.

Shear force, incremental in the joint plane (n is fixed, so no frame rotation): with
du_s = du - (du.n) n, F_s* = F_s - k_s A du_s (the stored F_s projected onto the plane).
Coulomb: |F_s| <= mu_J F_n; on slip F_s = mu_J F_n F_s*/|F_s*| and the slip increment
is du_slip = (|F_s*| - mu_J F_n) / (k_s A).

Dilation (PFC smooth joint's): on slip of a closed joint the surfaces ride up by
|du_slip| tan(psi), i.e. c <- c + |du_slip| tan(psi), which raises the normal force by
k_n(sigma_n) A |du_slip| tan(psi) (exactly k_n A |du_slip| tan(psi) for B = 0). As in
PFC the Coulomb limit of that step uses the normal force before the dilation.

The contact acts while ``geom.overlap > -gap_tolerance * r_min`` (PFC: while the
spheres' distance is below R_i + R_j plus a small tolerance); when it separates, the
closure, shear and orientation reset (the joint normal stays: it is assignment data).
Force on body j: F_n n + F_s at ``geom.contact_point``. Energy: the integral of F_n dc
plus |F_s|^2 / (2 k_s A).
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxdem import _host as host
from jaxdem._pytree import pytree_dataclass
from jaxdem.geometry import PairGeometry, safe_norm
from jaxdem.laws.base import PairForces, PairStiffness, check_fields

_MAX_EXPONENT = 60.0


@pytree_dataclass
class Params:
    """Smooth-joint parameters (scalars or arrays broadcastable to (P,)); defaults are the
    paper's modified smooth joint (docs/model.md §8).

    k_n:               Pa/m  normal stiffness per unit area (k_n,min of the modified law)
    k_s:               Pa/m  shear stiffness per unit area
    B:                 1/m   stiffening of the modified law, k_n = max(k_n, B sigma_n); 0: plain smooth joint
    friction:          -     mu_J
    dilation_deg:      deg   dilation angle psi
    radius_multiplier: -     lambda, A = pi (lambda r_min)^2
    gap_tolerance:     -     the contact acts while the gap is below gap_tolerance * r_min
                             (keep gap_tolerance * r_min below the neighbour skin: a pair
                             leaves the list, and so stops acting, once its gap passes the skin)
    """

    k_n: jnp.ndarray = 4.0e9
    k_s: jnp.ndarray = 1.0e9
    B: jnp.ndarray = 31.0e3
    friction: jnp.ndarray = 0.5
    dilation_deg: jnp.ndarray = 0.0
    radius_multiplier: jnp.ndarray = 1.0
    gap_tolerance: jnp.ndarray = 0.0


def params_from_lab_units(k_n_GPa_per_m: float = 4.0, k_s_GPa_per_m: float = 1.0, B_per_mm: float = 31.0,
                          friction: float = 0.5, dilation_deg: float = 0.0, radius_multiplier: float = 1.0,
                          gap_tolerance: float = 0.0) -> Params:
    """Params from the user's units (GPa/m, 1/mm, degrees), checked."""
    return check_params(Params(k_n=k_n_GPa_per_m * 1e9, k_s=k_s_GPa_per_m * 1e9, B=B_per_mm * 1e3,
                               friction=friction, dilation_deg=dilation_deg,
                               radius_multiplier=radius_multiplier, gap_tolerance=gap_tolerance))


@pytree_dataclass
class History:
    """Per-pair state, leading axis P.

    normal:      (P, 3) -    joint unit normal n_j as assigned (either sign); zero: no joint
    orientation: (P,) int8   +1 or -1 while the contact acts (n = orientation * normal points
                             from i to j), 0 when not in contact
    closure:     (P,) m      joint closure c along n (negative: open gap)
    shear:       (P, 3) N    stored shear force on body j, in the joint plane
    """

    normal: jnp.ndarray
    orientation: jnp.ndarray
    closure: jnp.ndarray
    shear: jnp.ndarray


def check_params(params: Params, where: str = "smooth joint Params") -> Params:
    """Raise ValueError naming the bad value (concrete parameters only); returns params."""
    check_fields(params, where, (
        ("k_n", lambda v: v > 0, "> 0 Pa/m"),
        ("k_s", lambda v: v > 0, "> 0 Pa/m"),
        ("B", lambda v: v >= 0, ">= 0 1/m"),
        ("friction", lambda v: v >= 0, ">= 0"),
        ("dilation_deg", lambda v: (v >= 0) & (v < 90), "in [0, 90) deg"),
        ("radius_multiplier", lambda v: v > 0, "> 0"),
        ("gap_tolerance", lambda v: v >= 0, ">= 0"),
    ))
    return params


def init_history(n_pairs: int, dtype=jnp.float64, normal=None) -> History:
    """Unloaded history for ``n_pairs`` slots; ``normal`` (n_pairs, 3) the joint normal of
    each pair (zero rows: no joint; None: no joints yet)."""
    n = np.zeros((n_pairs, 3), dtype) if normal is None else np.asarray(normal, dtype)
    if n.shape != (n_pairs, 3):
        raise ValueError(f"smooth joint init_history: normal has shape {n.shape}, expected ({n_pairs}, 3)")
    return History(normal=jnp.asarray(n), orientation=host.zeros((n_pairs,), np.int8),
                   closure=host.zeros((n_pairs,), dtype), shear=host.zeros((n_pairs, 3), dtype))


def _area(geom: PairGeometry, params: Params, on: jnp.ndarray) -> jnp.ndarray:
    """A (P,) m^2 where ``on``; 1 elsewhere so later divisions stay finite."""
    dtype = geom.overlap.dtype
    r = jnp.asarray(params.radius_multiplier, dtype) * geom.r_min
    return jnp.where(on, jnp.pi * r**2, 1.0)


def _normal_force(closure, area, params: Params, dtype):
    """F_n (P,) N (no tension), its tangent stiffness dF_n/dc (P,) N/m and energy (P,) J."""
    k_a = jnp.asarray(params.k_n, dtype) * area
    b = jnp.asarray(params.B, dtype)
    modified = b > 0
    b_safe = jnp.where(modified, b, 1.0)
    c = jnp.maximum(closure, 0.0)
    exponential = modified & (c * b > 1.0)
    f_star = k_a / b_safe
    e = jnp.exp(jnp.minimum(jnp.where(exponential, b * c - 1.0, 0.0), _MAX_EXPONENT))
    f = jnp.where(exponential, f_star * e, k_a * c)
    tangent = jnp.where(exponential, b * f, k_a)
    energy = jnp.where(exponential, 0.5 * f_star / b_safe + (f - f_star) / b_safe, 0.5 * k_a * c * c)
    return f, tangent, energy


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def assigned(history: History) -> jnp.ndarray:
    """(P,) bool: the slot carries a joint (a unit normal; zero rows: no joint). Where True
    the step masks the rock contact, and the critical timestep uses this law's stiffness."""
    return _dot(history.normal, history.normal) > 0.25


def _acting(geom: PairGeometry, history: History, params: Params) -> jnp.ndarray:
    tol = jnp.asarray(params.gap_tolerance, geom.overlap.dtype) * geom.r_min
    return geom.valid & assigned(history) & (geom.overlap > -tol)


def forces(geom: PairGeometry, history: History, params: Params, *, step=None) -> tuple[PairForces, History]:
    """Joint forces on body j and the new history. ``step`` is ignored.

    Returns PairForces (force (P, 3) N at ``geom.contact_point``, moment (P, 3) zero,
    energy (P,) J) and History.
    """
    dtype = geom.overlap.dtype
    on = _acting(geom, history, params)
    area = _area(geom, params, on)
    k_s = jnp.asarray(params.k_s, dtype) * area

    # Orient n_j from i to j when the contact starts; keep it while it lives.
    started = history.orientation != 0
    nj = history.normal
    sign = jnp.where(started, history.orientation, jnp.where(_dot(nj, geom.normal) < 0, -1, 1))
    sign = sign.astype(jnp.int8)
    n = nj * sign.astype(dtype)[:, None]

    du_n = _dot(geom.du, n)
    du_s = geom.du - du_n[:, None] * n
    closure = jnp.where(started, history.closure - du_n, geom.overlap)
    f_n, _, _ = _normal_force(closure, area, params, dtype)

    old = history.shear
    f_s = old - _dot(old, n)[:, None] * n - k_s[:, None] * du_s
    cap = jnp.asarray(params.friction, dtype) * f_n
    mag = safe_norm(f_s)
    slip = mag > cap
    f_s = f_s * jnp.where(slip, cap / jnp.where(slip, mag, 1.0), 1.0)[:, None]
    slip_length = jnp.where(slip & (f_n > 0), (mag - cap) / k_s, 0.0)
    closure = closure + slip_length * jnp.tan(jnp.deg2rad(jnp.asarray(params.dilation_deg, dtype)))
    f_n, _, e_n = _normal_force(closure, area, params, dtype)

    z = jnp.zeros((), dtype)
    f_n = jnp.where(on, f_n, z)
    f_s = jnp.where((on & (cap > 0))[:, None], f_s, z)  # an open joint carries no shear
    energy = jnp.where(on, e_n + _dot(f_s, f_s) / (2.0 * k_s), z)
    new = History(
        normal=history.normal,
        orientation=jnp.where(on, sign, jnp.zeros((), jnp.int8)),
        closure=jnp.where(on, closure, z),
        shear=f_s,
    )
    force = f_n[:, None] * n + f_s
    return PairForces(force=force, moment=jnp.zeros_like(force), energy=energy), new


def stiffness(geom: PairGeometry, history: History, params: Params) -> PairStiffness:
    """Translational max(tangent dF_n/dc, k_s A) (N/m) at the stored closure where the
    contact acts, else 0; rotational 0 (no moments)."""
    dtype = geom.overlap.dtype
    on = _acting(geom, history, params)
    area = _area(geom, params, on)
    closure = jnp.where(history.orientation != 0, history.closure, geom.overlap)
    _, tangent, _ = _normal_force(closure, area, params, dtype)
    k = jnp.maximum(tangent, jnp.asarray(params.k_s, dtype) * area)
    k = jnp.where(on, k, 0.0)
    return PairStiffness(translational=k, rotational=jnp.zeros_like(k))
