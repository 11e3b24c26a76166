"""Optimisers on one ``Objective`` (weighted relative residuals, coordinates u of the
space, within its bounds), each stopping when every target is within its tolerance or
the budget of simulated tests is spent:

* ``gd``: Levenberg-Marquardt on the residuals with the Jacobian of
  ``calibrate.jacobian.SecantJacobian`` (exact scaling directions + forward differences
  + Broyden updates); steps projected on the bounds.
* ``adam``: optax's Adam on 0.5 |r|^2 with the same Jacobian (gradient J^T r).
* baselines, gradient-free, on the same objective and budget (optional extra
  ``[baselines]``; imported only when chosen): ``nelder-mead`` (scipy.optimize,
  bounded Nelder-Mead), ``cmaes`` (``cma``, N. Hansen's reference CMA-ES),
  ``bo`` (``bayesian-optimization``: Gaussian-process expected improvement).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from calibrate.history import Evaluation
from calibrate.jacobian import SecantJacobian
from calibrate.objective import BudgetExhausted, Objective

METHODS = ("gd", "adam", "nelder-mead", "cmaes", "bo")
BASELINES = {"nelder-mead": "scipy", "cmaes": "cma", "bo": "bayes_opt"}
_PENALTY = 1e6  # cost of an evaluation whose properties could not be measured (baselines)


class Converged(Exception):
    """Every target is within its tolerance."""


@dataclass
class Result:
    """What a calibration ended with. ``best``: the evaluation of least cost;
    ``stopped``: "tolerance" | "budget" | "iterations" | "stalled";
    ``derivatives``: {property: {parameter: d y / d u}} at the best point (gradient
    methods); ``uncertainty``: {parameter: standard error of u} from the seed spread
    (gradient methods, more than one seed), i.e. a relative standard error for log
    parameters."""

    method: str
    best: Evaluation
    evaluations: list
    simulated_tests: int
    wall_s: float
    met: bool
    stopped: str
    derivatives: dict | None = None
    uncertainty: dict | None = None
    notes: list = field(default_factory=list)


def _checked(obj: Objective):
    """f(u, kind) -> Evaluation that raises Converged once the targets are met."""
    def f(u, kind="point"):
        ev = obj(u, kind)
        if obj.met(ev):
            raise Converged
        return ev
    return f


def _uncertainty(obj: Objective, jac: SecantJacobian, ev: Evaluation) -> dict | None:
    """Standard error of u from the standard error of the seed-mean properties,
    propagated through the pseudo-inverse of J (linearised)."""
    s = ev.per_seed.shape[1]
    if s < 2 or not np.all(np.isfinite(jac.J)):
        return None
    se = np.nanstd(ev.per_seed, axis=1, ddof=1) / np.sqrt(s)
    sr = np.array([t.weight / abs(t.value) for t in obj.targets]) * se
    P = np.linalg.pinv(jac.J)
    cov = P @ np.diag(sr ** 2) @ P.T
    return dict(zip(obj.space.names, np.sqrt(np.clip(np.diag(cov), 0, None)).tolist()))


def lm_step(J, r, lam, u, lo, hi, scale_floor: float = 0.1) -> np.ndarray:
    """One Levenberg-Marquardt step in u (``levenberg_marquardt``), bounded by an active
    set: a coordinate at a bound that the step would push outwards is held there and the
    step solved again without it, until none is (a coordinate inside the box may still be
    clipped at its bound). Clipping an unconstrained step instead keeps the other
    coordinates where they were solved to compensate for the move the bound forbids
    (measured: a step at 4,000 particles that raised the contact friction to offset a
    negative move of the bond friction angle at 0 deg, which the clip then cancelled;
    docs/calibration.md). Zeros: no coordinate is free to move."""
    g = J.T @ r
    A = J.T @ J
    A = A + lam * np.diag(np.maximum(np.diag(A), max(scale_floor * np.diag(A).max(), 1e-12)))
    at_lo, at_hi = u <= lo + 1e-12, u >= hi - 1e-12
    keep = ~((at_lo & (g > 0)) | (at_hi & (g < 0)))  # the descent direction pushes these outwards
    step = np.zeros_like(u, dtype=float)
    while keep.any():
        step[:] = 0.0
        step[keep] = -np.linalg.solve(A[np.ix_(keep, keep)], g[keep])
        out = keep & ((at_lo & (step < 0)) | (at_hi & (step > 0)))
        if not out.any():
            return step
        keep &= ~out
    return np.zeros_like(u, dtype=float)


def levenberg_marquardt(obj: Objective, u0, h: float = 0.03, lam0: float = 1e-3, max_iter: int = 100,
                        refresh_after: int | None = 2, scale_floor: float = 0.1, max_step: float | None = 1.0,
                        difference=(), **_) -> Result:
    """Levenberg-Marquardt (Marquardt's diagonal scaling) on the residuals in u, bounded by
    projection: a step that leaves the box is clipped, and the parameters held at a bound
    by the gradient are dropped from the next step. A rejected step raises lambda x 4
    (accepted: / 3); ``refresh_after`` rejections in a row re-difference the Jacobian
    (None or 0: never; the rejected steps' Broyden updates are all it learns from them).
    ``max_step``: the largest step in any coordinate of u (a trust radius; the step is
    scaled down to it; default 1: a factor e per step for a log parameter), None: unbounded. With ``obj.prior`` (a warm start) the first
    Jacobian is fitted to those evaluations (``SecantJacobian.regress``), and only the
    columns along which none of them moved are differenced, plus the columns of the free
    parameters named in ``difference``: slopes the earlier runs give too noisily, or at
    another resolution where they do not carry over, measured at this start.

    The scaling of a coordinate is at least ``scale_floor`` x the largest (of diag J^T J):
    Marquardt's pure scaling normalises every column, so a column that is only the runs'
    noise (a parameter the targets hardly see, e.g. k_n,min^J for B on the log-linear branch)
    weighs as much as a real one, and with more parameters than well-determined
    directions the step along it is unbounded (measured: a first step that sent k_n,min^J
    to its bound and B to -3,300 /mm; docs/calibration.md). The coordinates are
    dimensionless (ln p or p / range), so damping them alike is meaningful."""
    f = _checked(obj)
    t0 = time.perf_counter()
    jac = SecantJacobian(obj, h)
    named = jac.columns_of(difference)
    stopped, best = "iterations", None
    try:
        ev = f(obj.space.clip(u0))
        best = ev
        if obj.prior:  # a warm start: fitted, and differenced only where the earlier run did not move
            jac.estimate(ev, only=jac.regress(obj.prior, ev) | named)
        else:
            jac.estimate(ev)
        lam, rejected = lam0, 0
        lo, hi = obj.space.u_bounds
        for _ in range(max_iter):
            step = lm_step(jac.J, ev.residuals, lam, ev.u, lo, hi, scale_floor)
            if not step.any():
                stopped = "stalled"
                break
            if max_step and np.abs(step).max() > max_step:
                step *= max_step / np.abs(step).max()
            new = f(ev.u + step)
            if not np.any(new.u != ev.u):
                stopped = "stalled"
                break
            jac.update(ev, new)
            if new.cost < ev.cost:
                ev, lam, rejected = new, lam / 3, 0
                best = ev
            else:
                lam, rejected = lam * 4, rejected + 1
                if refresh_after and rejected >= refresh_after:
                    jac.estimate(ev)
                    rejected = 0
    except Converged:
        best, stopped = obj.evaluations[-1], "tolerance"
    except BudgetExhausted:
        stopped = "budget"
    best = obj.best() if stopped != "tolerance" else best
    deriv = jac.property_derivatives(best) if np.all(np.isfinite(jac.JB)) else None
    return Result("gd", best, list(obj.evaluations), obj.simulated_tests, time.perf_counter() - t0,
                  obj.met(best), stopped, deriv, _uncertainty(obj, jac, best),
                  [f"exact directions: {', '.join(d.name for d in jac.directions) or 'none'}"])


def adam(obj: Objective, u0, h: float = 0.03, learning_rate: float = 0.05, max_iter: int = 200, **_) -> Result:
    """optax Adam on 0.5 |r|^2, gradient J^T r with the secant Jacobian (Broyden-updated
    after each step, re-differenced every len(u) steps)."""
    import optax
    f = _checked(obj)
    t0 = time.perf_counter()
    jac = SecantJacobian(obj, h)
    opt = optax.adam(learning_rate)
    stopped = "iterations"
    try:
        ev = f(obj.space.clip(u0))
        jac.estimate(ev)
        u = ev.u.copy()
        state = opt.init(u)
        for it in range(max_iter):
            g = jac.J.T @ ev.residuals
            upd, state = opt.update(g, state, u)
            u = np.asarray(obj.space.clip(u + np.asarray(upd)))
            new = f(u)
            jac.update(ev, new)
            ev = new
            if (it + 1) % len(u) == 0:
                jac.estimate(ev)
    except Converged:
        stopped = "tolerance"
    except BudgetExhausted:
        stopped = "budget"
    best = obj.evaluations[-1] if stopped == "tolerance" else obj.best()
    return Result("adam", best, list(obj.evaluations), obj.simulated_tests, time.perf_counter() - t0,
                  obj.met(best), stopped)


def _cost(f, u) -> float:
    ev = f(np.asarray(u, float))
    return ev.cost if np.isfinite(ev.cost) else _PENALTY


def _baseline_import(method: str):
    mod = BASELINES[method]
    try:
        return __import__(mod)
    except ImportError:
        raise ValueError(f"--method {method} needs the package {mod!r}: pip install 'jaxdem-rock[baselines]'") from None


def nelder_mead(obj: Objective, u0, max_iter: int = 10_000, **_) -> Result:
    """scipy's Nelder-Mead with bounds (initial simplex: 10 % steps in u)."""
    _baseline_import("nelder-mead")
    from scipy.optimize import minimize
    return _run_baseline("nelder-mead", obj, lambda f, t0: minimize(
        lambda u: _cost(f, u), obj.space.clip(u0), method="Nelder-Mead",
        bounds=list(zip(*obj.space.u_bounds)), options={"maxfev": max_iter, "xatol": 1e-6, "fatol": 1e-12,
                                                        "initial_simplex": _simplex(obj, u0)}))


def _simplex(obj, u0, step=0.1):
    u0 = obj.space.clip(np.asarray(u0, float))
    lo, hi = obj.space.u_bounds
    pts = [u0]
    for j in range(len(u0)):
        p = u0.copy()
        p[j] = p[j] + step if p[j] + step <= hi[j] else p[j] - step
        pts.append(p)
    return np.array(pts)


def cmaes(obj: Objective, u0, seed: int = 0, sigma0: float = 0.2, max_iter: int = 10_000, **_) -> Result:
    """CMA-ES (``cma``), start u0, step sigma0 in u, the box as its bounds."""
    cma = _baseline_import("cmaes")
    lo, hi = obj.space.u_bounds

    def run(f, t0):
        es = cma.CMAEvolutionStrategy(list(obj.space.clip(u0)), sigma0,
                                      {"bounds": [list(lo), list(hi)], "seed": int(seed) + 1, "verbose": -9,
                                       "maxfevals": max_iter})
        while not es.stop():
            xs = es.ask()
            es.tell(xs, [_cost(f, x) for x in xs])
    return _run_baseline("cmaes", obj, run)


def bayesian(obj: Objective, u0, seed: int = 0, init_points: int | None = None, max_iter: int = 10_000,
             n_random: int = 2000, n_smart: int = 3, **_) -> Result:
    """Bayesian optimisation (``bayes_opt``): Gaussian process on -ln(cost) (the cost spans
    decades), expected improvement; the start point first, then ``init_points`` random
    points (default n), then guided. The acquisition is maximised from ``n_random`` random
    points and ``n_smart`` L-BFGS-B starts (the library's 10,000 and 10 took 10 s a step
    on this 2-core machine for 5 parameters)."""
    bo = _baseline_import("bo")
    from bayes_opt import acquisition
    lo, hi = obj.space.u_bounds
    keys = [f"u{j}" for j in range(len(lo))]

    class _EI(acquisition.ExpectedImprovement):
        def suggest(self, gp, target_space, n_random=n_random, n_smart=n_smart, fit_gp=True, random_state=None):
            return super().suggest(gp, target_space, n_random=n_random, n_smart=n_smart, fit_gp=fit_gp,
                                   random_state=random_state)

    def run(f, t0):
        opt = bo.BayesianOptimization(f=None, pbounds={k: (a, b) for k, a, b in zip(keys, lo, hi)},
                                      acquisition_function=_EI(xi=0.01),
                                      random_state=int(seed), verbose=0, allow_duplicate_points=True)
        start = obj.space.clip(u0)
        n0 = len(keys) if init_points is None else init_points
        rng = np.random.default_rng(seed)
        queue = [start] + [lo + (hi - lo) * rng.random(len(lo)) for _ in range(n0)]
        for _ in range(max_iter):
            u = queue.pop(0) if queue else np.array([opt.suggest()[k] for k in keys])
            if not queue and any(np.array_equal(obj.space.clip(u), e.u) for e in obj.evaluations):
                u = lo + (hi - lo) * rng.random(len(lo))  # a repeat costs nothing and teaches nothing
            opt.register(params=dict(zip(keys, u)), target=-float(np.log(_cost(f, u) + 1e-300)))
    return _run_baseline("bo", obj, run)


def _run_baseline(method, obj, run) -> Result:
    f = _checked(obj)
    t0 = time.perf_counter()
    stopped = "iterations"
    try:
        run(f, t0)
    except Converged:
        stopped = "tolerance"
    except BudgetExhausted:
        stopped = "budget"
    if not obj.evaluations:
        raise RuntimeError(f"{method}: no evaluation within the budget")
    best = obj.evaluations[-1] if stopped == "tolerance" else obj.best()
    return Result(method, best, list(obj.evaluations), obj.simulated_tests, time.perf_counter() - t0,
                  obj.met(best), stopped)


RUNNERS = {"gd": levenberg_marquardt, "adam": adam, "nelder-mead": nelder_mead, "cmaes": cmaes, "bo": bayesian}
