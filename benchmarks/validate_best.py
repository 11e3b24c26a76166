"""Check the best evaluation of a calibration history on unseen sample seeds (what
``python -m calibrate run --validate-seeds`` does at the end of a run), for a run that was
stopped before its end. Each sample's measurement is stored in --measurements as it
finishes, so an interrupted check resumes where it stopped. --params writes that
evaluation as a parameter file with the header ``python -m calibrate run`` writes (its
properties on the calibration's seeds, the unseen seeds, all seeds together).

    python benchmarks/validate_best.py HISTORY.h5 TARGETS.toml --particles N --seeds 2 3 4 \
        [--measurements benchmarks/results/measurements] [--out validation.json] [--params params.toml]
"""
from __future__ import annotations

import argparse
import json
import sys

import h5py
import numpy as np

from calibrate import api
from jaxdem.params import dump_toml
from jaxdem.provenance import dumps, write_text_atomic


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("history")
    ap.add_argument("targets")
    ap.add_argument("--particles", type=int, required=True)
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--measurements", default="benchmarks/results/measurements")
    ap.add_argument("--out")
    ap.add_argument("--params", help="write the evaluation's micro-parameters here, with the calibration header")
    a = ap.parse_args(argv)
    try:
        with h5py.File(a.history, "r") as f:
            rec = json.loads(f.attrs["problem"])
    except (OSError, KeyError, ValueError) as e:
        print(f"validate_best: error: {a.history}: {e}", file=sys.stderr)
        return 2
    try:
        prob = api.load_problem(a.targets)
    except (OSError, ValueError) as e:
        print(f"validate_best: error: {a.targets}: {e}", file=sys.stderr)
        return 2
    mine = api.problem_record(prob, {}, "", 0)
    if any(mine[k] != rec.get(k) for k in ("targets", "space", "start")):
        print(f"validate_best: error: {a.targets}: its targets, free parameters, bounds or start are not those "
              f"of the run in {a.history}", file=sys.stderr)
        return 2
    m = rec.get("measure", {})
    if a.particles != m.get("particles") or m.get("test_kw"):
        print(f"validate_best: error: --particles {a.particles}: the run in {a.history} measured "
              f"{m.get('particles')} particles with test options {m.get('test_kw') or 'none'} "
              "(the unseen seeds must be measured the same way; test options are not supported here)",
              file=sys.stderr)
        return 2
    try:
        evs = api.warm_start_evaluations(a.history, rec, prob.space)
    except (OSError, KeyError, ValueError) as e:
        print(f"validate_best: error: {a.history}: {e}", file=sys.stderr)
        return 2
    best = min(evs, key=lambda e: e.cost)
    k = [e is best for e in evs].index(True) + 1
    print(f"evaluation {k} of {len(evs)}: " + ", ".join(
        f"{t.name} {100 * r:+.1f} %" for t, r in zip(prob.targets, best.residuals)), file=sys.stderr, flush=True)
    v = api.validate(prob, prob.space.params(best.u), a.particles, tuple(a.seeds), None, None,
                     rec["measure"].get("tensile", "centre"), None, None, a.measurements)
    v["evaluation"] = k
    text = dumps(v, indent=1) + "\n"
    if a.out:
        write_text_atomic(a.out, text)
    if a.params:
        props = api.evaluation_properties(prob, best)
        last = evs[-1]
        report = {"method": rec["method"], "evaluations": len(evs), "simulated_tests": last.simulated_tests,
                  "wall_s": last.elapsed_s, "met": all(p["met"] for p in props.values()), "properties": props,
                  "stopped": f"its history ends after evaluation {len(evs)}; this file is its best, evaluation {k}",
                  "validation": v}
        api.add_all_seeds(prob, report, rec["measure"]["seeds"])
        write_text_atomic(a.params, f"# {a.history}\n" + api.params_header(report, rec["measure"])
                          + dump_toml(prob.space.params(best.u)))
        print(f"validate_best: {a.params}", file=sys.stderr)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
