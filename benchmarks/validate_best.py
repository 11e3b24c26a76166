"""Check the best evaluation of a calibration history on unseen sample seeds (what
``python -m calibrate run --validate-seeds`` does at the end of a run), for a run that was
stopped before its end. Each sample's measurement is stored in --measurements as it
finishes, so an interrupted check resumes where it stopped.

    python benchmarks/validate_best.py HISTORY.h5 TARGETS.toml --particles N --seeds 2 3 4 \
        [--measurements benchmarks/results/measurements] [--out validation.json]
"""
from __future__ import annotations

import argparse
import json
import sys

import h5py
import numpy as np

from calibrate import api
from jaxdem.provenance import dumps, write_text_atomic


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("history")
    ap.add_argument("targets")
    ap.add_argument("--particles", type=int, required=True)
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--measurements", default="benchmarks/results/measurements")
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    try:
        with h5py.File(a.history, "r") as f:
            rec = json.loads(f.attrs["problem"])
        prob = api.load_problem(a.targets)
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
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
