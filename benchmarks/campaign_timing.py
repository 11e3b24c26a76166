"""What a campaign's tests cost: steps, wall time and time per step, from its result files.

    python benchmarks/campaign_timing.py [OUT] [--json FILE]      # OUT: data/database by default

Each result file records the test's steps and the wall time of the run that ended it
(``summary.wall_s``, compilation included; a test resumed from a checkpoint records only
the part after the resume, so its time per step looks short). Prints, over the tests that
ended done: the median and range of steps and wall time per test, per kind (intact,
jointed); the time per step on one core (a worker is one thread); the tests whose time per
step is under half the median, taken as resumed and left out of the per-test times; the
total as sum of steps x median time per step (core-hours), and the same against the
paper's 2 days a test.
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
    median_step = st.median(per_step)
    whole = [r for r, q in zip(done, per_step) if q >= 0.5 * median_step]
    out = {"tests_ended": len(results), "done": len(done), "failed": sum(r["status"] == "failed" for r in results),
           "resumed_or_short": len(done) - len(whole), "ms_per_step_median": 1e3 * median_step,
           "ms_per_step_range": [1e3 * min(per_step), 1e3 * max(per_step)], "kinds": {}}
    for name, pick in (("intact", lambda r: not r["spec"]["block"]), ("jointed", lambda r: bool(r["spec"]["block"]))):
        rs = [r for r in whole if pick(r)]
        steps = [r["summary"]["steps"] for r in done if pick(r)]
        if not rs:
            continue
        wall = [r["summary"]["wall_s"] for r in rs]
        out["kinds"][name] = {"tests": len(steps), "steps_median": st.median(steps), "steps_range": [min(steps), max(steps)],
                              "wall_s_median": st.median(wall), "wall_s_range": [min(wall), max(wall)],
                              "ms_per_step_median": 1e3 * st.median(r["summary"]["wall_s"] / r["summary"]["steps"] for r in rs)}
    total_steps = sum(r["summary"]["steps"] for r in done)
    out["total_steps"] = total_steps
    out["core_hours"] = total_steps * median_step / 3600.0
    out["paper_days"] = len(done) * PAPER_S_PER_TEST / 86400.0
    out["speedup_per_test"] = PAPER_S_PER_TEST / st.median(r["summary"]["wall_s"] for r in whole)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", nargs="?", type=Path, default=ROOT / "data" / "database")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    s = summarise(load(a.out))
    print(f"{a.out}: {s['tests_ended']} tests ended, {s['done']} done, {s['failed']} failed; "
          f"{s['resumed_or_short']} done ones resumed (time per step under half the median: left out of the times)")
    for name, k in s["kinds"].items():
        print(f"  {name:8s} {k['tests']:4d} tests: steps median {k['steps_median']:,.0f} ({k['steps_range'][0]:,}-"
              f"{k['steps_range'][1]:,}); wall median {k['wall_s_median']:.0f} s ({k['wall_s_range'][0]:.0f}-"
              f"{k['wall_s_range'][1]:.0f}); {k['ms_per_step_median']:.2f} ms a step on one core")
    print(f"  all: {s['ms_per_step_median']:.2f} ms a step (median; {s['ms_per_step_range'][0]:.2f}-"
          f"{s['ms_per_step_range'][1]:.2f}), {s['total_steps']:,} steps, {s['core_hours']:.1f} core-hours "
          f"(steps x median time per step); the paper: 2 days a test, {s['paper_days']:.0f} days for these tests; "
          f"{s['speedup_per_test']:.0f} x less per test")
    if a.json:
        a.json.write_text(json.dumps(s, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
