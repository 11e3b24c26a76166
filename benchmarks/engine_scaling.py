"""Cost of a step against the number of particles (jaxdem bench scene, CPU).

    python benchmarks/engine_scaling.py --particles 1000 4000 8000 27000 64000 --steps 200

Packings from benchmarks/compare_yade.py (random, overlap-free, bonds within 1 % R_min);
each N timed by jaxdem.bench.bench (one compiled run of ``steps`` after a warm-up run of
the same length). Writes benchmarks/results/engine_scaling.jsonl and
docs/figures/engine_scaling.png.
"""
from __future__ import annotations

import argparse
import json
import sys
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
    args = ap.parse_args()
    work = Path("/tmp/jaxdem-bench")
    work.mkdir(parents=True, exist_ok=True)
    out = ROOT / "results" / "engine_scaling.jsonl"
    out.parent.mkdir(exist_ok=True)
    rows = []
    for n in args.particles:
        packing = compare_yade.build_packing(n, 0, work)
        r = bench(n, args.steps, args.dtype, packing=str(packing), platen_velocity=0.01, record_every=args.steps)
        r["ms_per_step"] = 1e3 * r["run_s"] / r["steps"]
        rows.append(r)
        with out.open("a") as f:
            f.write(json.dumps(r) + "\n")
        print(json.dumps(r), flush=True)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    n = [r["particles"] for r in rows]
    a.loglog(n, [r["ms_per_step"] for r in rows], "o-", label="jaxdem " + args.dtype)
    a.loglog(n, [rows[0]["ms_per_step"] * x / n[0] for x in n], "k:", label="linear in N")
    a.set_xlabel("particles")
    a.set_ylabel("ms per step")
    a.legend()
    b.semilogx(n, [r["particle_steps_per_s"] for r in rows], "o-")
    b.set_xlabel("particles")
    b.set_ylabel("particle-steps / s")
    fig.suptitle("bonded cube, uniaxial loading, 2-core CPU (shared)")
    fig.tight_layout()
    fig.savefig(ROOT.parent / "docs" / "figures" / "engine_scaling.png", dpi=110)


if __name__ == "__main__":
    main()
