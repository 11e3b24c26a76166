"""Fitting criteria to strength data: gradient descent (optax) and the paper's grid search.

Both minimise the sum of squared errors of sigma_1 (Pa). Goodness of fit is the adjusted
R^2 of docs/model.md §13 (n data, m coefficients):

    R^2 = 1 - [SSE / (n - m - 1)] / [SST / (n - 1)]

plus the RMSE in MPa and standard errors of the coefficients from the Jacobian at the optimum.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from criteria.criterion import Criterion
from criteria.data import StrengthData
from jaxdem.provenance import jsonable  # noqa: F401  (criteria.fit.jsonable: the one strict-JSON conversion)

__all__ = [
    "FitResult",
    "Convergence",
    "adjusted_r2",
    "rmse",
    "standard_errors",
    "fit_gd",
    "fit_grid",
    "default_grid",
    "confirm_by_grid",
    "compare",
    "jsonable",
    "FLAT_CONDITION",
]

FLAT_CONDITION = 1e10  # condition number of the column-scaled Jacobian above which a direction counts as flat


ROW_BLOCK = 32  # compiled fits see the rows padded to a multiple of this


def padded_rows(n: int) -> int:
    """The number of rows a compiled fit sees for n tests: n rounded up to a multiple of ``ROW_BLOCK``."""
    return max(ROW_BLOCK, -(-int(n) // ROW_BLOCK) * ROW_BLOCK)


def _jit_on_arrays(f, per_row: bool = False):
    """jax.jit of ``f(x, data, weight)``, called as ``call(x, data)``.

    The program sees only the data's arrays (a StrengthData's labels are static fields: each
    table or subset with other labels would compile again), and those padded to
    ``padded_rows(n)`` rows by repeating the last test with weight 0, so that tables of nearby
    sizes share one program: the cross-validation training sets, a campaign table as it
    grows, the many small tables of a session. f weights every sum over rows by ``weight``
    (a padded row counts for nothing); per_row: f returns arrays over rows first (a
    prediction, a Jacobian), cut back to the n tests."""
    jf = jax.jit(f)

    def call(x, data):
        n = int(np.shape(data.sigma1)[0])
        if n < 1:
            raise ValueError(f"{getattr(data, 'source', 'data')}: no tests to fit or predict")
        pad = padded_rows(n) - n
        if isinstance(data, StrengthData):
            data = data.replace(system=(), source="", left_out=())
        # padded in numpy: eager jnp ops here would cost more than the compiled fit's call
        data = jax.tree_util.tree_map(lambda a: np.concatenate([a, np.repeat(a[-1:], pad, axis=0)]),
                                      jax.tree_util.tree_map(np.asarray, data))
        weight = np.concatenate([np.ones(n), np.zeros(pad)])
        out = jf(x, data, weight)
        return jax.tree_util.tree_map(lambda a: np.asarray(a)[:n], out) if per_row else out
    call.jitted = jf  # its cache counts the programs compiled
    return call


def min_tests(m: int) -> int:
    """The fewest tests a fit of m coefficients accepts: more than m + 1, so that the
    adjusted R^2's n - m - 1 degrees of freedom are positive."""
    return m + 2


def adjusted_r2(observed, predicted, m: int) -> jax.Array:
    """Adjusted R^2 of docs/model.md §13 over n points and m fitted coefficients (needs n >= ``min_tests(m)``)."""
    xp = np if isinstance(observed, np.ndarray) and isinstance(predicted, np.ndarray) else jnp
    n = observed.shape[-1]
    if n < min_tests(m):
        raise ValueError(f"adjusted R^2 needs more than m + 1 = {m + 1} data points, got n = {n}")
    se = xp.sum((predicted - observed) ** 2, axis=-1) / (n - m - 1)
    st = xp.sum((observed - xp.mean(observed, axis=-1, keepdims=True)) ** 2, axis=-1) / (n - 1)
    return 1.0 - se / st


def rmse(observed, predicted) -> jax.Array:
    """Root-mean-square error, same unit as the inputs."""
    return jnp.sqrt(jnp.mean((jnp.asarray(predicted) - jnp.asarray(observed)) ** 2, axis=-1))


@functools.lru_cache(maxsize=64)
def predict_fn(criterion: Criterion):
    """The criterion's predictions ``f(theta, data)`` (Pa, one per row), compiled once per padded length."""
    return _jit_on_arrays(lambda t, d, w: criterion.predict(t, d), per_row=True)


@functools.lru_cache(maxsize=64)
def _jacobian_fn(criterion: Criterion):
    return _jit_on_arrays(lambda t, d, w: (criterion.predict(t, d), jax.jacfwd(criterion.predict)(t, d)), per_row=True)


def standard_errors(criterion: Criterion, theta, data) -> tuple[np.ndarray, float]:
    """Standard errors (m,) of the coefficients (SI units) and the condition number of the scaled Jacobian.

    Linearised least squares: cov = s^2 (J^T J)^-1, s^2 = SSE / (n - m), J = d sigma_1 / d theta.
    Flat directions (condition number > 1e10) give infinite standard errors.
    """
    return _standard_errors(*_jacobian_fn(criterion)(jnp.asarray(theta, dtype=float), data), data)[:2]


def _standard_errors(pred, J, data):
    pred, J = np.asarray(pred), np.asarray(J)
    r = pred - np.asarray(data.sigma1)
    n, m = J.shape
    s2 = np.sum(r**2) / max(n - m, 1)
    scale = np.linalg.norm(J, axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    Js = J / scale
    sv = np.linalg.svd(Js, compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if not cond < FLAT_CONDITION:
        return np.full(m, np.inf), cond, pred
    cov = s2 * np.linalg.inv(Js.T @ Js) / np.outer(scale, scale)
    return np.sqrt(np.maximum(np.diag(cov), 0.0)), cond, pred


@dataclasses.dataclass(frozen=True)
class Convergence:
    """Gradient-descent report: per start (shape (starts,)) and the best start's loss history.

    loss: SSE / SST (dimensionless); grad_norm: norm of d loss / d u (u the unbounded parameters).
    """

    adam_iterations: np.ndarray
    lbfgs_iterations: np.ndarray
    final_loss: np.ndarray
    final_grad_norm: np.ndarray
    converged: np.ndarray
    starts: np.ndarray
    best_start: int
    loss_history: np.ndarray
    gtol: float

    def summary(self) -> dict[str, Any]:
        b = self.best_start
        return {"starts": int(self.starts.shape[0]), "best_start": b,
                "adam_iterations": int(self.adam_iterations[b]), "lbfgs_iterations": int(self.lbfgs_iterations[b]),
                "final_grad_norm": float(self.final_grad_norm[b]), "converged": bool(self.converged[b]),
                "starts_converged": int(np.sum(self.converged)),
                "starts_within_1pct_of_best_loss": int(np.sum(self.final_loss <= 1.01 * self.final_loss[b]))}


@dataclasses.dataclass(frozen=True)
class FitResult:
    """A fitted criterion. theta and stderr in SI units (m,); params/stderr_params in report units."""

    criterion: Criterion
    method: str
    theta: np.ndarray
    r2: float
    rmse_MPa: float
    sse: float
    n: int
    stderr: np.ndarray
    condition: float
    seconds: float
    convergence: Convergence | None = None
    grid_axes: tuple[np.ndarray, ...] | None = None
    grid_r2: np.ndarray | None = None  # R^2 over the first (global) grid, shape of the axes

    @property
    def m(self) -> int:
        return self.criterion.m

    @property
    def params(self) -> dict[str, float]:
        return self.criterion.report(self.theta)

    @property
    def stderr_params(self) -> dict[str, float]:
        return {p.report_name: p.to_report(s) for p, s in zip(self.criterion.params, self.stderr)}

    def to_json(self) -> dict[str, Any]:
        out = {"criterion": self.criterion.name, "method": self.method, "params": self.params,
               "r2": self.r2, "rmse_MPa": self.rmse_MPa, "n": self.n, "m": self.m,
               "stderr": {k: (v if math.isfinite(v) else None) for k, v in self.stderr_params.items()},
               "seconds": self.seconds}
        if self.convergence is not None:
            out["convergence"] = self.convergence.summary()
        if self.grid_axes is not None:
            out["grid_points"] = int(np.prod([len(a) for a in self.grid_axes]))
        return out


def _result(criterion, method, theta, data, seconds, **extra) -> FitResult:
    theta = np.asarray(theta, dtype=float)
    se, cond, pred = _standard_errors(*_jacobian_fn(criterion)(jnp.asarray(theta), data), data)
    obs = np.asarray(data.sigma1)
    return FitResult(criterion, method, theta, float(adjusted_r2(obs, pred, criterion.m)),
                     float(np.sqrt(np.mean((pred - obs) ** 2))) / 1e6, float(np.sum((pred - obs) ** 2)),
                     data.n, se, cond, seconds, **extra)


def _check(criterion: Criterion, data) -> None:
    if data.n < min_tests(criterion.m):
        raise ValueError(f"{data.source}: {data.n} tests are too few to fit {criterion.m} coefficients "
                         f"of {criterion.name} (need more than {criterion.m + 1})")


def _loss_fn(criterion: Criterion):
    def loss(u, data, w):
        r = criterion.predict(criterion.from_unbounded(u), data) - data.sigma1
        mean = jnp.sum(w * data.sigma1) / jnp.sum(w)
        st = jnp.sum(w * (data.sigma1 - mean) ** 2)
        return jnp.sum(w * r**2) / jnp.where(st > 0, st, 1.0)
    return loss


@functools.lru_cache(maxsize=64)
def _gd_runner(criterion: Criterion, steps: int, polish: int, learning_rate: float, gtol: float):
    loss = _loss_fn(criterion)
    vg = jax.value_and_grad(loss)
    adam = optax.adam(optax.exponential_decay(learning_rate, steps, 1e-2))

    def run_adam(u, data, w):
        hist0 = jnp.full(steps, jnp.nan)

        def cond(c):
            i, _, _, _, gn = c
            return (i < steps) & (gn > gtol)

        def body(c):
            i, u, st, hist, _ = c
            v, g = vg(u, data, w)
            upd, st = adam.update(g, st, u)
            return i + 1, optax.apply_updates(u, upd), st, hist.at[i].set(v), jnp.linalg.norm(g)

        i, u, _, hist, _ = jax.lax.while_loop(cond, body, (0, u, adam.init(u), hist0, jnp.inf))
        return u, hist, i

    lbfgs = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(max_backtracking_steps=20, store_grad=True))

    def run_lbfgs(u, data, w):
        f = lambda x: loss(x, data, w)  # noqa: E731
        vgs = optax.value_and_grad_from_state(f)
        hist0 = jnp.full(polish, jnp.nan)

        def cond(c):
            i, _, _, _, gn = c
            return (i < polish) & (gn > gtol)

        def body(c):
            i, u, st, hist, _ = c
            v, g = vgs(u, state=st)
            upd, st = lbfgs.update(g, st, u, value=v, grad=g, value_fn=f)
            u2 = optax.apply_updates(u, upd)
            ok = jnp.all(jnp.isfinite(u2))
            return i + 1, jnp.where(ok, u2, u), st, hist.at[i].set(v), jnp.where(ok, jnp.linalg.norm(g), 0.0)

        i, u, _, hist, _ = jax.lax.while_loop(cond, body, (0, u, lbfgs.init(u), hist0, jnp.inf))
        return u, hist, i

    def run(theta0, data, w):
        u0 = criterion.to_unbounded(theta0)
        u, h1, i1 = run_adam(u0, data, w)
        if polish > 0:
            u, h2, i2 = run_lbfgs(u, data, w)
        else:
            h2, i2 = jnp.zeros(0), 0 * i1
        v, g = vg(u, data, w)
        return criterion.from_unbounded(u), v, jnp.linalg.norm(g), h1, h2, i1, i2

    return _jit_on_arrays(jax.vmap(run, in_axes=(0, None, None)))


def _starts(criterion: Criterion, data, starts: int, seed: int, init) -> np.ndarray:
    low, high = (np.asarray(x, dtype=float) for x in criterion.box(data))
    safe_low = np.where(low > 0, low, 1.0)
    logs = (low > 0) & (high / safe_low > 10.0)
    centre = np.where(logs, np.sqrt(np.abs(low * high)), 0.5 * (low + high))
    rng = np.random.default_rng(seed)
    z = rng.uniform(size=(starts, low.shape[0]))
    ratio = np.where(logs, high / safe_low, 1.0)
    pts = np.where(logs, safe_low * ratio**z, low + z * (high - low))
    pts[0] = centre if init is None else np.asarray(init, dtype=float)
    return pts


def fit_gd(criterion: Criterion, data, starts: int = 8, steps: int = 1500, polish: int = 100,
           learning_rate: float = 0.05, seed: int = 0, init: Sequence[float] | None = None,
           gtol: float = 1e-9, start_points: np.ndarray | None = None) -> FitResult:
    """Multi-start gradient descent: Adam (``steps``, exponentially decaying rate) then L-BFGS (``polish``).

    Bounds are kept by transforming the parameters (logistic between two bounds, exp above
    one). Start 0 is ``init`` (or the centre of the criterion's box); the others are drawn
    in the box (log-uniform where it spans more than a decade). All starts run at once
    (vmap); the one with the lowest loss is returned. gtol bounds the gradient norm of the
    normalised loss SSE/SST with respect to the unbounded parameters.
    """
    _check(criterion, data)
    if starts < 1 or steps < 1 or polish < 0:
        raise ValueError(f"fit_gd: need starts >= 1, steps >= 1, polish >= 0 (got {starts}, {steps}, {polish})")
    t0 = time.perf_counter()
    if init is not None and np.shape(init) != (criterion.m,):
        raise ValueError(f"fit_gd: init needs {criterion.m} values for {criterion.name}, got shape {np.shape(init)}")
    theta0 = np.asarray(start_points, float) if start_points is not None else _starts(criterion, data, starts, seed, init)
    if theta0.ndim != 2 or theta0.shape[1] != criterion.m:
        raise ValueError(f"fit_gd: start_points must have shape (starts, {criterion.m}), got {theta0.shape}")
    for p, col in zip(criterion.params, theta0.T):
        if np.any(col <= p.lower) or np.any(col >= p.upper):
            raise ValueError(f"fit_gd: starting value of {p.name} outside its bounds ({p.lower}, {p.upper})")
    run = _gd_runner(criterion, int(steps), int(polish), float(learning_rate), float(gtol))
    th, v, gn, h1, h2, i1, i2 = (np.asarray(x) for x in run(jnp.asarray(theta0), data))
    v = np.where(np.isfinite(v), v, np.inf)
    b = int(np.argmin(v))
    theta = th[b]
    hist = np.concatenate([np.asarray(h1[b])[: int(i1[b])], np.asarray(h2[b])[: int(i2[b])]])
    conv = Convergence(np.asarray(i1), np.asarray(i2), v, np.asarray(gn), np.asarray(gn) <= gtol * 10,
                       theta0, b, hist, gtol)
    return _result(criterion, "gd", theta, data, time.perf_counter() - t0, convergence=conv)


def default_grid(criterion: Criterion, data, points: int = 1_000_000) -> tuple[np.ndarray, ...]:
    """Evenly spaced axes over the criterion's box with about ``points`` combinations in all."""
    low, high = (np.asarray(x, dtype=float) for x in criterion.box(data))
    k = max(2, int(math.floor(points ** (1.0 / criterion.m) + 1e-9)))
    return tuple(np.linspace(lo, hi, k) for lo, hi in zip(low, high))


@functools.lru_cache(maxsize=64)
def _grid_runner(criterion: Criterion, sizes: tuple[int, ...], chunk: int):
    total = int(np.prod(sizes))
    nchunks = -(-total // chunk)

    def sse_of(theta, data, w):
        return jnp.sum(w * (criterion.predict(theta, data) - data.sigma1) ** 2)

    def run(axes, data, w):
        def one(c):
            idx = jnp.minimum(c * chunk + jnp.arange(chunk), total - 1)
            ix = jnp.unravel_index(idx, sizes)
            theta = jnp.stack([a[i] for a, i in zip(axes, ix)], axis=-1)
            return jax.vmap(sse_of, in_axes=(0, None, None))(theta, data, w)

        out = jax.lax.map(one, jnp.arange(nchunks)).reshape(-1)[:total]
        return jnp.where(jnp.isfinite(out), out, jnp.inf)

    return _jit_on_arrays(run)


def _grid_sse(criterion: Criterion, axes, data, chunk: int | None) -> np.ndarray:
    sizes = tuple(len(a) for a in axes)
    if chunk is None:
        chunk = max(256, min(int(np.prod(sizes)), (1 << 21) // padded_rows(data.n)))
    run = _grid_runner(criterion, sizes, int(chunk))
    return np.asarray(run(tuple(jnp.asarray(a, dtype=float) for a in axes), data)).reshape(sizes)


def fit_grid(criterion: Criterion, data, axes: Sequence[Sequence[float]] | None = None, points: int = 1_000_000,
             refine: int = 0, chunk: int | None = None) -> FitResult:
    """The paper's grid search: SSE at every combination of the axes, in one jitted, chunked computation.

    axes: one 1-D array of values per coefficient (SI units); default ``default_grid`` with
    about ``points`` combinations. refine > 0 repeats the search that many times on a grid of
    the same size spanning +/- one cell around the best point (clipped to the bounds).
    The R^2 over the first grid is kept in ``grid_r2`` for plots.
    """
    _check(criterion, data)
    t0 = time.perf_counter()
    axes = default_grid(criterion, data, points) if axes is None else tuple(np.asarray(a, dtype=float) for a in axes)
    if len(axes) != criterion.m or any(a.ndim != 1 or a.size < 1 for a in axes):
        raise ValueError(f"fit_grid: need {criterion.m} non-empty 1-D axes for {criterion.name}, got {len(axes)}")
    for p, a in zip(criterion.params, axes):
        if np.any(a < p.lower) or np.any(a > p.upper):
            raise ValueError(f"fit_grid: axis {p.name} has values outside its bounds [{p.lower}, {p.upper}]")
    obs = np.asarray(data.sigma1)
    sst = float(np.sum((obs - obs.mean()) ** 2))
    n, m = data.n, criterion.m
    first_axes, first_r2 = axes, None
    for level in range(refine + 1):
        sse = _grid_sse(criterion, axes, data, chunk)
        if level == 0:
            first_r2 = 1.0 - (sse / (n - m - 1)) / (sst / (n - 1))
        best = np.unravel_index(int(np.argmin(sse)), sse.shape)
        theta = np.array([a[i] for a, i in zip(axes, best)])
        if level < refine:
            new = []
            for p, a, i in zip(criterion.params, axes, best):
                cell = (a[-1] - a[0]) / max(len(a) - 1, 1)
                lo = max(a[i] - cell, p.lower)
                hi = min(a[i] + cell, p.upper)
                new.append(np.linspace(lo, hi, len(a)) if len(a) > 1 else a)
            axes = tuple(new)
    return _result(criterion, "grid", theta, data, time.perf_counter() - t0, grid_axes=first_axes, grid_r2=first_r2)


def confirm_by_grid(gd: FitResult, data, half_width: float = 0.1, points: int = 21, refine: int = 1) -> FitResult:
    """A grid search around a gradient-descent optimum: each axis spans theta (1 +/- half_width)
    (clipped to the bounds) with ``points`` values, refined ``refine`` times."""
    axes = []
    for p, t in zip(gd.criterion.params, gd.theta):
        w = half_width * max(abs(t), 1e-12)
        lo, hi = max(t - w, p.lower), min(t + w, p.upper)
        if lo == p.lower and p.lower > -math.inf:
            lo = p.lower + 1e-6 * w
        axes.append(np.linspace(lo, hi, points))
    return fit_grid(gd.criterion, data, axes, refine=refine)


def compare(a: FitResult, b: FitResult) -> dict[str, Any]:
    """Differences b - a: R^2, RMSE (MPa) and every coefficient (report units, absolute and relative)."""
    pa, pb = a.params, b.params
    return {"r2": b.r2 - a.r2, "rmse_MPa": b.rmse_MPa - a.rmse_MPa,
            "params": {k: pb[k] - pa[k] for k in pa},
            "params_relative": {k: (pb[k] - pa[k]) / abs(pa[k]) if pa[k] != 0 else math.inf for k in pa}}


