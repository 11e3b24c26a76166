"""Calibration benchmark: the derivatives the calibration uses against the slopes of the
macro properties, and the methods against each other on one budget.

    python benchmarks/calibration.py --sections derivatives --particles 2000 --seeds 0 1 2
    python benchmarks/calibration.py --sections methods --particles 2000 --budget 100 --starts 3
    python benchmarks/calibration.py --quick           # 300-particle test cube, elastic E and nu only
    python benchmarks/calibration.py --twin --sections methods --budget 30 --starts 3   # with bond breakage

* ``derivatives``: at the start point, for every free parameter (coordinate axis of u)
  and every exact direction, the slope of each targeted property over central changes of
  1, 2 and 5 % (mean over the seeds), beside the derivative the calibration uses (exact
  where a direction is exact, else the seed-mean forward difference over 3 %). Chart:
  docs/figures/calibration_derivatives.png.
* ``methods``: gd, adam, nelder-mead, cmaes, bo from ``--starts`` starting points (the
  default start, then points 20 % off it in every log coordinate, fixed by start index),
  each with the same budget of simulated tests; the worst |error| over the targets
  against the number of simulated tests and the wall time, median over the starts.
  Chart: docs/figures/calibration_methods.png.

Targets: ``--targets FILE`` (a calibration TOML), default the six intact lab means.
Runs at 2,000 particles take hours on a 2-core machine; run them in the background.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jaxdem  # noqa: E402,F401  (float64)
from calibrate import api  # noqa: E402
from calibrate.jacobian import SecantJacobian  # noqa: E402
from calibrate.objective import LabMeasure, Objective  # noqa: E402
from calibrate.space import Space  # noqa: E402
from calibrate.targets import target  # noqa: E402
from jaxdem.params import MicroParams  # noqa: E402

FIG = Path(__file__).resolve().parents[1] / "docs" / "figures"


def quick_problem():
    from jaxdem.io import load_sample
    cube = load_sample(Path(__file__).resolve().parents[1] / "tests" / "data" / "cube_N300_seed0.h5")
    start = MicroParams(bond_strength_mean=1e9, bond_strength_std=0.0)
    prob = api.Problem((target("E_GPa", 0.85), target("nu", 0.25)), Space(("Ebar_c", "k_ratio_bar"), start))
    kw = dict(dt=4e-6, strain_rate=1.0, strain_limit=0.002, record_every=20)
    return prob, dict(samples=[cube], test_kw=kw, seeds=(0,))


def twin_problem(tolerance_pct=1.0):
    """The twin with bond breakage on the 300-particle test cube: UCS, E and nu made by the
    model at known micro-parameters (E_c = Ebar_c = 1.6 GPa, k_r = kbar_r = 3.0, bond
    strength 5.5 +- 1.375 MPa, the paper's spread ratio; density follows the moduli),
    calibrated from the paper's values (about 20 % off in every property); free: Ebar_c,
    kbar_r, strength mean and spread (four parameters for three properties: not unique,
    the properties are what is compared). Uniaxial to 0.9 x peak, dt = 4e-6 s, 1 /s."""
    import dataclasses
    from jaxdem.io import load_sample
    cube = load_sample(Path(__file__).resolve().parents[1] / "tests" / "data" / "cube_N300_seed0.h5")
    kw = dict(dt=4e-6, strain_rate=1.0, drop_to=0.9, record_every=20)
    start = MicroParams()
    true = dataclasses.replace(start, E_c=1.6e9, Ebar_c=1.6e9, k_ratio=3.0, k_ratio_bar=3.0,
                               density=start.density * 1.6 / 1.25, bond_strength_mean=5.5e6,
                               bond_strength_std=1.1e6 * 5.5 / 4.4)
    names = ("UCS_MPa", "E_GPa", "nu")
    tp = LabMeasure(names, samples=[cube], test_kw=kw)(true, 0).properties
    prob = api.Problem(tuple(target(n, tp[n], tolerance_pct=tolerance_pct) for n in names),
                       Space(("Ebar_c", "k_ratio_bar", "bond_strength_mean", "bond_strength_std"), start))
    return prob, dict(samples=[cube], test_kw=kw, seeds=(0,))


def derivatives(prob, mkw, steps=(0.01, 0.02, 0.05)) -> dict:
    measure = LabMeasure([t.name for t in prob.targets], mkw.get("particles", 2000), mkw["seeds"],
                         mkw.get("samples"), mkw.get("test_kw"))
    obj = Objective(prob.targets, prob.space, measure, len(measure.seeds))
    ev = obj(prob.space.u0())
    jac = SecantJacobian(obj, 0.03)
    jac.estimate(ev)
    used = jac.JB  # residual derivative along each basis direction
    scale = np.array([abs(t.value) / t.weight for t in prob.targets])
    rows = []
    for k, label in enumerate(jac.labels):
        d = jac.D[:, k]
        for h in steps:
            plus, minus = obj(ev.u + h * d, "check"), obj(ev.u - h * d, "check")
            slope = (plus.properties - minus.properties) / (2 * h)
            for i, t in enumerate(prob.targets):
                rows.append({"direction": label, "property": t.name, "step": h, "value": float(ev.properties[i]),
                             "slope": float(slope[i]),
                             "used": float(used[i, k] * scale[i]), "exact": bool(jac.exact[i, k]),
                             "per_seed_slope": ((plus.per_seed[i] - minus.per_seed[i]) / (2 * h)).tolist()})
    return {"rows": rows, "at": ev.values_SI.tolist(), "names": list(prob.space.names),
            "simulated_tests": obj.simulated_tests}


def chart_derivatives(res, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 5))
    for h, marker in zip(sorted({r["step"] for r in res["rows"]}), "os^"):
        rs = [r for r in res["rows"] if r["step"] == h]
        ax.scatter([r["slope"] / abs(r["value"]) for r in rs], [r["used"] / abs(r["value"]) for r in rs],
                   marker=marker, label=f"slope over +-{h:.0%}",
                   c=["C3" if r["exact"] else "C0" for r in rs])
    lim = max(1e-9, max(abs(v) / abs(r["value"]) for r in res["rows"] for v in (r["slope"], r["used"])))
    ax.plot([-lim, lim], [-lim, lim], "k:", lw=1)
    ax.set_xlabel("d ln y / d u: slope of the seed-mean property y (central difference)")
    ax.set_ylabel("d ln y / d u used by the calibration (red: exact direction)")
    ax.set_title(f"{res.get('label', '')}", fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def methods(prob, mkw, budget, starts, names) -> dict:
    # One run first, untimed, so that compilation is in no method's wall time.
    LabMeasure([t.name for t in prob.targets], mkw.get("particles", 2000), mkw["seeds"][:1],
               mkw["samples"][:1] if mkw.get("samples") else None,
               mkw.get("test_kw"))(prob.space.params(prob.space.u0()), 0)
    out = {}
    for m in names:
        runs = []
        for s in range(starts):
            rng = np.random.default_rng(100 + s)
            u0 = prob.space.u0()
            if s:
                u0 = prob.space.clip(u0 + np.where(prob.space.log, 0.2 * rng.choice([-1, 1], len(u0)), 0.0))
            space = Space(prob.space.names, prob.space.params(u0), {n: prob.space.bounds[n] for n in prob.space.names},
                          prob.space.ties, prob.space.scale_density)
            t = time.perf_counter()
            cal = api.calibrate(api.Problem(prob.targets, space), m, budget=budget, seed=s, **mkw)
            errs = [max(abs(e) for e in _errors(prob, ev)) for ev in cal.result.evaluations]
            runs.append({"tests": [ev.simulated_tests for ev in cal.result.evaluations],
                         "elapsed_s": [ev.elapsed_s for ev in cal.result.evaluations],
                         "worst_error_pct": errs, "best_worst_error_pct": float(np.min(errs)),
                         "stopped": cal.result.stopped, "wall_s": time.perf_counter() - t})
            print(f"{m} start {s}: {cal.result.stopped}, best worst error {np.min(errs):.2f} % after "
                  f"{cal.report['simulated_tests']} tests", file=sys.stderr, flush=True)
        out[m] = runs
    return out


def _errors(prob, ev):
    return [t.error_pct(float(v)) if np.isfinite(v) else 1e3 for t, v in zip(prob.targets, ev.properties)]


def chart_methods(res, path, label=""):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for m, runs in res.items():
        n = max(r["tests"][-1] for r in runs)
        grid = np.arange(1, n + 1)
        best = [np.minimum.accumulate(r["worst_error_pct"]) for r in runs]
        on_tests = np.median([np.interp(grid, r["tests"], b, right=b[-1]) for r, b in zip(runs, best)], axis=0)
        axes[0].semilogy(grid, on_tests, label=m)
        tmax = max(r["elapsed_s"][-1] for r in runs)
        tg = np.linspace(0, tmax, 200)
        on_time = np.median([np.interp(tg, r["elapsed_s"], b, left=b[0], right=b[-1]) for r, b in zip(runs, best)],
                            axis=0)
        axes[1].semilogy(tg, on_time, label=m)
    for ax, x in zip(axes, ("simulated tests", "wall time, s")):
        ax.set_xlabel(x)
        ax.set_ylabel("worst |error| of the targets, %")
        ax.axhline(3, color="k", ls=":", lw=1)
        ax.legend()
    fig.suptitle(label + " (best so far, median of the starts)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sections", default="derivatives,methods")
    p.add_argument("--targets", default=None)
    p.add_argument("--particles", type=int, default=2000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--budget", type=int, default=100)
    p.add_argument("--starts", type=int, default=3)
    p.add_argument("--methods", default="gd,nelder-mead,cmaes,bo")
    p.add_argument("--quick", action="store_true", help="300-particle test cube, elastic E and nu (minutes)")
    p.add_argument("--twin", action="store_true", help="300-particle test cube, UCS, E, nu with bond breakage")
    p.add_argument("--json", default=None, help="write the results here")
    args = p.parse_args(argv)
    if args.quick:
        prob, mkw = quick_problem()
    elif args.twin:
        prob, mkw = twin_problem()
    else:
        prob = api.load_problem(args.targets)
        mkw = dict(particles=args.particles, seeds=tuple(args.seeds))
    small = args.quick or args.twin
    res = {"particles": 300 if small else args.particles, "seeds": list(mkw["seeds"])}
    suffix = "_twin" if args.twin else ""
    t0 = time.perf_counter()
    if "derivatives" in args.sections:
        res["derivatives"] = derivatives(prob, mkw)
        res["derivatives"]["label"] = (f"{res['particles']} particles, seeds {res['seeds']}, "
                                       f"targets {', '.join(t.name for t in prob.targets)}")
        FIG.mkdir(parents=True, exist_ok=True)
        chart_derivatives(res["derivatives"], FIG / "calibration_derivatives.png")
    if "methods" in args.sections:
        res["methods"] = methods(prob, mkw, args.budget, args.starts, args.methods.split(","))
        chart_methods(res["methods"], FIG / f"calibration_methods{suffix}.png",
                      f"{res['particles']} particles, seeds {res['seeds']}, budget {args.budget} tests, "
                      f"{args.starts} starts, targets {', '.join(t.name for t in prob.targets)}")
    res["wall_s"] = time.perf_counter() - t0
    text = json.dumps(res, indent=1)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text)
    print(text if not args.json else f"-> {args.json}")


if __name__ == "__main__":
    main()
