"""Which split of the machine's cores into Dask workers and threads runs the most campaign
tests per hour (docs/database.md, "Workers and threads").

Runs ``python -m jaxdem campaign PLAN --workers W --threads-per-worker T [--in-process]``
for each split, ``--repeats`` times, interleaved, each in a fresh campaign folder, all on
one warm JAX compilation cache (a first run fills it, so the splits compare running
tests, not compiling them), and prints the median tests per hour of each split.

    nice -n 10 python benchmarks/campaign_workers.py --particles 300 --repeats 2
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLAN = """[plan]
sigma3_fractions = [0.0, 0.2, 0.4, 0.6]
[blocks]
systems = ["030/45"]
[loading]
strain_rate_per_s = 1.0
"""
# (workers, threads per worker, in-process)
SPLITS = ((1, 1, False), (1, 2, False), (2, 1, False), (1, 2, True))


def campaign(plan: Path, out: Path, particles: int, split, cache: Path) -> dict:
    w, t, inproc = split
    cmd = [sys.executable, "-m", "jaxdem", "campaign", str(plan), "--particles", str(particles), "--workers", str(w),
           "--threads-per-worker", str(t), "--out", str(out), "--json"] + (["--in-process"] if inproc else [])
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_COMPILATION_CACHE_DIR": str(cache)}
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}): {p.stderr[-2000:]}")
    r = json.loads(p.stdout)
    return {"split": split, "wall_s": wall, "done": r["counts"]["done"], "tests_per_hour": r["counts"]["done"] / wall * 3600}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json-out", default=None)
    a = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="campaign-workers-"))
    plan = work / "plan.toml"
    plan.write_text(PLAN)
    cache = work / "xla_cache"
    warm = campaign(plan, work / "warm", a.particles, (1, 2, True), cache)
    print(f"warm-up (fills the compilation cache): {warm['done']} tests in {warm['wall_s']:.0f} s", file=sys.stderr)
    runs = []
    for rep in range(a.repeats):
        for s in SPLITS:
            r = campaign(plan, work / f"run{rep}-{s[0]}x{s[1]}{'-inproc' if s[2] else ''}", a.particles, s, cache)
            print(json.dumps(r), file=sys.stderr, flush=True)
            runs.append(r)
    print("| workers x threads | processes | tests | wall s (median) | tests per hour (median) |")
    print("|---|---|---|---|---|")
    for s in SPLITS:
        rs = [r for r in runs if r["split"] == s]
        print(f"| {s[0]} x {s[1]} | {'no (threads of the client)' if s[2] else 'yes'} | {rs[0]['done']} | "
              f"{statistics.median(r['wall_s'] for r in rs):.0f} | {statistics.median(r['tests_per_hour'] for r in rs):.0f} |")
    if a.json_out:
        Path(a.json_out).write_text(json.dumps({"particles": a.particles, "warm": warm, "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
