"""Matplotlib figures: predicted vs measured strength (paper Figs. 17/19), R^2 over the grid in
slices (Figs. 16/18), strength against sigma_2 for each sigma_3 (Figs. 12-15, 20) and a
lower-hemisphere equal-area map of directional strength. Each takes an optional Axes/Figure."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from criteria.fit import FitResult  # noqa: E402
from jaxdem.provenance import atomic_path  # noqa: E402

__all__ = ["predicted_vs_observed", "r2_slices", "strength_vs_sigma2", "stereonet", "save"]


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
