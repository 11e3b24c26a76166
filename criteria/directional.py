"""Strength of a jointed block for sigma_1 acting along any direction (the fracture tensor rotated).

The paper describes this only in words. A loading direction is the trend (azimuth of
sigma_1, clockwise from north) and plunge (below horizontal) of sigma_1; psi turns
sigma_2 about sigma_1 (psi = 0: sigma_2 horizontal). The lab frame of docs/model.md §1
(sigma_1 along z, sigma_2 along y, sigma_3 along x) is trend 0, plunge 90 deg, psi 90 deg.
Angles in radians here; stresses in Pa.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from criteria.criterion import Criterion
from criteria.fracture_tensor import rotate

__all__ = ["loading_frame", "strength", "weakest_over_psi", "strength_map", "weakest_direction", "Weakest"]


def loading_frame(trend, plunge, psi) -> jax.Array:
    """Frame (..., 3, 3), rows along sigma_1, sigma_2, sigma_3, in (x east, y north, z up)."""
    trend, plunge, psi = jnp.broadcast_arrays(*(jnp.asarray(x, dtype=float) for x in (trend, plunge, psi)))
    e1 = jnp.stack([jnp.cos(plunge) * jnp.sin(trend), jnp.cos(plunge) * jnp.cos(trend), -jnp.sin(plunge)], -1)
    h = jnp.stack([jnp.cos(trend), -jnp.sin(trend), jnp.zeros_like(trend)], -1)
    v = jnp.cross(e1, h)
    e2 = jnp.cos(psi)[..., None] * h + jnp.sin(psi)[..., None] * v
    return jnp.stack([e1, e2, jnp.cross(e1, e2)], axis=-2)


class _Tests(NamedTuple):  # what a rock mass criterion's predict reads
    F22: jax.Array
    F33: jax.Array
    sigma2: jax.Array
    sigma3: jax.Array
    sigma_c: jax.Array
    sigma_I: jax.Array


def strength(F, criterion: Criterion, theta, sigma_2, sigma_3, sigma_c, sigma_I, trend, plunge, psi) -> jax.Array:
    """sigma_J (Pa) of a rock mass criterion with fracture tensor F (3, 3) (x, y, z) when sigma_1 acts
    along (trend, plunge) and sigma_2 at angle psi about it; trend/plunge/psi broadcast."""
    Fp = rotate(F, loading_frame(trend, plunge, psi))
    shape = Fp.shape[:-2]
    b = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype=float), shape)  # noqa: E731
    d = _Tests(Fp[..., 1, 1], Fp[..., 2, 2], b(sigma_2), b(sigma_3), b(sigma_c), b(sigma_I))
    return criterion.predict(jnp.asarray(theta, dtype=float), d)


def weakest_over_psi(F, criterion, theta, sigma_2, sigma_3, sigma_c, sigma_I, trend, plunge, n_psi: int = 36):
    """min over psi in [0, pi) of ``strength`` (psi + pi gives the same frame up to signs)."""
    psi = jnp.linspace(0.0, math.pi, n_psi, endpoint=False)
    t, p = jnp.asarray(trend, dtype=float)[..., None], jnp.asarray(plunge, dtype=float)[..., None]
    return jnp.min(strength(F, criterion, theta, sigma_2, sigma_3, sigma_c, sigma_I, t, p, psi), axis=-1)


def strength_map(F, criterion, theta, sigma_2, sigma_3, sigma_c, sigma_I, n_trend: int = 73, n_plunge: int = 19):
    """Strength weakest over psi on a (plunge, trend) grid of the lower hemisphere (radians):
    returns (trend (n_trend,), plunge (n_plunge,), sigma_J (n_plunge, n_trend))."""
    trend = jnp.linspace(0.0, 2 * math.pi, n_trend)
    plunge = jnp.linspace(0.0, 0.5 * math.pi, n_plunge)
    T, P = jnp.meshgrid(trend, plunge)
    s = weakest_over_psi(F, criterion, theta, sigma_2, sigma_3, sigma_c, sigma_I, T, P)
    return np.asarray(trend), np.asarray(plunge), np.asarray(s)


@functools.lru_cache(maxsize=32)
def _weakest_runner(criterion: Criterion, steps: int, learning_rate: float):
    """Adam on the normalised strength from each start, all starts at once: one compiled program
    per (criterion, steps, learning rate), the tensor, coefficients and stresses its arguments."""
    opt = optax.adam(learning_rate)

    def run(x, values):
        F, theta, sigma_2, sigma_3, sigma_c, sigma_I = values

        def f(x):
            return strength(F, criterion, theta, sigma_2, sigma_3, sigma_c, sigma_I, x[0], x[1], x[2]) / sigma_I

        def body(c, _):
            x, st = c
            g = jax.grad(f)(x)
            u, st = opt.update(g, st, x)
            return (optax.apply_updates(x, u), st), None

        (x, _), _ = jax.lax.scan(body, (x, opt.init(x)), None, length=steps)
        return x, f(x)

    return jax.jit(jax.vmap(run, in_axes=(0, None)))


@dataclasses.dataclass(frozen=True)
class Weakest:
    """The weakest loading direction (radians; lower hemisphere) and its strength sigma_J (Pa)."""

    trend: float
    plunge: float
    psi: float
    sigma_J: float
    frame: np.ndarray  # rows: sigma_1, sigma_2, sigma_3 directions


def weakest_direction(F, criterion: Criterion, theta, sigma_2, sigma_3, sigma_c, sigma_I,
                      starts: int = 8, steps: int = 300, learning_rate: float = 0.02) -> Weakest:
    """Minimise the strength over (trend, plunge, psi): a coarse grid picks ``starts`` points,
    Adam refines them (angles are unconstrained: every value is a valid frame)."""
    T, P, S = np.meshgrid(np.radians(np.arange(0, 360, 15)), np.radians(np.arange(0, 91, 10)),
                          np.radians(np.arange(0, 180, 15)), indexing="ij")
    args = (F, criterion, theta, sigma_2, sigma_3, sigma_c, sigma_I)
    coarse = np.asarray(strength(*args, T, P, S)).ravel()
    order = np.argsort(coarse)[:starts]
    x0 = jnp.stack([T.ravel()[order], P.ravel()[order], S.ravel()[order]], -1)
    values = tuple(jnp.asarray(v, dtype=float) for v in (F, theta, sigma_2, sigma_3, sigma_c, sigma_I))
    xs, vals = _weakest_runner(criterion, int(steps), float(learning_rate))(x0, values)
    b = int(np.argmin(np.asarray(vals)))
    frame = np.asarray(loading_frame(*xs[b]))
    e1 = frame[0] if frame[0][2] <= 0 else -frame[0]  # lower hemisphere
    trend = math.atan2(e1[0], e1[1]) % (2 * math.pi)
    plunge = math.asin(min(1.0, -e1[2]))
    return Weakest(trend, plunge, float(xs[b][2]) % math.pi, float(vals[b]) * float(sigma_I), frame)
