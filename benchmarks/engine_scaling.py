"""Cost of a step against the number of particles (jaxdem bench scene, CPU).

    python benchmarks/engine_scaling.py --particles 1000 4000 8000 27000 64000 --steps 200 [--repeats 3]

Packings from benchmarks/compare_yade.py (random, overlap-free, bonds within 1 % R_min);
each N timed by jaxdem.bench.bench (a compiled run of ``steps`` after a warm-up run of
the same length), ``--repeats`` times: the row is the repeat with the median run time. Writes benchmarks/results/engine_scaling.jsonl and
docs/figures/engine_scaling.png.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))
import compare_yade  # noqa: E402

from jaxdem.bench import bench  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--particles", type=int, nargs="+", default=[1000, 4000, 8000, 27000, 64000])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--dtype", default="float64")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--plot-only", metavar="COMMIT", help="redraw the chart from the rows of COMMIT, no runs")
    args = ap.parse_args()
    if args.repeats < 1 or args.steps < 1:
        ap.error("--repeats and --steps must be >= 1")
    work = Path("/tmp/jaxdem-bench")
    work.mkdir(parents=True, exist_ok=True)
    out = ROOT / "results" / "engine_scaling.jsonl"
    out.parent.mkdir(exist_ok=True)
    if args.plot_only:
        rows = [json.loads(x) for x in out.read_text().splitlines() if x.strip()]
        rows = sorted((r for r in rows if r.get("commit") == args.plot_only and r.get("dtype") == args.dtype),
                      key=lambda r: r["particles"])
        if not rows:
            ap.error(f"no {args.dtype} rows of commit {args.plot_only} in {out}")
        plot(rows, out, args.dtype, args.plot_only)
        return
    rows = []
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    for n in args.particles:
        packing = compare_yade.build_packing(n, 0, work)
        reps = [bench(n, args.steps, args.dtype, packing=str(packing), platen_velocity=0.01,
                      record_every=args.steps) for _ in range(args.repeats)]
        r = dict(sorted(reps, key=lambda r: r["run_s"])[len(reps) // 2])
        r["compile_s"] = reps[0]["compile_s"]  # later repeats reuse the compiled loop
        r["run_s_repeats"] = [x["run_s"] for x in reps]
        r["ms_per_step"] = 1e3 * r["run_s"] / r["steps"]
        r["commit"] = commit
        r["load1"] = float(open("/proc/loadavg").read().split()[0])
        r["utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        rows.append(r)
        with out.open("a") as f:
            f.write(json.dumps(r) + "\n")
        print(json.dumps(r), flush=True)
    plot(rows, out, args.dtype, commit)


def plot(rows, out: Path, dtype: str, commit: str) -> None:
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    # Rows from before the rows carried a commit (commit c18e5e4's code, on the AMD EPYC
    # machine of the first rounds), for comparison.
    old = [json.loads(x) for x in out.read_text().splitlines() if x.strip()]
    old = sorted((r for r in old if "commit" not in r and r.get("dtype") == dtype), key=lambda r: r["particles"])
    if old:
        a.loglog([r["particles"] for r in old], [r["ms_per_step"] for r in old], "s--", color="0.6",
                 label="c18e5e4 code, another machine (AMD EPYC), load1 ~1")
        b.semilogx([r["particles"] for r in old], [r["particle_steps_per_s"] for r in old], "s--", color="0.6")
    n = [r["particles"] for r in rows]
    a.loglog(n, [r["ms_per_step"] for r in rows], "o-", label=f"jaxdem {dtype} ({commit}), load1 {min(r['load1'] for r in rows):.0f}-{max(r['load1'] for r in rows):.0f}")
    a.loglog(n, [rows[0]["ms_per_step"] * x / n[0] for x in n], "k:", label="linear in N")
    a.set_xlabel("particles")
    a.set_ylabel("ms per step")
    a.legend()
    b.semilogx(n, [r["particle_steps_per_s"] for r in rows], "o-")
    b.set_xlabel("particles")
    b.set_ylabel("particle-steps / s")
    fig.suptitle(f"bonded cube, uniaxial loading, 2-core CPU ({rows[0]['device']})")
    fig.tight_layout()
    fig.savefig(ROOT.parent / "docs" / "figures" / "engine_scaling.png", dpi=110)


if __name__ == "__main__":
    main()
