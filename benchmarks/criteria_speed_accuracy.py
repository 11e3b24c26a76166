"""Time to fit vs R^2 reached: gradient descent (steps, starts, polish) vs grid search (grid size),
on the same synthetic database; plus the failure cases of gradient descent.

    /tmp/venv/bin/python benchmarks/criteria_speed_accuracy.py [--repeats 3] [--out docs/figures]

Times are medians of ``repeats`` warm runs (compilation excluded and reported separately).
The data are SYNTHETIC (Eq. 13 with the paper's coefficients plus 2 % noise; see criteria.synthetic),
cut to the paper's 284 tests.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np

from criteria import fit, plots, rockmass, synthetic  # noqa: F401  (plots sets the Agg backend)
import matplotlib.pyplot as plt  # noqa: E402


def timed(f, repeats):
    t0 = time.perf_counter()
    r = f()
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = f()
        ts.append(time.perf_counter() - t0)
    return r, statistics.median(ts), first


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="docs/figures")
    a = ap.parse_args()
    full = synthetic.jointed_database(noise=0.02, seed=1)
    keep = np.sort(np.random.default_rng(0).choice(full.n, 284, replace=False))
    db = full.take(keep)
    c = rockmass.CRITERIA["eq13"]
    print(f"data: {db.n} synthetic tests (of {full.n}), eq13, machine: {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPU cores")

    rows = {"gd": [], "grid": []}
    for polish in (0, 100):
        for starts in (1, 4, 16):
            for steps in (50, 100, 200, 400, 800, 1500):
                r, t, first = timed(lambda: fit.fit_gd(c, db, starts=starts, steps=steps, polish=polish), a.repeats)
                rows["gd"].append(dict(starts=starts, steps=steps, polish=polish, seconds=t, first_call=first, r2=r.r2))
                print(f"gd   starts={starts:2d} steps={steps:4d} polish={polish:3d}: {t:7.3f} s "
                      f"(first call {first:5.2f} s)  R^2 = {r.r2:.7f}")
    for k in (10, 20, 40, 60, 100, 150):
        for refine in (0, 2):
            axes = fit.default_grid(c, db, k**3)
            r, t, first = timed(lambda: fit.fit_grid(c, db, axes, refine=refine), a.repeats)
            rows["grid"].append(dict(per_axis=k, points=k**3, refine=refine, seconds=t, first_call=first, r2=r.r2))
            print(f"grid {k:3d}^3 = {k**3:8d} refine={refine}: {t:7.3f} s (first call {first:5.2f} s)  R^2 = {r.r2:.7f}")

    # Failure cases of gradient descent.
    bad = [50.0, 3.0, 0.6]
    single = fit.fit_gd(c, db, starts=1, init=bad, steps=200, polish=0)
    multi = fit.fit_gd(c, db, starts=8, init=bad, steps=200, polish=0)
    fullgd = fit.fit_gd(c, db, starts=8, init=bad)
    print(f"bad start lambda=50 (Adam 200 steps, no polish): R^2 = {single.r2:.4f}, params {single.params}")
    print(f"  8 starts incl. it, same budget: R^2 = {multi.r2:.6f} (best start {multi.convergence.best_start})")
    print(f"  8 starts, Adam 1500 + L-BFGS: R^2 = {fullgd.r2:.7f}")
    rand = fit.fit_gd(c, db, starts=64, steps=200, polish=0, seed=5)
    best = max(r["r2"] for r in rows["gd"])
    ok = float(np.mean(rand.convergence.final_loss <= 1.001 * np.min(rand.convergence.final_loss)))
    print(f"64 random single starts (Adam 200, no polish): {100 * ok:.0f} % end within 0.1 % of the best loss")
    flat = db.take(np.asarray(db.sigma2) == 0)  # unconfined tests only: p and q unidentifiable
    fl = fit.fit_gd(c, flat, starts=8)
    print(f"flat directions: {flat.n} unconfined tests, condition number {fl.condition:.3g}, "
          f"standard errors {fl.stderr_params}, params {fl.params}")
    rows["failures"] = dict(bad_single_r2=single.r2, bad_multi_r2=multi.r2, bad_full_r2=fullgd.r2,
                            random_single_success=ok, flat_condition=fl.condition, best_r2=best)

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    ref = max(best, max(r["r2"] for r in rows["grid"]))
    for ax, gap in ((ax1, False), (ax2, True)):
        for polish, marker in ((0, "o"), (100, "s")):
            for starts, col in ((1, "C0"), (4, "C1"), (16, "C2")):
                pts = [r for r in rows["gd"] if r["starts"] == starts and r["polish"] == polish]
                y = [max(ref - r["r2"], 1e-12) if gap else r["r2"] for r in pts]
                ax.plot([r["seconds"] for r in pts], y, marker + ("-" if polish else "--"), color=col, ms=4,
                        label=f"gd, {starts} start{'s' if starts > 1 else ''}, Adam{' + L-BFGS' if polish else ''}")
        for refine, col in ((0, "k"), (2, "C3")):
            pts = [r for r in rows["grid"] if r["refine"] == refine]
            y = [max(ref - r["r2"], 1e-12) if gap else r["r2"] for r in pts]
            ax.plot([r["seconds"] for r in pts], y, "^-", color=col, ms=5,
                    label=f"grid k^3{' + 2 refinements' if refine else ''}")
            for r, yy in zip(pts, y):
                ax.annotate(str(r["per_axis"]), (r["seconds"], yy), fontsize=6, xytext=(2, 2), textcoords="offset points")
        ax.set_xscale("log")
        ax.set_xlabel("time to fit (s, warm, median of %d)" % a.repeats)
        if gap:
            ax.set_yscale("log")
            ax.set_ylabel("best R$^2$ - R$^2$ reached")
        else:
            ax.set_ylim(0.95, 1.0)
            ax.set_ylabel("adjusted R$^2$ reached")
    ax1.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Eq. 13 on {db.n} synthetic tests, {os.cpu_count()}-core CPU: gradient descent (steps 50-1500) "
                 "vs grid search (k per axis)", fontsize=10)
    fig.tight_layout()
    os.makedirs(a.out, exist_ok=True)
    plots.save(fig, os.path.join(a.out, "criteria_speed_accuracy.png"))
    print(json.dumps(rows["failures"]))


if __name__ == "__main__":
    main()
