"""Intact-rock true-triaxial strength criteria (docs/model.md §12.2).

Each function returns sigma_1 at failure for given sigma_2 >= sigma_3 (Pa; any one
unit works, the criteria are homogeneous in stress) and parameters; arrays broadcast.
Explicit criteria are closed forms; Drucker-Prager and linear Mogi square to a
quadratic in sigma_1 (closed-form root). Power-law Mogi, Modified Lade and Modified
Wiebols-Cook are solved by a fixed bracket scan plus bisection (static shapes, jit and
vmap friendly); their gradient is the exact implicit one, -dg/dtheta / dg/dsigma_1,
at the root. Where (sigma_2, sigma_2, sigma_3) already lies outside the envelope the
implicit solvers return sigma_2.

biaxial (bool, broadcast): where True the test is biaxial (sigma_1 = sigma_2 raised
together) and the result is the biaxial strength s with s = sigma_1(s, sigma_3); the
given sigma_2 is ignored there. Fitting uses this for tests with sigma_1 = sigma_2,
which keeps the loss smooth (a biaxial test has no sigma_2 of its own).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from criteria.criterion import Criterion, Param

__all__ = [
    "mohr_coulomb",
    "hoek_brown",
    "drucker_prager",
    "mogi",
    "mogi_linear",
    "modified_lade",
    "wiebols_cook",
    "mohr_coulomb_C0",
    "mohr_coulomb_c_phi",
    "mogi_A",
    "sigma_I",
    "FUNCTIONS",
    "CRITERIA",
]

_SQRT2_3 = math.sqrt(2.0) / 3.0


def mohr_coulomb_C0(c, phi):
    """Uniaxial strength 2 c cos(phi) / (1 - sin(phi)) of Mohr-Coulomb (c in Pa, phi in rad)."""
    return 2.0 * c * jnp.cos(phi) / (1.0 - jnp.sin(phi))


def _q(phi):
    return (1.0 + jnp.sin(phi)) / (1.0 - jnp.sin(phi))  # = tan^2(45 deg + phi/2)


def mohr_coulomb_c_phi(C0, q):
    """(c, phi in rad) of the Mohr-Coulomb line sigma_1 = C0 + q sigma_3: the inverse of
    ``mohr_coulomb_C0`` and q = (1 + sin phi) / (1 - sin phi), so sin phi = (q - 1) / (q + 1)
    and c = C0 (1 - sin phi) / (2 cos phi). Needs q > 1."""
    sin_phi = (q - 1.0) / (q + 1.0)
    phi = jnp.arcsin(sin_phi)
    return C0 * (1.0 - sin_phi) / (2.0 * jnp.cos(phi)), phi


def mohr_coulomb(sigma_2, sigma_3, c, phi, biaxial=False):
    """sigma_1 = C0 + q sigma_3, C0 = 2 c cos phi / (1 - sin phi), q = tan^2(45 deg + phi/2); c Pa, phi rad."""
    del sigma_2, biaxial  # no intermediate-stress effect: biaxial strength = the same formula
    return mohr_coulomb_C0(c, phi) + _q(phi) * sigma_3


def hoek_brown(sigma_2, sigma_3, C0, m, biaxial=False):
    """Intact Hoek-Brown: sigma_1 = sigma_3 + C0 sqrt(m sigma_3 / C0 + 1); C0 Pa, m dimensionless."""
    del sigma_2, biaxial
    return sigma_3 + C0 * jnp.sqrt(m * sigma_3 / C0 + 1.0)


def _sqrt_quadratic_root(kappa, l0, l1, s2, s3, l1_biaxial, biaxial):
    """Larger root s1 of kappa [(s1-s2)^2 + (s1-s3)^2 + (s2-s3)^2] = (l0 + l1 s1)^2; where ``biaxial``,
    the root of the same with s2 = s1 (slope l1_biaxial), sqrt(2 kappa) (s1 - s3) = l0 + l1_biaxial s1."""
    r = math.sqrt(2.0 * kappa)
    biax = (l0 + r * s3) / (r - l1_biaxial)
    a = 2.0 * kappa - l1**2
    b = -2.0 * kappa * (s2 + s3) - 2.0 * l0 * l1
    c = kappa * (s2**2 + s3**2 + (s2 - s3) ** 2) - l0**2
    disc = b**2 - 4.0 * a * c
    root = (-b + jnp.sqrt(jnp.where(disc > 0, disc, 1.0))) / (2.0 * a)  # double where: finite gradient
    # No root above sigma_2: (sigma_2, sigma_2, sigma_3) already fails; return sigma_2 as the
    # implicit solvers do (constant in the parameters).
    poly = jnp.where((disc > 0) & (root > s2), root, s2)
    return jnp.where(biaxial, biax, poly)


def drucker_prager(sigma_2, sigma_3, k, alpha, biaxial=False):
    """sqrt(J2) = k + alpha J1 with J1 = (s1 + s2 + s3)/3; k Pa, 0 <= alpha < sqrt(3)."""
    l0 = jnp.where(biaxial, k + alpha * sigma_3 / 3.0, k + alpha * (sigma_2 + sigma_3) / 3.0)
    return _sqrt_quadratic_root(1.0 / 6.0, l0, alpha / 3.0, sigma_2, sigma_3, 2.0 * alpha / 3.0, biaxial)


def mogi_linear(sigma_2, sigma_3, a, b, biaxial=False):
    """Linear Mogi: tau_oct = a + b sigma_m2, sigma_m2 = (s1 + s3)/2; a Pa, 0 <= b < 2 sqrt(2)/3."""
    return _sqrt_quadratic_root(1.0 / 9.0, a + 0.5 * b * sigma_3, 0.5 * b, sigma_2, sigma_3, 0.5 * b, biaxial)


def _tau_oct(s1, s2, s3):
    x = (s1 - s2) ** 2 + (s2 - s3) ** 2 + (s3 - s1) ** 2
    return jnp.where(x > 0, jnp.sqrt(jnp.where(x > 0, x, 1.0)), 0.0) / 3.0


def _solve_criterion(g, s2, s3, params, scale, biaxial):
    """sigma_1 at failure of the criterion g(s1, s2, s3, *params) <= 0 (or the biaxial strength)."""
    biaxial = jnp.asarray(biaxial)
    s2, s3, biaxial, *params = jnp.broadcast_arrays(
        *(jnp.asarray(x, dtype=float) for x in (s2, s3)), biaxial, *(jnp.asarray(p, dtype=float) for p in params))

    def gm(s1, s2, s3, bx, *p):
        return g(s1, jnp.where(bx, s1, s2), s3, *p)

    return _solve(gm, (s2, s3, biaxial, *params), jnp.where(biaxial, s3, s2), scale)


def _solve(g, theta, lo, scale, n_scan=45, n_bisect=64):
    """First root s1 >= lo of g(s1, theta) (negative at lo, positive past failure), elementwise.

    Scan lo + scale 2^k (k = -4 .. n_scan - 5) for the first positive g, bisect that bracket,
    then attach the implicit-function gradient. scale: a stress of the order of the strength.
    """
    lo, scale = jnp.broadcast_arrays(*(jnp.asarray(x, dtype=float) for x in (lo, scale)))
    theta_s = jax.lax.stop_gradient(theta)
    lo_s, scale_s = jax.lax.stop_gradient(lo), jax.lax.stop_gradient(scale)
    steps = scale_s[..., None] * 2.0 ** jnp.arange(-4.0, n_scan - 4.0)
    cand = lo_s[..., None] + steps
    pos = g(cand, *(t[..., None] if jnp.ndim(t) else t for t in theta_s)) > 0
    k = jnp.argmax(pos, axis=-1)
    hi = jnp.take_along_axis(cand, k[..., None], -1)[..., 0]
    low = jnp.where(k > 0, jnp.take_along_axis(cand, jnp.maximum(k - 1, 0)[..., None], -1)[..., 0], lo_s)
    hi = jnp.where(jnp.any(pos, axis=-1), hi, jnp.nan)  # never fails: no strength

    def bisect(_, bracket):
        a, b = bracket
        mid = 0.5 * (a + b)
        up = g(mid, *theta_s) > 0
        return jnp.where(up, a, mid), jnp.where(up, mid, b)

    a, b = jax.lax.fori_loop(0, n_bisect, bisect, (low, hi))
    s = 0.5 * (a + b)
    feasible = g(lo_s, *theta_s) <= 0  # else s = lo, which does not move with theta
    # Implicit function theorem: value unchanged, d s / d theta = -g_theta / g_s at the root.
    gv = g(s, *theta)
    g_s = jax.jvp(lambda x: g(x, *theta_s), (s,), (jnp.ones_like(s),))[1]
    g_s = jax.lax.stop_gradient(jnp.where(g_s != 0, g_s, 1.0))
    return s - jnp.where(feasible, gv - jax.lax.stop_gradient(gv), 0.0) / g_s


def mogi_A(C0, n):
    """The coefficient A of tau_oct = A sigma_m2^n (units Pa^(1-n)) for Mogi with uniaxial strength C0."""
    return _SQRT2_3 * C0 / (0.5 * C0) ** n


@jax.jit
def mogi(sigma_2, sigma_3, C0, n, biaxial=False):
    """Power-law Mogi (1971): tau_oct = A sigma_m2^n, parametrised by its uniaxial strength C0 (Pa)
    and 0 < n < 1, so tau_oct / C0 = (sqrt(2)/3) ((s1 + s3)/C0)^n (A = ``mogi_A(C0, n)``)."""
    def g(s1, s2, s3, C0, n):
        return _tau_oct(s1, s2, s3) / C0 - _SQRT2_3 * ((s1 + s3) / C0) ** n

    return _solve_criterion(g, sigma_2, sigma_3, (C0, n), C0, biaxial)


@jax.jit
def modified_lade(sigma_2, sigma_3, S0, phi, biaxial=False):
    """Modified Lade (Ewy 1999): I1''^3 / I3'' = 27 + eta, I1'' = sum(s_i + S), I3'' = prod(s_i + S),
    S = S0 / tan phi, eta = 4 tan^2 phi (9 - 7 sin phi) / (1 - sin phi); S0 (cohesion) Pa, phi rad."""
    def g(s1, s2, s3, S0, phi):
        S = S0 / jnp.tan(phi)
        eta = 4.0 * jnp.tan(phi) ** 2 * (9.0 - 7.0 * jnp.sin(phi)) / (1.0 - jnp.sin(phi))
        i1 = s1 + s2 + s3 + 3.0 * S
        i3 = (s1 + S) * (s2 + S) * (s3 + S)
        return 3.0 * jnp.log(i1) - jnp.log(i3) - jnp.log(27.0 + eta)  # log form: same sign, better scaled

    return _solve_criterion(g, sigma_2, sigma_3, (S0, phi), mohr_coulomb_C0(S0, phi), biaxial)


def wiebols_cook_coefficients(sigma_3, C0, phi):
    """(A, B, C) of the Modified Wiebols-Cook criterion (Zhou 1994) at sigma_3, docs/model.md §12.2."""
    mu = jnp.tan(phi)
    q = _q(phi)
    C1 = (1.0 + 0.6 * mu) * C0
    C = math.sqrt(27.0) / (2.0 * C1 + (q - 1.0) * sigma_3 - C0) * (
        (C1 + (q - 1.0) * sigma_3 - C0) / (2.0 * C1 + (2.0 * q + 1.0) * sigma_3 - C0) - (q - 1.0) / (q + 2.0))
    B = math.sqrt(3.0) * (q - 1.0) / (q + 2.0) - C / 3.0 * (2.0 * C0 + (q + 2.0) * sigma_3)
    A = C0 / math.sqrt(3.0) - C0 / 3.0 * B - C0**2 / 9.0 * C
    return A, B, C


@jax.jit
def wiebols_cook(sigma_2, sigma_3, C0, phi, biaxial=False):
    """Modified Wiebols-Cook (Zhou 1994): sqrt(J2) = A + B J1 + C J1^2, J1 = (s1 + s2 + s3)/3,
    A, B, C from C0 (Pa), phi (rad) and sigma_3 (``wiebols_cook_coefficients``)."""
    def g(s1, s2, s3, C0, phi):
        A, B, C = wiebols_cook_coefficients(s3, C0, phi)
        j1 = (s1 + s2 + s3) / 3.0
        return math.sqrt(1.5) * _tau_oct(s1, s2, s3) - (A + B * j1 + C * j1**2)  # sqrt(J2) = sqrt(3/2) tau_oct

    return _solve_criterion(g, sigma_2, sigma_3, (C0, phi), C0, biaxial)


def sigma_I(name: str, theta, sigma_2, sigma_3, biaxial=False):
    """Intact strength sigma_I (Pa) at (sigma_2, sigma_3) from a fitted intact criterion: ``name`` as in
    ``CRITERIA`` and theta its coefficients in SI units (e.g. ``fit_gd(...).theta``). This is what
    supplies sigma_I wherever no intact test exists."""
    if name not in FUNCTIONS:
        raise ValueError(f"intact criterion {name!r} is not one of {', '.join(FUNCTIONS)}")
    theta = jnp.asarray(theta, dtype=float)
    if theta.shape != (len(CRITERIA[name].params),):
        raise ValueError(f"{name}: expected {len(CRITERIA[name].params)} coefficients, got shape {theta.shape}")
    return FUNCTIONS[name](sigma_2, sigma_3, *theta, biaxial=biaxial)


def _intact(name, fn, params, box) -> Criterion:
    def predict(theta, d):
        return fn(d.sigma2, d.sigma3, *[theta[i] for i in range(len(params))], biaxial=d.sigma1 == d.sigma2)

    return Criterion(name, params, predict, box)


def _uniaxial_scale(d):
    """A stress scale for starting boxes: the mean strength of the weakest-confined tests."""
    s1 = jnp.asarray(d.sigma1)
    return float(jnp.min(s1)), float(jnp.max(s1))


def _box_stress_angle(d):
    lo, hi = _uniaxial_scale(d)
    return jnp.array([0.1 * lo, math.radians(5.0)]), jnp.array([1.0 * hi, math.radians(60.0)])


def _box_C0(other_lo, other_hi):
    def box(d):
        lo, hi = _uniaxial_scale(d)
        return jnp.array([0.3 * lo, other_lo]), jnp.array([1.5 * hi, other_hi])
    return box


_HALF_PI = 0.5 * math.pi
CRITERIA: dict[str, Criterion] = {
    "mohr-coulomb": _intact("mohr-coulomb", mohr_coulomb,
                            (Param("c", "Pa"), Param("phi", "rad", 0.0, _HALF_PI)), _box_stress_angle),
    "hoek-brown": _intact("hoek-brown", hoek_brown, (Param("C0", "Pa"), Param("m")), _box_C0(0.5, 40.0)),
    "drucker-prager": _intact("drucker-prager", drucker_prager,
                              (Param("k", "Pa"), Param("alpha", "", 0.0, math.sqrt(3.0))),
                              lambda d: (jnp.array([0.05 * _uniaxial_scale(d)[0], 0.05]),
                                         jnp.array([1.0 * _uniaxial_scale(d)[1], 1.5]))),
    "mogi": _intact("mogi", mogi, (Param("C0", "Pa"), Param("n", "", 0.0, 1.0)), _box_C0(0.3, 0.98)),
    "mogi-linear": _intact("mogi-linear", mogi_linear,
                           (Param("a", "Pa"), Param("b", "", 0.0, 2.0 * _SQRT2_3)),
                           lambda d: (jnp.array([0.05 * _uniaxial_scale(d)[0], 0.05]),
                                      jnp.array([1.0 * _uniaxial_scale(d)[1], 0.9]))),
    "lade": _intact("lade", modified_lade, (Param("S0", "Pa"), Param("phi", "rad", 0.0, _HALF_PI)),
                    _box_stress_angle),
    "wiebols-cook": _intact("wiebols-cook", wiebols_cook, (Param("C0", "Pa"), Param("phi", "rad", 0.0, _HALF_PI)),
                            lambda d: (jnp.array([0.3 * _uniaxial_scale(d)[0], math.radians(5.0)]),
                                       jnp.array([1.5 * _uniaxial_scale(d)[1], math.radians(60.0)]))),
}
FUNCTIONS = {"mohr-coulomb": mohr_coulomb, "hoek-brown": hoek_brown, "drucker-prager": drucker_prager, "mogi": mogi,
             "mogi-linear": mogi_linear, "lade": modified_lade, "wiebols-cook": wiebols_cook}
