"""Matplotlib figures: predicted vs measured strength (paper Figs. 17/19), R^2 over the grid in
slices (Figs. 16/18), strength against sigma_2 for each sigma_3 (Figs. 12-15, 20) and a
lower-hemisphere equal-area map of directional strength. Each takes an optional Axes/Figure.

For a campaign table (docs/database.md), ``database_figures`` writes the set drawn from it:
predicted vs simulated strength for every criterion, R^2 over the grid (Eqs. 13, 14), strength
against sigma_2 (intact with Modified Lade, jointed with Eq. 13), S_r against sigma_2 / sigma_c
and against the fracture tensor, and the cross-validation error per joint system."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from criteria.fit import FitResult  # noqa: E402
from jaxdem.provenance import atomic_path  # noqa: E402

__all__ = ["predicted_vs_observed", "r2_slices", "strength_vs_sigma2", "stereonet", "save", "predicted_vs_simulated",
           "strength_ratio_vs_sigma2", "strength_ratio_vs_fracture_tensor", "crossval_errors", "database_figures"]


def save(fig, path) -> None:
    path = Path(path)
    with atomic_path(path) as tmp:  # a reader never sees half a PNG
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format=path.suffix.lstrip(".") or "png")
    plt.close(fig)


def predicted_vs_observed(fit: FitResult, data, ax=None):
    """Predicted vs measured sigma_1 (MPa) with the 1:1 line and the adjusted R^2."""
    fig, ax = (ax.figure, ax) if ax is not None else plt.subplots(figsize=(4.5, 4.5))
    obs = np.asarray(data.sigma1) / 1e6
    pred = np.asarray(fit.criterion.predict(np.asarray(fit.theta), data)) / 1e6
    ax.scatter(obs, pred, s=12, alpha=0.7, edgecolor="none")
    lim = [0.0, 1.05 * max(obs.max(), pred.max())]
    ax.plot(lim, lim, "k-", lw=1, label="1:1")
    ax.set(xlim=lim, ylim=lim, xlabel="measured strength, MPa", ylabel="predicted strength, MPa",
           title=f"{fit.criterion.name} ({fit.method}): R$^2$ = {fit.r2:.4f}, n = {fit.n}")
    ax.legend(loc="upper left")
    return fig


def r2_slices(fit: FitResult, n_slices: int = 4, fig=None):
    """R^2 over the first two coefficients of the grid, one panel per value of the third
    (slices around the best; 2-coefficient grids give one panel). Colours clipped at R^2 = 0."""
    if fit.grid_r2 is None:
        raise ValueError("r2_slices needs a grid-search result (fit_grid)")
    axes, r2 = fit.grid_axes, np.asarray(fit.grid_r2)
    names = [p.report_name for p in fit.criterion.params]
    best = np.unravel_index(int(np.nanargmax(r2)), r2.shape)
    if r2.ndim == 2:
        slices = [(None, r2)]
    else:
        # Higher dimensions: fix coefficients 4.. at the best point; slice the third.
        sub = r2[(slice(None), slice(None), slice(None)) + tuple(best[3:])]
        k = np.unique(np.clip(best[2] + np.linspace(-len(axes[2]) // 4, len(axes[2]) // 4, n_slices).astype(int),
                              0, len(axes[2]) - 1))
        slices = [(i, sub[:, :, i]) for i in k]
    fig = fig or plt.figure(figsize=(3.6 * len(slices), 3.4))
    for j, (i, img) in enumerate(slices):
        ax = fig.add_subplot(1, len(slices), j + 1)
        m = ax.pcolormesh(axes[1], axes[0], np.clip(img, 0.0, 1.0), shading="auto", cmap="viridis",
                          vmin=0.0, vmax=1.0)
        ax.plot(axes[1][best[1]], axes[0][best[0]], "r+", ms=10)
        ax.set(xlabel=names[1], ylabel=names[0] if j == 0 else None)
        if i is not None:
            ax.set_title(f"{names[2]} = {axes[2][i]:.3g}")
    fig.colorbar(m, ax=fig.axes, label="adjusted R$^2$", shrink=0.9)
    fig.suptitle(f"{fit.criterion.name}: R$^2$ over the grid (best {fit.r2:.4f})", y=1.02)
    return fig


def strength_vs_sigma2(data, fit: FitResult | None = None, systems=None, fig=None, ncols: int = 4):
    """Measured (points) and predicted (lines) sigma_1 against sigma_2, one colour per sigma_3,
    one panel per joint system (MPa)."""
    labels = list(dict.fromkeys(data.system)) if data.system else [""]
    labels = [s for s in labels if systems is None or s in systems]
    nrows = math.ceil(len(labels) / ncols)
    fig = fig or plt.figure(figsize=(3.2 * min(ncols, len(labels)), 2.8 * nrows))
    s1, s2, s3 = (np.asarray(getattr(data, f)) / 1e6 for f in ("sigma1", "sigma2", "sigma3"))
    pred = None if fit is None else np.asarray(fit.criterion.predict(np.asarray(fit.theta), data)) / 1e6
    levels = np.unique(np.round(s3, 6))
    colours = plt.cm.plasma(np.linspace(0, 0.85, len(levels)))
    sysarr = np.array(data.system) if data.system else np.array([""] * data.n)
    for j, lab in enumerate(labels):
        ax = fig.add_subplot(nrows, min(ncols, len(labels)), j + 1)
        for lev, col in zip(levels, colours):
            m = (sysarr == lab) & (np.round(s3, 6) == lev)
            o = np.argsort(s2[m])
            ax.plot(s2[m][o], s1[m][o], "o", ms=3.5, color=col, label=f"$\\sigma_3$ = {lev:.2f}")
            if pred is not None:
                ax.plot(s2[m][o], pred[m][o], "-", lw=1.2, color=col)
        ax.set_title(lab or "intact", fontsize=9)
        ax.set_xlabel("$\\sigma_2$, MPa", fontsize=8)
        if j % ncols == 0:
            ax.set_ylabel("$\\sigma_1$ at failure, MPa", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.axes[0].legend(fontsize=6, loc="upper left")
    if fit is not None:
        fig.suptitle(f"points: data; lines: {fit.criterion.name} ({fit.method}), R$^2$ = {fit.r2:.4f}", y=1.0)
    fig.tight_layout()
    return fig


def stereonet(trend, plunge, sigma_J, weakest=None, ax=None, title: str = ""):
    """Lower-hemisphere equal-area map of strength (MPa) against the direction of sigma_1.
    trend (nt,), plunge (np,) in radians; sigma_J (np, nt) in Pa."""
    fig, ax = (ax.figure, ax) if ax is not None else plt.subplots(figsize=(5, 4.4))
    T, P = np.meshgrid(trend, plunge)
    r = math.sqrt(2.0) * np.sin((0.5 * math.pi - P) / 2.0)  # equal area: radius 1 at the horizontal
    m = ax.pcolormesh(r * np.sin(T), r * np.cos(T), np.asarray(sigma_J) / 1e6, shading="gouraud", cmap="magma")
    t = np.linspace(0, 2 * math.pi, 200)
    ax.plot(np.sin(t), np.cos(t), "k-", lw=1)
    for a, lab in ((0, "N"), (0.5 * math.pi, "E"), (math.pi, "S"), (1.5 * math.pi, "W")):
        ax.text(1.08 * math.sin(a), 1.08 * math.cos(a), lab, ha="center", va="center")
    if weakest is not None:
        rw = math.sqrt(2.0) * math.sin((0.5 * math.pi - weakest.plunge) / 2.0)
        ax.plot(rw * math.sin(weakest.trend), rw * math.cos(weakest.trend), "c*", ms=14,
                label=f"weakest: {weakest.sigma_J / 1e6:.2f} MPa")
        ax.legend(loc="lower left", fontsize=8, bbox_to_anchor=(-0.1, -0.12))
    ax.set_aspect("equal")
    ax.axis("off")
    fig.colorbar(m, ax=ax, label="strength (weakest over $\\sigma_2$ orientation), MPa", shrink=0.8)
    ax.set_title(title or "strength vs direction of $\\sigma_1$ (lower hemisphere, equal area)", fontsize=9, pad=16)
    return fig


def _levels(values, ndigits=3):
    v = np.round(np.asarray(values), ndigits)
    return v, np.unique(v)


def predicted_vs_simulated(fits: dict, data, ncols: int = 3, fig=None):
    """One panel per criterion (``criteria.database.fit_all``): predicted against simulated
    sigma_J (MPa) with the 1:1 line and R^2; a criterion the data do not determine says so."""
    names = list(fits)
    nrows = math.ceil(len(names) / ncols)
    fig = fig or plt.figure(figsize=(3.6 * min(ncols, len(names)), 3.5 * nrows))
    for j, name in enumerate(names):
        ax = fig.add_subplot(nrows, min(ncols, len(names)), j + 1)
        f = fits[name]
        if f.gd is None:
            ax.text(0.5, 0.5, f"{name}: not fitted\n{f.reason}", ha="center", va="center", wrap=True, fontsize=7,
                    transform=ax.transAxes)
            ax.set_axis_off()
            continue
        predicted_vs_observed(f.gd, data, ax=ax)
        title = f"{name}: R$^2$ = {f.gd.r2:.3f}, RMSE {f.gd.rmse_MPa:.2f} MPa"
        if not f.determined:
            title += "\n(coefficients not determined)"
        ax.set_title(title, fontsize=8)
        ax.set_xlabel("simulated $\\sigma_J$, MPa", fontsize=8)
        ax.set_ylabel("predicted $\\sigma_J$, MPa", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return fig


def strength_ratio_vs_sigma2(data, ncols: int = 4, fig=None):
    """S_r = sigma_J / sigma_I against sigma_2 / sigma_c, one panel per joint system, one colour
    per sigma_3 / sigma_c (jointed rows only)."""
    labels = list(dict.fromkeys(data.system))
    nrows = math.ceil(len(labels) / ncols)
    fig = fig or plt.figure(figsize=(3.0 * min(ncols, len(labels)), 2.7 * nrows))
    sc = np.asarray(data.sigma_c)
    sr = np.asarray(data.sigma1) / np.asarray(data.sigma_I)
    s2 = np.asarray(data.sigma2) / sc
    s3, levels = _levels(np.asarray(data.sigma3) / sc)
    colours = plt.cm.plasma(np.linspace(0, 0.85, len(levels)))
    sysarr = np.array(data.system)
    for j, lab in enumerate(labels):
        ax = fig.add_subplot(nrows, min(ncols, len(labels)), j + 1)
        for lev, col in zip(levels, colours):
            m = (sysarr == lab) & (s3 == lev)
            o = np.argsort(s2[m])
            ax.plot(s2[m][o], sr[m][o], "o-", ms=3.5, lw=1, color=col, label=f"$\\sigma_3/\\sigma_c$ = {lev:.2f}")
        ax.set_title(lab, fontsize=9)
        ax.set_ylim(0, 1.05)
        ax.set_xlabel("$\\sigma_2 / \\sigma_c$", fontsize=8)
        if j % ncols == 0:
            ax.set_ylabel("$S_r = \\sigma_J / \\sigma_I$", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.axes[0].legend(fontsize=6, loc="lower left")
    fig.tight_layout()
    return fig


def strength_ratio_vs_fracture_tensor(data, fig=None):
    """S_r against F22 + F33 and against F11, one colour per sigma_3 / sigma_c (jointed rows)."""
    fig = fig or plt.figure(figsize=(8.0, 3.4))
    sc = np.asarray(data.sigma_c)
    sr = np.asarray(data.sigma1) / np.asarray(data.sigma_I)
    s3, levels = _levels(np.asarray(data.sigma3) / sc)
    colours = plt.cm.plasma(np.linspace(0, 0.85, len(levels)))
    xs = (("$F_{22} + F_{33}$", np.asarray(data.F22) + np.asarray(data.F33)), ("$F_{11}$", np.asarray(data.F11)))
    for j, (xlabel, x) in enumerate(xs):
        ax = fig.add_subplot(1, 2, j + 1)
        for lev, col in zip(levels, colours):
            m = s3 == lev
            ax.plot(x[m], sr[m], "o", ms=4, alpha=0.8, color=col, label=f"$\\sigma_3/\\sigma_c$ = {lev:.2f}")
        ax.set(xlabel=xlabel, ylim=(0, 1.05))
        if j == 0:
            ax.set_ylabel("$S_r = \\sigma_J / \\sigma_I$")
            ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def crossval_errors(cvs, ax=None):
    """Leave-one-joint-system-out RMSE (MPa) of each held-out system, one bar per criterion
    (``criteria.database.crossval`` results); hatched bars: fits whose coefficients the other
    systems do not determine."""
    fig, ax = (ax.figure, ax) if ax is not None else plt.subplots(figsize=(max(5.0, 0.8 * len(cvs[0].folds) + 2), 3.6))
    systems = list(dict.fromkeys(f.system for cv in cvs for f in cv.folds))
    w = 0.8 / len(cvs)
    for k, cv in enumerate(cvs):
        by = {f.system: f for f in cv.folds}
        x = np.arange(len(systems)) + (k - (len(cvs) - 1) / 2) * w
        y = [by[s].rmse_MPa if s in by else np.nan for s in systems]
        bars = ax.bar(x, y, w, label=f"{cv.criterion}: overall {cv.rmse_MPa:.3f} MPa, R$^2$ = {cv.r2:.3f}")
        for s, b in zip(systems, bars):
            if s in by and not by[s].determined:
                b.set_hatch("//")
    ax.set_xticks(np.arange(len(systems)), systems, rotation=45, ha="right", fontsize=7)
    ax.set(ylabel="RMSE of the held-out system, MPa", title="leave-one-joint-system-out cross-validation")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def database_figures(table, out_dir, prefix: str = "database_", fits=None, cvs=None, criteria="all",
                     crossval_criteria=("eq13", "eq14"), starts: int = 8, steps: int = 1500, polish: int = 100,
                     grid_points: int = 40 ** 3, intact_fit=None) -> dict[str, Path]:
    """Write the database figures of ``table`` (a path or ``StrengthData``) into out_dir, each
    atomically, and return {name: path}. fits / cvs: results of ``database.fit_all`` /
    ``database.crossval`` to reuse (else computed with starts, steps, polish); intact_fit: a
    Modified Lade fit of the intact rows to reuse, None to fit one (with at least
    ``fit.min_tests`` intact rows), False for the intact points alone; grid_points = 0 leaves out the R^2 grids."""
    from criteria import data as cdata
    from criteria import database, fit as cfit, intact, rockmass

    data = cdata.load(table) if isinstance(table, (str, Path)) else table
    db = database.jointed(data)
    fits = fits if fits is not None else database.fit_all(data, criteria, starts=starts, steps=steps, polish=polish)
    if cvs is None:
        cvs = [database.crossval(data, c, starts=starts, steps=steps, polish=polish, drop_small=True)
               for c in crossval_criteria]
    out = Path(out_dir)
    paths = {}

    def put(name, fig):
        paths[name] = out / f"{prefix}{name}.png"
        save(fig, paths[name])

    put("predicted_vs_simulated", predicted_vs_simulated(fits, db))
    for name in ("eq13", "eq14"):
        c = rockmass.CRITERIA[name]
        if grid_points and name in fits and db.n >= cfit.min_tests(c.m):
            put(f"r2_grid_{name}", r2_slices(cfit.fit_grid(c, db, points=grid_points)))
    best = fits.get("eq13")
    put("strength_vs_sigma2_jointed", strength_vs_sigma2(db, best.gd if best is not None and best.gd else None))
    put("strength_ratio_vs_sigma2", strength_ratio_vs_sigma2(db))
    put("strength_ratio_vs_fracture_tensor", strength_ratio_vs_fracture_tensor(db))
    if cvs:
        put("crossval_rmse", crossval_errors(cvs))
    intact_rows = database.intact_tests(data) if data.system and not database.is_jointed(data).all() else None
    if intact_rows is not None:
        lade = None if intact_fit is False else intact_fit
        if intact_fit is None and intact_rows.n >= cfit.min_tests(intact.CRITERIA["lade"].m):
            lade = cfit.fit_gd(intact.CRITERIA["lade"], intact_rows, starts=starts, steps=steps, polish=polish)
        put("intact_strength_vs_sigma2", strength_vs_sigma2(intact_rows, lade, ncols=1))
    return paths
