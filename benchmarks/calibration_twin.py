"""Twin calibration on the 300-particle test cube, with bond breakage: UCS, E and nu made
by the model at known micro-parameters, recovered from the paper's by each method on one
budget of simulated tests (one uniaxial test per evaluation).

    python benchmarks/calibration_twin.py [--methods gd,nelder-mead,cmaes,bo] [--budget 30] [--tolerance 1]

The problem: ``calibration.twin_problem`` (benchmarks/calibration.py, whose
``--twin --sections methods --starts 3`` charts the methods on it, median of the starts).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import jaxdem  # noqa: E402,F401
from calibrate import api  # noqa: E402
from calibration import twin_problem  # noqa: E402  (benchmarks/calibration.py)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--methods", default="gd,nelder-mead,cmaes,bo")
    p.add_argument("--budget", type=int, default=30)
    p.add_argument("--tolerance", type=float, default=1.0, help="%% on every target")
    args = p.parse_args(argv)
    prob, mkw = twin_problem(args.tolerance)
    cube, kw = mkw["samples"][0], mkw["test_kw"]
    out = {"targets": {t.name: t.value for t in prob.targets}}
    for m in args.methods.split(","):
        t = time.perf_counter()
        c = api.calibrate(prob, m, samples=[cube], test_kw=kw, budget=args.budget, progress=True)
        worst = [max(abs(e) for e in (t_.error_pct(float(v)) for t_, v in zip(prob.targets, ev.properties)))
                 for ev in c.result.evaluations]
        out[m] = {"stopped": c.result.stopped, "simulated_tests": c.report["simulated_tests"],
                  "best_worst_error_pct": min(worst), "wall_s": time.perf_counter() - t,
                  "errors_pct": {n: v["error_pct"] for n, v in c.report["properties"].items()}}
        print(api.format_report(c.report), file=sys.stderr)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
