"""What a campaign's tests cost: steps, wall time and time per step, from its result files.

    python benchmarks/campaign_timing.py [OUT] [--json FILE]      # OUT: data/database by default

Each result file records the test's steps and the wall time of the run that ended it
(``summary.wall_s``, compilation included; a test resumed from a checkpoint records only
the part after the resume, and the files do not say which were). Prints, over the tests
that ended done: the measured sum of their wall times; per kind (intact, jointed) the
median and range of steps, and of wall time and time per step over the tests "timed":
those whose time per step is at least half the median of all (the others are possibly
resumed, and left out of those times); the total estimated as the sum of steps x the
timed tests' median time per step; and the paper's 2 days a test, which was for its
103,663-particle model (a test here has the campaign's particles). Times are per Dask
worker (one thread of Dask's; XLA's own threads are not limited) beside whatever else ran.
"""
from __future__ import annotations

import argparse
import json
import statistics as st
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER_S_PER_TEST = 2 * 86400.0  # "each of the paper's tests took about 2 days"


def load(out: Path) -> list[dict]:
    files = sorted((out / "results").glob("*.json"))
    if not files:
        raise SystemExit(f"{out}: no results/*.json (give a campaign's --out folder)")
    return [json.loads(f.read_text()) for f in files]


def summarise(results: list[dict]) -> dict:
    done = [r for r in results if r["status"] == "done" and r.get("summary")]
    per_step = [r["summary"]["wall_s"] / r["summary"]["steps"] for r in done]
    whole = [r for r, q in zip(done, per_step) if q >= 0.5 * st.median(per_step)]
    median_step = st.median(r["summary"]["wall_s"] / r["summary"]["steps"] for r in whole)
    out = {"tests_ended": len(results), "done": len(done), "failed": sum(r["status"] == "failed" for r in results),
           "possibly_resumed": len(done) - len(whole), "wall_h_sum": sum(r["summary"]["wall_s"] for r in done) / 3600.0,
           "ms_per_step_median": 1e3 * median_step, "ms_per_step_range": [1e3 * min(per_step), 1e3 * max(per_step)],
           "kinds": {}}
    for name, pick in (("intact", lambda r: not r["spec"]["block"]), ("jointed", lambda r: bool(r["spec"]["block"]))):
        rs = [r for r in whole if pick(r)]
        steps = [r["summary"]["steps"] for r in done if pick(r)]
        if not rs:
            continue
        wall = [r["summary"]["wall_s"] for r in rs]
        out["kinds"][name] = {"tests": len(steps), "timed": len(rs), "steps_median": st.median(steps),
                              "steps_range": [min(steps), max(steps)],
                              "wall_s_median": st.median(wall), "wall_s_range": [min(wall), max(wall)],
                              "ms_per_step_median": 1e3 * st.median(r["summary"]["wall_s"] / r["summary"]["steps"] for r in rs)}
    total_steps = sum(r["summary"]["steps"] for r in done)
    out["total_steps"] = total_steps
    out["worker_hours_estimate"] = total_steps * median_step / 3600.0
    out["paper_days"] = len(done) * PAPER_S_PER_TEST / 86400.0
    out["speedup_per_test"] = PAPER_S_PER_TEST / st.median(r["summary"]["wall_s"] for r in whole)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", nargs="?", type=Path, default=ROOT / "data" / "database")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    s = summarise(load(a.out))
    print(f"{a.out}: {s['tests_ended']} tests ended, {s['done']} done, {s['failed']} failed; their recorded wall "
          f"times sum to {s['wall_h_sum']:.1f} worker-hours; {s['possibly_resumed']} done ones possibly resumed (time "
          f"per step under half the median: left out of the times below)")
    for name, k in s["kinds"].items():
        print(f"  {name:8s} {k['tests']:4d} tests: steps median {k['steps_median']:,.0f} ({k['steps_range'][0]:,}-"
              f"{k['steps_range'][1]:,}); {k['timed']} timed: wall median {k['wall_s_median']:.0f} s "
              f"({k['wall_s_range'][0]:.0f}-{k['wall_s_range'][1]:.0f}), {k['ms_per_step_median']:.2f} ms a step")
    print(f"  all: {s['ms_per_step_median']:.2f} ms a step (median of the timed; every test "
          f"{s['ms_per_step_range'][0]:.2f}-{s['ms_per_step_range'][1]:.2f}), {s['total_steps']:,} steps: about "
          f"{s['worker_hours_estimate']:.1f} worker-hours (steps x median time per step); the paper: 2 days a test at "
          f"103,663 particles, {s['paper_days']:.0f} days for as many tests; {s['speedup_per_test']:.0f} x less per "
          f"test at the median (at this campaign's particles)")
    if a.json:
        a.json.write_text(json.dumps(s, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
