"""The database's jointed strengths against slip on the joints (Jaeger's plane of weakness).

    python benchmarks/joint_slip.py [TABLE] [--mu MU] [--json OUT] [--figure PNG] [--fit eq13,eq14]

For each jointed row that is a strength, the sigma_1 at which the first joint set would start
to slide without cohesion along that test's path (``criteria.sliding``), with the joint's
friction coefficient (default: the table's parameter file's ``joint_friction``, the smooth
joint's mu_J; 0.5 without one). Rows fall in three groups: **free slide** (a set slides under the confinement
alone or as soon as loaded: uniaxial and biaxial tests at sigma_3 = 0 on steep sets), **slip
first** (the slip sigma_1 is below the intact block's sigma_I), **no slip** (every set holds
up to sigma_I). Prints S_r = sigma_J / sigma_I per group, the measured strength over the slip
sigma_1, and R^2 of min(sigma_I, slip sigma_1) as a prediction with no fitted coefficient;
the figure plots measured against that prediction (docs/figures/database_partial_joint_slip.png
from the table so far; database_joint_slip.png from the ended database).
``--fit``: those criteria fitted (``criteria.database.fit_all``) to every jointed strength
and again without the free slides, to show how much those few rows weigh on the fits.
Default TABLE: data/database/database.csv, else the campaign's table so far.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from criteria import data as cdata, database, sliding  # noqa: E402

GROUPS = ("free slide", "slip first", "no slip")


def default_table() -> Path:
    t = database.COMMITTED_TABLE
    return t if t.exists() else t.with_name("database_so_far.csv")


def classify(d: cdata.StrengthData, mu: float):
    """(slip sigma_1 in Pa, group index) per row of the jointed strengths ``d``."""
    s1, s2, s3, sI = (np.asarray(x, float) for x in (d.sigma1, d.sigma2, d.sigma3, d.sigma_I))
    biaxial = s1 == s2
    slip = np.array([float(sliding.system_slip_sigma1(sys_, 0.0 if b else b2, b3, mu, b))
                     for sys_, b2, b3, b in zip(d.system, s2, s3, biaxial)])
    start = np.where(biaxial, s3, s2)
    group = np.where(slip <= start, 0, np.where(slip < sI, 1, 2))
    return slip, group


def r2(obs, pred) -> float:
    return float(1.0 - np.sum((obs - pred) ** 2) / np.sum((obs - obs.mean()) ** 2))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("table", nargs="?", type=Path, default=None)
    ap.add_argument("--mu", type=float, default=None, help="joint friction coefficient (default: the table's params)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--fit", default=None, metavar="CRITERIA",
                    help="comma-separated criteria fitted with and without the free slides (e.g. eq13,eq14)")
    a = ap.parse_args(argv)
    table = a.table or default_table()
    info = database.table_info(table)
    mu = a.mu if a.mu is not None else info.joint_friction()
    mu = 0.5 if mu is None else mu
    d = database.jointed(cdata.load(table))
    slip, group = classify(d, mu)
    s1, sI = np.asarray(d.sigma1) / 1e6, np.asarray(d.sigma_I) / 1e6
    pred = np.minimum(sI, slip / 1e6)
    out = {"table": str(table), "mu": mu, "rows": int(d.n), "groups": {}}
    print(f"{table}: {d.n} jointed strengths, joint friction mu = {mu:g} (friction angle {np.degrees(np.arctan(mu)):.1f} deg)")
    for g, name in enumerate(GROUPS):
        m = group == g
        sr = s1[m] / sI[m]
        entry = {"n": int(m.sum()), "systems": sorted(set(np.array(d.system)[m].tolist()))}
        if m.any():
            entry["S_r"] = dict(zip(("min", "median", "max"), np.round(np.percentile(sr, [0, 50, 100]), 3).tolist()))
            line = f"  {name:10s} {m.sum():3d} rows: S_r {sr.min():.3f}-{sr.max():.3f} (median {np.median(sr):.3f})"
            if g == 1:
                ratio = s1[m] / (slip[m] / 1e6)
                entry["sigma_J_over_slip"] = dict(zip(("min", "median", "max"),
                                                      np.round(np.percentile(ratio, [0, 50, 100]), 3).tolist()))
                line += f"; sigma_J / slip sigma_1 {ratio.min():.2f}-{ratio.max():.2f} (median {np.median(ratio):.2f})"
            if g == 0:
                entry["sigma_J_MPa"] = dict(zip(("min", "median", "max"),
                                                np.round(np.percentile(s1[m], [0, 50, 100]), 3).tolist()))
                line += f"; sigma_J {s1[m].min():.2f}-{s1[m].max():.2f} MPa"
            print(line)
        out["groups"][name] = entry
    out["r2_min_sigmaI_slip"] = r2(s1, pred)
    out["r2_sigmaI"] = r2(s1, sI)
    out["rmse_MPa_min_sigmaI_slip"] = float(np.sqrt(np.mean((s1 - pred) ** 2)))
    print(f"  sigma_J predicted by min(sigma_I, slip sigma_1), no fitted coefficient: R^2 = {out['r2_min_sigmaI_slip']:.3f}, "
          f"RMSE = {out['rmse_MPa_min_sigmaI_slip']:.3f} MPa (by sigma_I alone: R^2 = {out['r2_sigmaI']:.3f})")
    if a.fit:
        names = database.resolve_criteria(a.fit.split(","))
        out["fits"] = {}
        for label, rows in (("all", d), ("without free slides", d.take(group != 0))):
            fits = database.fit_all(rows, names)
            out["fits"][label] = {k: f.to_json() for k, f in fits.items()}
            print(f"  fitted to {label} ({rows.n} rows):")
            for f in fits.values():
                print(f"    {f.line()}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1) + "\n")
    if a.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5.2, 4.6))
        for g, (name, c) in enumerate(zip(GROUPS, ("C3", "C1", "C0"))):
            m = group == g
            ax.scatter(pred[m], s1[m], s=14, c=c, label=f"{name} ({m.sum()})")
        top = max(s1.max(), pred.max()) * 1.05
        ax.plot([0, top], [0, top], "k:", lw=0.8)
        ax.set_xlabel("min(sigma_I, slip sigma_1) (MPa)")
        ax.set_ylabel("sigma_J, simulated (MPa)")
        ax.set_title(f"Jointed strengths against slip on the joints (mu = {mu:g})", fontsize=9)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(a.figure, dpi=120)
        print(f"figure: {a.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
