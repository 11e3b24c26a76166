"""The built-in demo: the rock mass criteria fitted to the committed simulated database
(``data/database/database.csv``, docs/database.md) when it exists, else to a synthetic
database for the paper's 12 joint systems.

``main`` chooses and says which. ``run`` is the synthetic demo: everything there is made
from known criteria plus noise (see ``criteria.synthetic``), not a simulation or a lab
result. ``run_database`` fits a campaign table.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time

import numpy as np

from criteria import data as cdata
from criteria import database, directional, fit, intact, plots, rockmass, synthetic
from criteria.fracture_tensor import fracture_tensor
from criteria.joints import parse_system
from jaxdem.provenance import dumps, write_text_atomic

__all__ = ["main", "run", "run_database", "committed_table"]


def committed_table(path=None):
    """The committed database's path if it exists with at least one done jointed row, else None.
    Default: ``database.COMMITTED_TABLE`` (a finished campaign's table), else the table of the
    tests ended so far beside it (a campaign still running, ``--table-so-far``)."""
    if path is None:
        for p in (database.COMMITTED_TABLE, database.COMMITTED_TABLE.with_name(_table_so_far())):
            if (found := committed_table(p)) is not None:
                return found
        return None
    if not os.path.isfile(path):
        return None
    try:
        info = database.table_info(path)
    except ValueError:
        return None
    return str(path) if info.done_jointed > 0 else None


def _table_so_far() -> str:
    from jaxdem.campaign.table import TABLE_SO_FAR  # here: the campaign imports criteria
    return TABLE_SO_FAR


def is_partial(table) -> bool:
    """Whether ``table`` is a running campaign's table of the tests ended so far."""
    return os.path.basename(str(table)) == _table_so_far()


def main(out_dir: str = "results/criteria_demo", table: str | None = None, noise: float = 0.02, seed: int = 0,
         log=print) -> dict:
    """The demo on ``table`` (default: the committed database when it has done jointed rows);
    "synthetic", or no committed database, runs the synthetic demo (``run``). Says which."""
    if table == "synthetic":
        log("criteria demo: the synthetic database (asked for with --table synthetic)")
        return run(out_dir, noise=noise, seed=seed, log=log)
    if table is None:
        table = committed_table()
        if table is None:
            log(f"criteria demo: no committed database with done jointed tests at {database.COMMITTED_TABLE} "
                f"(nor a table of the tests ended so far beside it): "
                f"the demo falls back to a SYNTHETIC database")
            return run(out_dir, noise=noise, seed=seed, log=log)
    return run_database(table, out_dir, seed=seed, log=log)


def run_database(table, out_dir: str = "results/criteria_demo", criteria=("eq13", "eq14"), seed: int = 0,
                 log=print) -> dict:
    """Fit ``criteria`` (default Eqs. 13 and 14; ``python -m criteria fit TABLE --criterion all`` fits
    every one) to a campaign table, cross-validate Eq. 13 by joint system, write summary.json and
    the figures (without the R^2 grids and the intact fit: ``python -m criteria figures``) into
    out_dir, and return the summary."""
    t0 = time.perf_counter()
    info = database.table_info(table)
    data = cdata.load(table)
    partial = is_partial(table)
    log(f"criteria demo -- SIMULATED DATABASE{', PARTIAL (the tests a running campaign has ended so far)' if partial else ''}"
        f" {info.line()}")
    fits = database.fit_all(data, criteria, seed=seed)
    for f in fits.values():
        log("  " + f.line())
    cv = database.crossval(data, "eq13", seed=seed, drop_small=True) if len(info.systems) > 1 else None
    for line in cv.lines() if cv is not None else ["cross-validation: needs 2 or more joint systems"]:
        log("  " + line)
    # The R^2 grids and the intact fit cost compilations: `python -m criteria figures` draws them.
    paths = plots.database_figures(data, out_dir, prefix="", fits=fits, cvs=[cv] if cv is not None else [],
                                   grid_points=0, intact_fit=False)
    summary = {"table": dataclasses.asdict(info), "partial": partial, "fits": {k: v.to_json() for k, v in fits.items()},
               "crossval": None if cv is None else cv.to_json(), "figures": [str(p) for p in paths.values()],
               "seconds": time.perf_counter() - t0}
    write_text_atomic(os.path.join(out_dir, "summary.json"), dumps(summary, indent=2) + "\n")
    log(f"  wrote {out_dir}/ (summary.json, figures) in {summary['seconds']:.1f} s; every criterion: "
        f"python -m criteria fit {table} --criterion all; every figure: python -m criteria figures {table} --out DIR")
    return summary


def run(out_dir: str = "results/criteria_demo", noise: float = 0.02, seed: int = 0, grid_points: int = 1_000_000,
        log=print) -> dict:
    """Make the synthetic database, fit Eqs. 13 and 14 by gradient descent and grid search, write the
    CSV files, summary.json and plots into out_dir, and return the summary."""
    t0 = time.perf_counter()
    os.makedirs(out_dir, exist_ok=True)
    sc = synthetic.PAPER_SIGMA_C
    # 1. Intact tests (truth: Modified Lade with the paper's c = 2.0 MPa, phi = 22 deg), fitted.
    intact_db = synthetic.intact_database(noise=noise, seed=seed)
    lade = fit.fit_gd(intact.CRITERIA["lade"], intact_db)

    # 2. Jointed blocks: Eq. 13 with the paper's lambda, p, q and the fitted intact criterion as sigma_I.
    db = synthetic.jointed_database(noise=noise, seed=seed + 1,
                                    intact_fn=lambda s2, s3: intact.sigma_I("lade", lade.theta, s2, s3))
    cdata.save(intact_db, os.path.join(out_dir, "intact_synthetic.csv"))
    cdata.save(db, os.path.join(out_dir, "jointed_synthetic.csv"))

    # 3. Fit Eqs. 13 and 14 both ways; confirm gradient descent by a local grid.
    results = {}
    for name in ("eq13", "eq14"):
        c = rockmass.CRITERIA[name]
        gd = fit.fit_gd(c, db, seed=seed)
        grid = fit.fit_grid(c, db, points=grid_points, refine=1)
        conf = fit.confirm_by_grid(gd, db, points=20)
        results[name] = {"gd": gd, "grid": grid, "confirm": conf}
        plots.save(plots.predicted_vs_observed(gd, db), os.path.join(out_dir, f"predicted_vs_measured_{name}.png"))
        plots.save(plots.r2_slices(grid), os.path.join(out_dir, f"r2_grid_{name}.png"))
    plots.save(plots.strength_vs_sigma2(db, results["eq13"]["gd"]), os.path.join(out_dir, "strength_vs_sigma2_eq13.png"))
    plots.save(plots.strength_vs_sigma2(intact_db, lade, ncols=1), os.path.join(out_dir, "intact_lade.png"))

    # 4. Directional strength of one system at sigma_2 = 0.4 sigma_c, sigma_3 = 0.2 sigma_c.
    label = "030/45+075/45"
    F = fracture_tensor(parse_system(label, 0.042, 3), np.zeros(3), np.full(3, 0.16))
    s2, s3 = 0.4 * sc, 0.2 * sc
    sI = float(intact.sigma_I("lade", lade.theta, s2, s3))
    theta13 = results["eq13"]["gd"].theta
    trend, plunge, smap = directional.strength_map(F, rockmass.CRITERIA["eq13"], theta13, s2, s3, sc, sI)
    weak = directional.weakest_direction(F, rockmass.CRITERIA["eq13"], theta13, s2, s3, sc, sI)
    plots.save(plots.stereonet(trend, plunge, smap, weak, title=f"{label}: Eq. 13, $\\sigma_2$ = {s2/1e6:.2f}, "
                               f"$\\sigma_3$ = {s3/1e6:.2f} MPa"), os.path.join(out_dir, "directional_strength.png"))

    summary = {
        "note": "SYNTHETIC DATA: strengths made from Eq. 13 (lambda=0.675, p=3.16, q=0.6) and Modified Lade "
                f"(c=2.0 MPa, phi=22 deg) plus {100 * noise:g} % Gaussian noise; not simulation or lab results.",
        "n_jointed": db.n, "n_intact": intact_db.n, "sigma_c_MPa": sc / 1e6,
        "intact": lade.to_json(),
        "fits": {k: {"gd": v["gd"].to_json(), "grid": v["grid"].to_json(),
                     "confirm_grid": v["confirm"].to_json(), "difference_grid_minus_gd": fit.compare(v["gd"], v["grid"])}
                 for k, v in results.items()},
        "truth": {"eq13": dict(zip(("lambda", "p", "q"), synthetic.PAPER_EQ13)), "lade": {"S0_MPa": 2.0, "phi_deg": 22.0}},
        "directional": {"system": label, "sigma2_MPa": s2 / 1e6, "sigma3_MPa": s3 / 1e6, "sigma_I_MPa": sI / 1e6,
                        "lab_frame_strength_MPa": float(directional.strength(F, rockmass.CRITERIA["eq13"], theta13, s2,
                                                        s3, sc, sI, 0.0, math.pi / 2, math.pi / 2)) / 1e6,
                        "weakest_MPa": weak.sigma_J / 1e6, "weakest_trend_deg": math.degrees(weak.trend),
                        "weakest_plunge_deg": math.degrees(weak.plunge)},
        "seconds": time.perf_counter() - t0,
    }
    write_text_atomic(os.path.join(out_dir, "summary.json"), dumps(summary, indent=2) + "\n")

    log("criteria demo -- SYNTHETIC DATA (made from known criteria plus noise; not simulation or lab results)")
    log(f"  intact: {intact_db.n} tests, Modified Lade fitted by gradient descent: "
        f"c = {lade.params['S0_MPa']:.3f} MPa, phi = {lade.params['phi_deg']:.2f} deg (truth 2.0, 22), R^2 = {lade.r2:.4f}")
    log(f"  jointed: {db.n} tests on the paper's 12 joint systems (160 mm cubes, 3 joints 42 mm apart per set)")
    for name, v in results.items():
        for method in ("gd", "grid"):
            r = v[method]
            ps = ", ".join(f"{k} = {x:.4g} +/- {s:.2g}" for (k, x), s in zip(r.params.items(), r.stderr_params.values()))
            log(f"  {name} {method:4s}: {ps}; R^2 = {r.r2:.5f}, RMSE = {r.rmse_MPa:.3f} MPa, {r.seconds:.2f} s")
        log(f"  {name} grid - gd: R^2 {fit.compare(v['gd'], v['grid'])['r2']:+.2e}")
    log("  truth (Eq. 13): lambda = 0.675, p = 3.16, q = 0.6")
    d = summary["directional"]
    log(f"  {label} at sigma_2 = {d['sigma2_MPa']:.2f}, sigma_3 = {d['sigma3_MPa']:.2f} MPa: lab-frame strength "
        f"{d['lab_frame_strength_MPa']:.2f} MPa, weakest {d['weakest_MPa']:.2f} MPa with sigma_1 at trend "
        f"{d['weakest_trend_deg']:.0f} deg, plunge {d['weakest_plunge_deg']:.0f} deg")
    log(f"  wrote {out_dir}/ (CSV, summary.json, plots) in {summary['seconds']:.1f} s")
    return summary
