"""The simulated strength database (docs/database.md): every rock mass criterion fitted to a
campaign table, leave-one-joint-system-out cross-validation, and what a table holds.

The fits use the jointed rows only (a non-empty ``system``, or, without that column, a
non-zero fracture tensor): an intact row has F = 0, so every criterion predicts it exactly
(S_r = 1) whatever its coefficients; it would only inflate R^2. Each criterion is fitted by
multi-start gradient descent (``fit.fit_gd``) and confirmed by a grid search around the
optimum (``fit.confirm_by_grid``). A criterion whose coefficients the data do not determine
(too few tests, or a flat direction of the least-squares problem, e.g. Eq. 10's sigma_3
branch when the table has one sigma_3) is reported as such, without coefficients.

Cross-validation holds out each joint system in turn, fits on the others and predicts the
held-out one. Every fold keeps the shape of the whole jointed set (one compiled program
for all folds): the held-out rows are replaced by neutral rows, F = 0 and
sigma_1 = sigma_I = the mean strength of the training rows, whose residual is exactly zero
for every criterion and coefficient, and which leave the training rows' total sum of squares
(the loss's normalisation) unchanged. So the fold's loss is the training subset's loss.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import types
from collections import Counter
from pathlib import Path
from typing import Any, Sequence

import jax.numpy as jnp
import numpy as np

from criteria import data as cdata
from criteria import fit, rockmass
from criteria.fit import FitResult, adjusted_r2
from criteria.plan import SIGMA2_STEP

__all__ = ["COMMITTED_TABLE", "RESOLUTION_TABLE", "CRITERIA_ORDER", "jointed", "CriterionFit", "fit_all",
           "Fold", "CrossVal", "crossval", "solve_biaxial", "intact_strength_of", "determined", "TableInfo", "table_info", "resolve_criteria"]

_ROOT = Path(__file__).resolve().parents[1]
COMMITTED_TABLE = _ROOT / "data" / "database" / "database.csv"  # the campaign's --out folder, committed
RESOLUTION_TABLE = _ROOT / "benchmarks" / "results" / "resolution" / "N1000" / "database.csv"
CRITERIA_ORDER = ("eq13", "eq14", "eq10", "eq11", "kulatilake2006", "he2016")
CONFIRM_COMBINATIONS = 200_000  # about this many grid points around each optimum (even count per axis)


def resolve_criteria(names: str | Sequence[str]) -> tuple[str, ...]:
    """'all' or names in ``rockmass.CRITERIA`` -> a tuple of names (unknown names: ValueError)."""
    names = (names,) if isinstance(names, str) else tuple(names)
    if names == ("all",):
        return CRITERIA_ORDER
    for n in names:
        if n not in rockmass.CRITERIA:
            raise ValueError(f"unknown criterion {n!r} (choose from all, {', '.join(CRITERIA_ORDER)})")
    return names


def is_jointed(data: cdata.StrengthData) -> np.ndarray:
    """Per row: jointed (a system label, or without labels a non-zero fracture tensor)."""
    if data.system:
        return np.array([s != "" for s in data.system])
    return (np.asarray(data.F11) + np.asarray(data.F22) + np.asarray(data.F33)) > 0


def jointed(data: cdata.StrengthData) -> cdata.StrengthData:
    """The jointed rows (``is_jointed``)."""
    mask = is_jointed(data)
    if not mask.any():
        raise ValueError(f"{data.source}: no jointed rows (every row is intact: empty system, F = 0)")
    return data.take(mask).replace(left_out=data.left_out)


def intact_tests(data: cdata.StrengthData) -> cdata.StrengthData:
    """The intact rows (not ``is_jointed``): what an intact criterion is fitted to."""
    mask = ~is_jointed(data)
    if not mask.any():
        raise ValueError(f"{data.source}: no intact rows (every row names a joint system or has F > 0): "
                         "an intact criterion needs intact tests")
    return data.take(mask).replace(left_out=data.left_out)


LOOSE = 100.0  # standard error / max(|value|, box span) above which a coefficient counts as not determined


LIMITING_FORM = "these data ask for a limiting form of the criterion, where its coefficients are not all determined"


def determined(criterion, theta, data, keep=None) -> tuple[bool, str, float]:
    """Whether ``data`` determine the coefficients at theta: (ok, reason, condition number).

    keep: a mask of the rows that count (others are neutral rows); n is their number.
    Not determined: n <= m + 1; a limiting form (a coefficient at one of its hard bounds, to
    1e-6 of its box, or one whose effect over its value and box is below 1e-9 of the
    predictions); a flat direction, where the condition number of the column-scaled
    Jacobian exceeds ``fit.FLAT_CONDITION`` (the reason names the coefficients of the
    flattest direction); or a near-flat one, a standard error above ``LOOSE`` x the larger
    of the coefficient and its box."""
    m = criterion.m
    pred, J = fit._jacobian_fn(criterion)(np.asarray(theta, dtype=float), data)
    pred, J = np.asarray(pred), np.asarray(J)
    if keep is not None:
        pred, J = pred[np.asarray(keep)], J[np.asarray(keep)]
    n = J.shape[0]
    if n < fit.min_tests(m):
        return False, f"{n} tests are too few for {m} coefficients (need more than {m + 1})", math.inf
    theta = np.asarray(theta, dtype=float)
    low, high = (np.asarray(b, dtype=float) for b in criterion.box(data))
    names = [p.report_name for p in criterion.params]
    at = [f"{p.report_name} = {p.to_report(t):.3g} at its {'lower' if b == p.lower else 'upper'} bound {p.to_report(b):g}"
          for p, t, span in zip(criterion.params, theta, high - low) for b in (p.lower, p.upper)
          if math.isfinite(b) and abs(t - b) < 1e-6 * span]
    # A coefficient's effect over the larger of its value and its box, against the predictions:
    # nil where the fit went to a limiting form (Eq. 13's q once p -> 0, or q -> inf).
    scale = np.linalg.norm(J, axis=0)
    reach = scale * np.maximum(np.abs(theta), high - low) / max(float(np.linalg.norm(pred)), 1e-300)
    dead = [nm for nm, r in zip(names, reach) if not r > 1e-9]
    if at or dead:
        why = "; ".join(at + ([f"{', '.join(dead)} without effect on any prediction there"] if dead else []))
        return False, f"{why}: {LIMITING_FORM}", math.inf
    _, sv, vt = np.linalg.svd(J / scale, full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if not cond < fit.FLAT_CONDITION:
        v = np.abs(vt[-1])
        flat = [nm for nm, x in zip(names, v) if x > 0.2 * v.max()]
        return False, (f"{', '.join(flat)} not determined by these data (a flat direction: condition number "
                       f"{cond:.1e} of the scaled Jacobian)"), cond
    # A near-flat direction short of that: the data cannot place a coefficient within LOOSE x
    # its plausible range (Eq. 13 run off to lambda, p -> inf, where only lambda / p counts).
    sigma1 = np.asarray(data.sigma1) if keep is None else np.asarray(data.sigma1)[np.asarray(keep)]
    se = fit._standard_errors(pred, J, types.SimpleNamespace(sigma1=sigma1))[0]
    loose = [nm for nm, e, t, span in zip(names, se, theta, high - low) if not e < LOOSE * max(abs(t), span)]
    if loose:
        return False, (f"{', '.join(loose)} not determined by these data (standard error above {LOOSE:g} x the "
                       f"larger of the value and its box: a near-flat direction)"), cond
    return True, "", cond


@dataclasses.dataclass(frozen=True)
class CriterionFit:
    """One criterion fitted to a table: gradient descent, its grid confirmation, the paper's values."""

    name: str
    n: int
    gd: FitResult | None
    confirm: FitResult | None
    determined: bool
    reason: str
    condition: float

    @property
    def confirmed(self) -> bool:
        """The grid around the optimum found nothing better (R^2 within 1e-6)."""
        return self.confirm is not None and self.confirm.r2 - self.gd.r2 <= 1e-6

    @property
    def paper(self) -> dict | None:
        return rockmass.PAPER_FITS.get(self.name)

    @property
    def limiting_form(self) -> dict[str, float] | None:
        """The coefficients of the limiting form the fit went to (a coefficient at a bound or
        without effect: the others describe that form), or None where it did not go to one."""
        if self.determined or self.gd is None or LIMITING_FORM not in self.reason:
            return None
        return dict(self.gd.params)

    def line(self) -> str:
        """One line: coefficients, R^2, RMSE, the paper's, or why there are no coefficients."""
        paper = self.paper
        if not self.determined:
            fit_part = "" if self.gd is None else f" (R^2 = {self.gd.r2:.4f}, RMSE = {self.gd.rmse_MPa:.3f} MPa)"
            form = self.limiting_form
            if form:
                fit_part += "; the limiting form found: " + ", ".join(f"{k} = {v:.4g}" for k, v in form.items())
            return f"{self.name:15s} not determined: {self.reason}{fit_part}"
        ps = ", ".join(f"{k} = {v:.4g}" for k, v in self.gd.params.items())
        out = (f"{self.name:15s} {ps}; R^2 = {self.gd.r2:.4f}, RMSE = {self.gd.rmse_MPa:.3f} MPa, n = {self.n}; "
               f"grid {'confirms' if self.confirmed else 'does NOT confirm'} (R^2 grid - gd "
               f"{self.confirm.r2 - self.gd.r2:+.1e})")
        if paper:
            out += ("; paper: " + ", ".join(f"{k} = {v:g}" for k, v in paper["params"].items())
                    + f", R^2 = {paper['r2']:g}")
        return out

    def to_json(self) -> dict[str, Any]:
        gd = self.gd
        return {"criterion": self.name, "n": self.n, "m": rockmass.CRITERIA[self.name].m,
                "determined": self.determined, "reason": self.reason or None, "condition": self.condition,
                "params": gd.params if (gd is not None and self.determined) else None,
                "limiting_form": self.limiting_form,
                "stderr": ({k: (v if math.isfinite(v) else None) for k, v in gd.stderr_params.items()}
                           if (gd is not None and self.determined) else None),
                "r2": None if gd is None else gd.r2, "rmse_MPa": None if gd is None else gd.rmse_MPa,
                "confirm_grid": None if self.confirm is None else {
                    "r2": self.confirm.r2, "rmse_MPa": self.confirm.rmse_MPa, "params": self.confirm.params,
                    "grid_points": int(np.prod([len(a) for a in self.confirm.grid_axes]))},
                "confirmed": self.confirmed if self.determined else None,
                "convergence": None if gd is None else gd.convergence.summary(),
                "paper": self.paper}


def _confirm_points(m: int) -> int:
    k = int(CONFIRM_COMBINATIONS ** (1.0 / m))
    return max(4, min(40, k - k % 2))  # even: the grid straddles the optimum without containing it


def fit_all(data: cdata.StrengthData, criteria: str | Sequence[str] = "all", starts: int = 8, steps: int = 1500,
            polish: int = 100, seed: int = 0) -> dict[str, CriterionFit]:
    """Fit each criterion to the jointed rows of ``data`` by gradient descent, confirmed by a
    grid around the optimum. Criteria the rows do not determine carry the reason."""
    db = jointed(data)
    out = {}
    for name in resolve_criteria(criteria):
        c = rockmass.CRITERIA[name]
        if db.n < fit.min_tests(c.m):
            out[name] = CriterionFit(name, db.n, None, None, False,
                                     f"{db.n} jointed tests are too few for {c.m} coefficients "
                                     f"(need more than {c.m + 1})", math.inf)
            continue
        gd = fit.fit_gd(c, db, starts=starts, steps=steps, polish=polish, seed=seed)
        ok, why, cond = determined(c, gd.theta, db)
        conf = fit.confirm_by_grid(gd, db, points=_confirm_points(c.m)) if ok else None
        out[name] = CriterionFit(name, db.n, gd, conf, ok, why, cond)
    return out


@dataclasses.dataclass(frozen=True)
class Fold:
    """One held-out joint system: the fit on the others and its prediction of this one."""

    system: str
    n_train: int
    n_test: int
    theta: np.ndarray | None
    params: dict[str, float] | None
    determined: bool
    reason: str
    train_r2: float
    rmse_MPa: float
    r2: float  # 1 - SSE/SST over the held-out rows (the adjusted R^2 with m = 0)
    observed_MPa: np.ndarray
    predicted_MPa: np.ndarray
    n_biaxial: int = 0         # held-out biaxial rows (sigma_1 = sigma_2)
    n_biaxial_solved: int = 0  # of them, predicted from sigma_3 and F alone (``solve_biaxial``)

    def to_json(self) -> dict[str, Any]:
        return {"system": self.system, "n_train": self.n_train, "n_test": self.n_test,
                "params": self.params if self.determined else None, "determined": self.determined,
                "reason": self.reason or None, "train_r2": self.train_r2, "rmse_MPa": self.rmse_MPa, "r2": self.r2,
                "n_biaxial": self.n_biaxial, "n_biaxial_solved": self.n_biaxial_solved}


@dataclasses.dataclass(frozen=True)
class CrossVal:
    """Leave-one-joint-system-out cross-validation of one criterion."""

    criterion: str
    source: str
    folds: tuple[Fold, ...]
    rmse_MPa: float  # over every held-out prediction
    r2: float
    not_held_out: tuple[str, ...] = ()  # systems with too few rows to score (drop_small=True)
    biaxial: str = "solved"  # how held-out biaxial rows were predicted (``crossval``)

    def to_json(self) -> dict[str, Any]:
        return {"criterion": self.criterion, "table": self.source, "rmse_MPa": self.rmse_MPa, "r2": self.r2,
                "biaxial": self.biaxial, "n_biaxial": sum(f.n_biaxial for f in self.folds),
                "n_biaxial_solved": sum(f.n_biaxial_solved for f in self.folds),
                "folds": [f.to_json() for f in self.folds], "not_held_out": list(self.not_held_out),
                "undetermined_folds": [f.system for f in self.folds if not f.determined]}

    def lines(self) -> list[str]:
        fitted = [f for f in self.folds if f.theta is not None]
        out = [f"{self.criterion}: leave-one-joint-system-out over {len(self.folds)} systems: " + (
            f"RMSE = {self.rmse_MPa:.3f} MPa, R^2 = {self.r2:.4f} (every held-out prediction)" if fitted
            else "no fold could be fitted")]
        nb, ns = sum(f.n_biaxial for f in self.folds), sum(f.n_biaxial_solved for f in self.folds)
        if nb:
            out.append(f"  held-out biaxial rows: {ns} of {nb} predicted from sigma_3 and F alone (their strength "
                       f"solved for), {nb - ns} at their measured sigma_2" + (
                           "" if self.biaxial == "solved" else " (asked for)"))
        for f in self.folds:
            if f.theta is None:
                out.append(f"  held out {f.system:15s} n = {f.n_test:3d}: not fitted: {f.reason}")
                continue
            note = "" if f.determined else f"  [fit on the others not determined: {f.reason}]"
            out.append(f"  held out {f.system:15s} n = {f.n_test:3d}: RMSE = {f.rmse_MPa:.3f} MPa, "
                       f"R^2 = {f.r2:8.4f} (fit on {f.n_train}: R^2 = {f.train_r2:.4f}){note}")
        if self.not_held_out:
            out.append(f"  not held out (fewer than 2 rows): {', '.join(self.not_held_out)}")
        return out


def _neutral(db: cdata.StrengthData, train: np.ndarray) -> cdata.StrengthData:
    """db with the rows outside ``train`` made neutral (module docstring): zero residual for every
    coefficient, and the training rows' mean and sum of squares unchanged."""
    s1 = np.asarray(db.sigma1)
    mean = float(np.mean(s1[train]))
    t = np.asarray(train)
    w = lambda a, v: np.where(t, np.asarray(a), v)  # noqa: E731
    return db.replace(sigma1=jnp.asarray(w(db.sigma1, mean)), sigma_I=jnp.asarray(w(db.sigma_I, mean)),
                      F11=jnp.asarray(w(db.F11, 0.0)), F22=jnp.asarray(w(db.F22, 0.0)),
                      F33=jnp.asarray(w(db.F33, 0.0)))


def intact_strength_of(data: cdata.StrengthData, step: float = SIGMA2_STEP):
    """sigma_I(sigma_2, sigma_3) in Pa from the table's intact rows, by the campaign table's own
    rule (``jaxdem.campaign.table.intact_strength``: the line between the bracketing intact
    tests at that sigma_3, at most ``step`` x sigma_c apart, else Modified Lade fitted to
    them): a function (s2, s3) -> Pa or None, or None where the table has no intact rows.
    sigma_c is the intact rows' (a table without that column has 1 Pa: Lade only); step is
    the plan's sigma_2 step (the table does not record it; the paper's plan by default)."""
    from jaxdem.campaign.table import intact_strength

    mask = ~is_jointed(data)
    if not mask.any():
        return None
    rows = [{"sigma1_MPa": a / 1e6, "sigma2_MPa": b / 1e6, "sigma3_MPa": c / 1e6}
            for a, b, c in zip(*(np.asarray(x)[mask] for x in (data.sigma1, data.sigma2, data.sigma3)))]
    at = intact_strength(rows, step * float(np.asarray(data.sigma_c)[mask][0]) / 1e6)

    def sigma_I(s2: float, s3: float):
        v, _ = at(s2 / 1e6, s3 / 1e6)
        return None if v is None else v * 1e6
    return sigma_I


HALVINGS = 40  # of an iterate that left sigma_I's domain: 2^-40 of the step


def solve_biaxial(criterion, theta, rows: cdata.StrengthData, sigma_I_at, iterations: int = 100,
                  rtol: float = 1e-10) -> np.ndarray:
    """The strengths (Pa) the criterion predicts for biaxial rows (sigma_1 = sigma_2 = s) from their
    sigma_3, F and sigma_c alone: the root of h(s) = g(s) - s, g(s) = sigma_J(theta; sigma_2 = s,
    sigma_3, sigma_I(s, sigma_3)), by the secant method from s0 = the intact strength at
    sigma_2 = sigma_3 and s1 = g(s0), s kept >= sigma_3 (a biaxial strength is above its
    confinement). sigma_I_at: (s2, s3) -> Pa or None. An iterate where sigma_I is unknown (past
    the intact tests, without Lade) is halved back toward the last known one (at most
    ``HALVINGS`` times). NaN for a row without a start (sigma_I unknown at sigma_2 = sigma_3)
    or where |h| does not fall to rtol x s: no root within sigma_I's domain."""
    s3 = np.asarray(rows.sigma3, dtype=float)
    predict = fit.predict_fn(criterion)
    theta = jnp.asarray(theta)

    def g(s):
        i = np.array([np.nan if v is None else v for v in (sigma_I_at(float(a), float(b)) for a, b in zip(s, s3))])
        ok = np.isfinite(i) & np.isfinite(s)
        safe = np.where(ok, s, s3)
        out = np.asarray(predict(theta, rows.replace(sigma1=safe, sigma2=safe, sigma_I=np.where(ok, i, 1.0))))
        return np.where(ok, out, np.nan)

    def known(x, back):
        """x, g(x) with x halved toward ``back`` (where g is known) wherever g(x) is unknown."""
        gx = g(x)
        for _ in range(HALVINGS):
            lost = ~np.isfinite(gx) & np.isfinite(back)
            if not lost.any():
                break
            x = np.where(lost, 0.5 * (x + back), x)
            gx = np.where(lost, g(x), gx)
        return x, gx

    x0 = np.array([np.nan if v is None else v for v in (sigma_I_at(float(b), float(b)) for b in s3)])
    x0, g0 = known(x0, np.where(np.isfinite(x0), s3, np.nan))  # at s = sigma_3, sigma_I is x0's own
    h0 = g0 - x0
    x1, g1 = known(np.maximum(x0 + h0, s3), x0)
    for _ in range(iterations):
        h1 = g1 - x1
        done = np.abs(h1) <= rtol * np.abs(x1)
        if np.all(done | ~np.isfinite(h1)):
            break
        dh = h1 - h0
        step = np.where(dh != 0, h1 * (x1 - x0) / np.where(dh != 0, dh, 1.0), 0.0)
        x0, h0 = x1, h1
        x1, g1 = known(np.where(done, x1, np.maximum(x1 - step, s3)), x1)
    h1 = g1 - x1
    return np.where(np.abs(h1) <= rtol * np.abs(x1), x1, np.nan)


def crossval(data: cdata.StrengthData, criterion: str = "eq13", starts: int = 8, steps: int = 1500,
             polish: int = 100, seed: int = 0, drop_small: bool = False, biaxial: str = "solved",
             sigma2_step: float = SIGMA2_STEP) -> CrossVal:
    """Leave-one-joint-system-out: for each system, fit ``criterion`` by gradient descent on the
    other systems' rows and predict the held-out rows (RMSE in MPa and R^2 per system, and over
    every held-out prediction). A system with one row has no R^2: ValueError, or with
    drop_small=True it stays in every training set and is listed in ``not_held_out``.

    A biaxial row's sigma_2 is its own strength (sigma_1 = sigma_2), and its sigma_I depends on
    it. biaxial="solved" (default) predicts a held-out biaxial row from its sigma_3 and F alone
    (``solve_biaxial``, sigma_I from the table's intact rows by the table's rule,
    ``intact_strength_of`` with the plan's sigma_2 step ``sigma2_step`` x sigma_c), where the
    intact rows allow; the others (no intact rows, or a solve that gives NaN), and every one
    with biaxial="measured", at their measured sigma_2 and sigma_I."""
    if biaxial not in ("solved", "measured"):
        raise ValueError(f"crossval: biaxial = {biaxial!r} must be 'solved' or 'measured'")
    c = rockmass.CRITERIA[resolve_criteria(criterion)[0]]
    sigma_I_at = intact_strength_of(data, sigma2_step) if biaxial == "solved" else None
    db = jointed(data)
    if not db.system:
        raise ValueError(f"{data.source}: no system column: cross-validation needs each row's joint system")
    systems = list(dict.fromkeys(db.system))
    label = np.array(db.system)
    counts = Counter(db.system)
    small = tuple(s for s in systems if counts[s] < 2)
    if small and not drop_small:
        s = small[0]
        raise ValueError(f"{data.source}: system {s} has {counts[s]} row with status done: a held-out system "
                         f"needs at least 2 rows for its R^2")
    held = [s for s in systems if s not in small]
    if len(systems) < 2 or not held:
        raise ValueError(f"{data.source}: cross-validation needs at least 2 joint systems with 2 or more rows "
                         f"(the table has {', '.join(f'{s}: {counts[s]}' for s in systems)})")
    s1 = np.asarray(db.sigma1)
    is_biaxial = s1 == np.asarray(db.sigma2)
    folds, obs_all, pred_all = [], [], []
    for s in held:
        test = label == s
        train = ~test
        n_train = int(train.sum())
        if n_train < fit.min_tests(c.m):
            folds.append(Fold(s, n_train, int(test.sum()), None, None, False,
                              f"{n_train} training tests are too few for {c.m} coefficients", math.nan,
                              math.nan, math.nan, s1[test] / 1e6, np.full(int(test.sum()), np.nan),
                              int((test & is_biaxial).sum()), 0))
            continue
        masked = _neutral(db, train)
        r = fit.fit_gd(c, masked, starts=starts, steps=steps, polish=polish, seed=seed)
        ok, why, _ = determined(c, r.theta, masked, keep=train)
        pred = np.array(c.predict(np.asarray(r.theta), db))  # a writable copy
        train_r2 = float(adjusted_r2(s1[train], pred[train], c.m))
        bi = test & is_biaxial
        n_solved = 0
        if sigma_I_at is not None and bi.any():
            solved = solve_biaxial(c, r.theta, db.take(bi), sigma_I_at)
            put = np.flatnonzero(bi)[np.isfinite(solved)]
            pred[put] = solved[np.isfinite(solved)]
            n_solved = int(put.size)
        folds.append(Fold(s, n_train, int(test.sum()), r.theta, c.report(r.theta), ok, why, train_r2,
                          float(np.sqrt(np.mean((pred[test] - s1[test]) ** 2))) / 1e6,
                          float(adjusted_r2(s1[test], pred[test], 0)), s1[test] / 1e6, pred[test] / 1e6,
                          int(bi.sum()), n_solved))
        obs_all.append(s1[test])
        pred_all.append(pred[test])
    if obs_all:
        o, p = np.concatenate(obs_all), np.concatenate(pred_all)
        total_rmse, total_r2 = float(np.sqrt(np.mean((p - o) ** 2))) / 1e6, float(adjusted_r2(o, p, 0))
    else:
        total_rmse = total_r2 = math.nan
    return CrossVal(c.name, data.source, tuple(folds), total_rmse, total_r2, small, biaxial)


@dataclasses.dataclass(frozen=True)
class TableInfo:
    """What a campaign table holds and where it came from (manifest.json and result files beside it).
    done_jointed, done_intact, systems: the rows the fits use (``cdata.is_strength``)."""

    path: str
    rows: int
    status: dict[str, int]
    done_jointed: int
    done_intact: int
    systems: tuple[str, ...]
    particles: tuple[int, ...]
    seeds: tuple[int, ...]
    params: str | None
    code_version: str | None
    plan: str | None

    @property
    def done(self) -> int:
        return self.status.get("done", 0)

    def joint_friction(self) -> float | None:
        """mu_J of the parameter file the manifest names (a path as recorded, else from the
        repository's root, where the campaign runs), or None without one."""
        if not self.params:
            return None
        from jaxdem import params as jparams

        p = Path(self.params)
        if not p.is_absolute() and not p.exists():
            p = _ROOT / p
        return float(jparams.load_toml(jparams.params_path(p)).joint_friction)

    def line(self) -> str:
        st = ", ".join(f"{v} {k}" for k, v in sorted(self.status.items()) if k != "done")
        return (f"{self.path}: {self.done} rows done of {self.rows}" + (f" ({st})" if st else "")
                + f"; {self.done_intact} intact, {self.done_jointed} jointed over {len(self.systems)} joint systems; "
                f"particles {', '.join(map(str, self.particles)) or 'unknown'}, seed "
                f"{', '.join(map(str, self.seeds)) or 'unknown'}; parameters: {self.params or 'unknown'}; "
                f"code version {self.code_version or 'unknown'}")


def table_info(path: str | os.PathLike) -> TableInfo:
    """Count a table's rows by status and read its provenance: the manifest's parameters, plan
    and code version, the particles and seed from the done rows' result files."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = [r for r in csv.DictReader(fh) if any((v or "").strip() for v in r.values())]
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise ValueError(f"{path}: cannot read the table ({e})") from None
    status = Counter((r.get("status") or "done").strip() for r in rows)
    done = [r for r in rows if (r.get("status") or "done").strip() == "done"]
    # What the fits will use: rows whose sigma_1 is a strength (cdata.load's rule).
    fitted = [r for r in done if cdata.is_strength(r.get("status"), r.get("peak_reached"))]
    jointed_rows = [r for r in fitted if (r.get("system") or "").strip()]
    manifest = {}
    mpath = path.parent / "manifest.json"
    if mpath.is_file():
        try:
            manifest = json.loads(mpath.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{mpath}: not readable JSON ({e})") from None
    particles, seeds = set(), set()
    for r in done:
        rf = (r.get("result_file") or "").strip()
        if rf and (path.parent / rf).is_file():
            try:
                st = json.loads((path.parent / rf).read_text()).get("settings", {})
            except (OSError, ValueError):
                continue
            if st.get("particles") is not None:
                particles.add(int(st["particles"]))
            if st.get("seed") is not None:
                seeds.add(int(st["seed"]))
    return TableInfo(str(path), len(rows), dict(status), len(jointed_rows), len(fitted) - len(jointed_rows),
                     tuple(dict.fromkeys(r["system"].strip() for r in jointed_rows)), tuple(sorted(particles)),
                     tuple(sorted(seeds)), manifest.get("params"), manifest.get("code_version"), manifest.get("plan"))
