"""Batched runs against K: member-steps per second of K loadings of one sample in one
jitted step (``jaxdem.batch``) against the single run (issue 14).

    python benchmarks/batch_scaling.py --particles 1000 2000 --batch 1 2 4 8 --steps 200 --repeats 3

Members: the cached genesis cube (seed 0) under uniaxial platens, member k at
0.01 x (1 + k / 8) m/s each (K stress states of one sample). Timed: ``steps`` steps
(records of 50) after a warm-up run of the same length (compilation included there),
median of ``repeats``. ``single`` is ``run.simulate_jit`` on member 0 (no batch axis).
One JSON line per (N, K) to benchmarks/results/batch_scaling.jsonl.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxdem  # noqa: F401
from jaxdem import batch
from jaxdem.bench import uniaxial_platens
from jaxdem.genesis import to_state
from jaxdem.lab.samples import cached_sample
from jaxdem.params import MicroParams
from jaxdem.run import simulate_jit
from jaxdem.timestep import critical_timestep

OUT = Path(__file__).resolve().parent / "results" / "batch_scaling.jsonl"
REC = 50


def timed(fn, repeats):
    out = fn()  # warm-up (compiles)
    jax.block_until_ready(out)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), times


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--particles", type=int, nargs="+", default=[1000, 2000])
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    params = MicroParams()
    n_rec = max(1, args.steps // REC)
    steps = n_rec * REC
    for n in args.particles:
        sample = cached_sample(n, 0)
        base = to_state(sample, params)
        members = [uniaxial_platens(base, 0.01 * (1 + k / 8)) for k in range(max(args.batch))]
        model = params.model(1.0)
        model = model.replace(dt=jnp.asarray(0.8 * critical_timestep(members[0], model)))
        single_s, single_runs = timed(lambda: simulate_jit(members[0], model, n_rec, steps // n_rec), args.repeats)
        for k in args.batch:
            b = batch.stack(members[:k])
            active = jnp.ones(k, bool)
            t, runs = timed(lambda: batch.simulate_batch_jit(b, model, active, n_rec, np.int32(steps // n_rec), False),
                            args.repeats)
            row = {"particles": sample.n_particles, "K": k, "steps": steps, "batch_s": t, "batch_runs_s": runs,
                   "single_s": single_s, "single_runs_s": single_runs,
                   "member_steps_per_s": k * steps / t, "single_steps_per_s": steps / single_s,
                   "speedup_vs_K_single_runs": k * single_s / t,
                   "load1": float(open("/proc/loadavg").read().split()[0])}
            OUT.parent.mkdir(parents=True, exist_ok=True)
            with OUT.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
