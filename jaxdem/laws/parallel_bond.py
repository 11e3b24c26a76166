"""Linear parallel bond (docs/model.md §5; Potyondy and Cundall 2004, PFC 5+ "linearpbond").

A bond of radius R_bar = lambda_bar r_min between the two spheres of a pair, acting in
parallel with the linear contact until it breaks. Cross-section A_bar = pi R_bar^2,
I_bar = pi R_bar^4 / 4, J_bar = 2 I_bar; stiffness per unit area kbar_n = Ebar_c / L
(L = ``geom.length``), kbar_s = kbar_n / k_ratio_bar.

Incremental update each step (compression positive, du_n = du.n > 0 opening; dtheta
split into twist dtheta_t = dtheta.n and bending dtheta_b = dtheta - dtheta_t n)::

    Fbar_n <- Fbar_n - kbar_n A_bar du_n
    Fbar_s <- rotate_shear(Fbar_s, n) - kbar_s A_bar du_s
    Mbar_t <- Mbar_t - kbar_s J_bar dtheta_t
    Mbar_b <- rotate_shear(Mbar_b, n) - kbar_n I_bar dtheta_b

Force on body j: Fbar_n n + Fbar_s (at ``geom.contact_point``); moment on j:
Mbar_t n + Mbar_b. Edge stresses (tension positive)::

    sigma_bar = -Fbar_n / A_bar + beta |Mbar_b| R_bar / I_bar
    tau_bar   = |Fbar_s| / A_bar + beta |Mbar_t| R_bar / J_bar

Strengths are per bond (``History.tensile_strength`` sigma_c and ``History.cohesion``
c); the shear strength is tau_c = c - sigma_a tan(phi_bar), sigma_a = -Fbar_n / A_bar.

Breakage. With the exceedances

    e_t = (sigma_bar - sigma_c) / sigma_c,   e_s = (tau_bar - tau_c) / c,   e = max(e_t, e_s)

the brittle law (``softening`` = 0) breaks the bond in the first step with e >= 0,
i.e. sigma_bar >= sigma_c or tau_bar >= tau_c. The shear exceedance is normalised by
c rather than tau_c so that it stays defined when tau_c <= 0 (large tension with
phi_bar > 0); for phi_bar = 0 it is tau_bar / tau_c - 1. If both criteria are met in the
same step the break is logged as tensile (PFC checks tension first). Broken is
permanent: the stored forces are zeroed and the bond carries nothing from that step on.

Smooth option (``softening`` = eps > 0), for gradients of peak strength. ``intact``
in [0, 1] is an effective-stress damage variable: the stored forces above are the
undamaged ("elastic trial") ones, the stresses and e are computed from them, and

    intact <- min(intact, 1 - S(e / eps)),   S(x) = 3x^2 - 2x^3 on [0, 1], 0 below, 1 above

with the bond's force, moment and energy scaled by ``intact``. S is C1, so the force is
C1 in the loading path; intact is non-increasing (damage is irreversible), equal to the
brittle law's 1 while e <= 0, and reaches 0 exactly once e >= eps. In uniaxial tension
F = (1 - S((x - 1)/eps)) x sigma_c A_bar with x = sigma_bar / sigma_c, so the peak lies
in [sigma_c A_bar, (1 + eps) sigma_c A_bar] and the bond is gone at an opening of
(1 + eps) times the brittle one: the smooth law converges to the brittle law as
eps -> 0. The break (intact reaching 0) is logged like a brittle one, mode tensile if
sigma_bar >= sigma_c in that step, else shear.

Slots with ``geom.valid`` False keep their history unchanged and get zero output.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import _host as host
from jaxdem._pytree import pytree_dataclass
from jaxdem.geometry import PairGeometry, frame_rotation, safe_norm
from jaxdem.laws.base import PairForces, PairStiffness, check_fields, rotate_shear

MODE_NONE, MODE_TENSILE, MODE_SHEAR = 0, 1, 2


@pytree_dataclass
class Params:
    """Parallel bond parameters (scalars, or arrays broadcastable to (B,)).

    Ebar_c:                 Pa   bond modulus (kbar_n = Ebar_c / L, Pa/m)
    k_ratio_bar:            -    kbar_n / kbar_s
    radius_multiplier:      -    lambda_bar, R_bar = lambda_bar min(R1, R2)
    beta:                   -    moment contribution to the edge stresses, in [0, 1] (1 in the 2004 model)
    friction_angle_bar_deg: deg  phi_bar of the shear strength (0: the 2004 model)
    softening:              -    eps of the smooth damage law (0: brittle)
    """

    Ebar_c: jnp.ndarray
    k_ratio_bar: jnp.ndarray
    radius_multiplier: jnp.ndarray
    beta: jnp.ndarray = 1.0
    friction_angle_bar_deg: jnp.ndarray = 0.0
    softening: jnp.ndarray = 0.0


@pytree_dataclass
class History:
    """Per-bond state, leading axis B.

    normal_force:     (B,) N       Fbar_n, compression positive
    shear_force:      (B, 3) N     Fbar_s on body j
    twist_moment:     (B,) N m     Mbar_t, along the normal, on body j
    bending_moment:   (B, 3) N m   Mbar_b, across the normal, on body j
    intact:           (B,) -       1 intact, 0 broken (in between: damaged, smooth law)
    tensile_strength: (B,) Pa      sigma_c
    cohesion:         (B,) Pa      c
    break_step:       (B,) int32   step of the break, -1 if intact
    break_mode:       (B,) int8    0 none, 1 tensile, 2 shear
    break_position:   (B, 3) m     contact point at the break (0 if intact)
    """

    normal_force: jnp.ndarray
    shear_force: jnp.ndarray
    twist_moment: jnp.ndarray
    bending_moment: jnp.ndarray
    intact: jnp.ndarray
    tensile_strength: jnp.ndarray
    cohesion: jnp.ndarray
    break_step: jnp.ndarray
    break_mode: jnp.ndarray
    break_position: jnp.ndarray


def check_params(params: Params, where: str = "parallel bond Params") -> Params:
    """Raise ValueError naming the bad value (concrete parameters only); returns params."""
    check_fields(params, where, (
        ("Ebar_c", lambda v: v > 0, "> 0 Pa"),
        ("k_ratio_bar", lambda v: v > 0, "> 0"),
        ("radius_multiplier", lambda v: v > 0, "> 0"),
        ("beta", lambda v: (v >= 0) & (v <= 1), "in [0, 1]"),
        ("friction_angle_bar_deg", lambda v: (v >= 0) & (v < 90), "in [0, 90) deg"),
        ("softening", lambda v: v >= 0, ">= 0"),
    ))
    return params


def _per_bond(value, n: int, dtype, name: str) -> jnp.ndarray:
    arr = np.asarray(value, dtype)
    if arr.ndim == 0:
        arr = np.full((n,), arr, dtype)
    if arr.shape != (n,):
        raise ValueError(f"parallel bond init_history: {name} has shape {arr.shape}, expected () or ({n},)")
    return jnp.asarray(arr)


def init_history(n_bonds: int, dtype=jnp.float64, tensile_strength=None, cohesion=None) -> History:
    """Fresh, intact, unloaded bonds.

    tensile_strength, cohesion: Pa, scalars or (n_bonds,) arrays (see ``draw_strengths``).
    """
    if tensile_strength is None or cohesion is None:
        raise ValueError("parallel bond init_history: tensile_strength and cohesion (Pa) are required")
    return History(
        normal_force=host.zeros((n_bonds,), dtype),
        shear_force=host.zeros((n_bonds, 3), dtype),
        twist_moment=host.zeros((n_bonds,), dtype),
        bending_moment=host.zeros((n_bonds, 3), dtype),
        intact=host.ones((n_bonds,), dtype),
        tensile_strength=_per_bond(tensile_strength, n_bonds, dtype, "tensile_strength"),
        cohesion=_per_bond(cohesion, n_bonds, dtype, "cohesion"),
        break_step=host.full((n_bonds,), -1, np.int32),
        break_mode=host.zeros((n_bonds,), np.int8),
        break_position=host.zeros((n_bonds, 3), dtype),
    )


def draw_strengths(key, n_bonds: int, mean_Pa: float, std_Pa: float, dtype=jnp.float64,
                   floor_fraction: float = 1e-3) -> jnp.ndarray:
    """Per-bond strengths (n_bonds,) Pa from a normal law N(mean_Pa, std_Pa^2) truncated below.

    The truncation is a true truncated normal (resampled, not clipped) at the floor
    ``floor_fraction * mean_Pa`` (1e-3 of the mean by default), so no bond has a zero or
    negative strength; for std/mean <= 0.25 it changes fewer than 1 draw in 30,000.
    Potyondy and Cundall (2004) calibrate with sigma_c and c of equal mean and std: draw
    each with its own key (or pass the same array for both).
    """
    if not (mean_Pa > 0):
        raise ValueError(f"draw_strengths: mean_Pa = {mean_Pa} must be > 0")
    if not (std_Pa >= 0):
        raise ValueError(f"draw_strengths: std_Pa = {std_Pa} must be >= 0")
    if not (0 < floor_fraction < 1):
        raise ValueError(f"draw_strengths: floor_fraction = {floor_fraction} must be in (0, 1)")
    if std_Pa == 0:
        return jnp.full((n_bonds,), mean_Pa, dtype)
    lower = (floor_fraction * mean_Pa - mean_Pa) / std_Pa
    z = jax.random.truncated_normal(key, lower, jnp.inf, (n_bonds,), dtype)
    return mean_Pa + std_Pa * z


def _section(geom: PairGeometry, params: Params, valid: jnp.ndarray):
    """R_bar, A_bar, I_bar, J_bar, kbar_n, kbar_s (all (B,)); 1 in invalid slots."""
    dtype = geom.overlap.dtype
    r = jnp.asarray(params.radius_multiplier, dtype) * jnp.where(valid, geom.r_min, 1.0)
    area = jnp.pi * r**2
    inertia = 0.25 * jnp.pi * r**4
    kn = jnp.asarray(params.Ebar_c, dtype) / jnp.where(valid, geom.length, 1.0)
    ks = kn / jnp.asarray(params.k_ratio_bar, dtype)
    return r, area, inertia, 2.0 * inertia, kn, ks


def _smoothstep(x):
    x = jnp.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def forces(geom: PairGeometry, history: History, params: Params, *, step) -> tuple[PairForces, History]:
    """Bond forces on body j and the new history.

    step: int32 scalar, the current step index, written to ``break_step`` of bonds that
    break in this call.
    Returns PairForces (force (B, 3) N at ``geom.contact_point``, moment (B, 3) N m on
    j, energy (B,) J, the bond's elastic energy times ``intact``) and History.
    """
    dtype = geom.overlap.dtype
    valid = geom.valid
    n = geom.normal
    r, area, inertia, polar, kn, ks = _section(geom, params, valid)
    live = valid & (history.intact > 0)

    du_n = jnp.sum(geom.du * n, axis=-1)
    du_s = geom.du - du_n[:, None] * n
    dth_t = jnp.sum(geom.dtheta * n, axis=-1)
    dth_b = geom.dtheta - dth_t[:, None] * n

    f_n = history.normal_force - kn * area * du_n
    f_s = rotate_shear(history.shear_force, n, frame_rotation(geom)) - (ks * area)[:, None] * du_s
    m_t = history.twist_moment - ks * polar * dth_t
    m_b = rotate_shear(history.bending_moment, n, frame_rotation(geom)) - (kn * inertia)[:, None] * dth_b

    beta = jnp.asarray(params.beta, dtype)
    sigma = -f_n / area + beta * safe_norm(m_b) * r / inertia
    tau = safe_norm(f_s) / area + beta * jnp.abs(m_t) * r / polar
    sigma_c, c = history.tensile_strength, history.cohesion
    tan_phi = jnp.tan(jnp.deg2rad(jnp.asarray(params.friction_angle_bar_deg, dtype)))
    tau_c = c - (-f_n / area) * tan_phi
    e_t = (sigma - sigma_c) / jnp.where(sigma_c > 0, sigma_c, 1.0)
    e_s = (tau - tau_c) / jnp.where(c > 0, c, 1.0)
    e = jnp.maximum(e_t, e_s)

    eps = jnp.asarray(params.softening, dtype)
    smooth = eps > 0
    damage = jnp.where(smooth, _smoothstep(e / jnp.where(smooth, eps, 1.0)), (e >= 0).astype(dtype))
    intact = jnp.where(live, jnp.minimum(history.intact, 1.0 - damage), history.intact)
    broken_now = live & (intact <= 0)
    keep = live & ~broken_now

    mode = jnp.where(e_t >= 0, MODE_TENSILE, MODE_SHEAR).astype(jnp.int8)
    z = jnp.zeros((), dtype)
    new = History(
        normal_force=jnp.where(keep, f_n, jnp.where(valid, z, history.normal_force)),
        shear_force=jnp.where(keep[:, None], f_s, jnp.where(valid[:, None], z, history.shear_force)),
        twist_moment=jnp.where(keep, m_t, jnp.where(valid, z, history.twist_moment)),
        bending_moment=jnp.where(keep[:, None], m_b, jnp.where(valid[:, None], z, history.bending_moment)),
        intact=jnp.where(broken_now, z, intact),
        tensile_strength=sigma_c,
        cohesion=c,
        break_step=jnp.where(broken_now, jnp.asarray(step, jnp.int32), history.break_step),
        break_mode=jnp.where(broken_now, mode, history.break_mode),
        break_position=jnp.where(broken_now[:, None], geom.contact_point, history.break_position),
    )

    w = jnp.where(keep, intact, z)
    energy = 0.5 * (f_n**2 / (kn * area) + jnp.sum(f_s * f_s, axis=-1) / (ks * area)
                    + m_t**2 / (ks * polar) + jnp.sum(m_b * m_b, axis=-1) / (kn * inertia))
    out = PairForces(
        force=w[:, None] * (f_n[:, None] * n + f_s),
        moment=w[:, None] * (m_t[:, None] * n + m_b),
        energy=jnp.where(keep, w * energy, z),
    )
    return out, new


def stiffness(geom: PairGeometry, history: History, params: Params) -> PairStiffness:
    """Translational kbar_n A_bar (N/m) and rotational max(kbar_n I_bar, kbar_s J_bar)
    (N m/rad) where the bond is valid and not broken, else 0."""
    live = geom.valid & (history.intact > 0)
    _, area, inertia, polar, kn, ks = _section(geom, params, live)
    z = jnp.zeros((), area.dtype)
    return PairStiffness(
        translational=jnp.where(live, kn * area, z),
        rotational=jnp.where(live, jnp.maximum(kn * inertia, ks * polar), z),
    )
