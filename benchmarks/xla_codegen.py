"""Compile time and ms per step of one run chunk under XLA CPU code-generation options,
one process per option and repeat (XLA options are read when JAX starts), one core.

    python benchmarks/xla_codegen.py [--reps 2] [--samples tests/data/cube_N300_seed0.h5 results/samples/cube_N4000_seed0.h5]

Each process: the sample's cube under uniaxial platens (0.05 m/s, dt = 0.5 of the critical
timestep), ``run.chunk_jit`` lowered and compiled for one record of ``steps`` steps
(compile timed), run once to warm up, then timed over 5 chunks (median ms per step).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

OPTIONS = {"fusion emitters on (XLA's default)": "--xla_cpu_use_fusion_emitters=true",
           "fusion emitters off (jaxdem's default)": "--xla_cpu_use_fusion_emitters=false"}

CHILD = r'''
import statistics, sys, time
import jax, jax.numpy as jnp, numpy as np
import jaxdem
from jaxdem import genesis, run as R
from jaxdem.bench import uniaxial_platens
from jaxdem.io import load_sample
from jaxdem.params import MicroParams
from jaxdem.timestep import critical_timestep
sample, steps = load_sample(sys.argv[1]), int(sys.argv[2])
p = MicroParams()
st = uniaxial_platens(genesis.to_state(sample, p), 0.05)
m = p.model(1.0)
m = m.replace(dt=jnp.asarray(0.5 * critical_timestep(st, m), m.dt.dtype))
t = time.perf_counter(); c = R.chunk_jit.lower(st, m, 1, np.int32(steps)).compile(); tc = time.perf_counter() - t
s, _ = c(st, m, np.int32(steps)); jax.block_until_ready(s)
ts = []
for _ in range(5):
    t = time.perf_counter(); s, _ = c(s, m, np.int32(steps)); jax.block_until_ready(s)
    ts.append((time.perf_counter() - t) / steps * 1e3)
print(tc, statistics.median(ts))
'''


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--samples", nargs="+", default=["tests/data/cube_N300_seed0.h5",
                                                     "results/samples/cube_N4000_seed0.h5"])
    args = ap.parse_args()
    for path in args.samples:
        if not Path(path).exists():
            print(f"{path}: not found (python -m jaxdem genesis makes the cached cubes), skipped")
            continue
        steps = 1000 if "N300_" in path else 200
        for label, flag in OPTIONS.items():
            rows = []
            for _ in range(args.reps):
                env = {**os.environ, "XLA_FLAGS": flag}
                out = subprocess.run(["taskset", "-c", "0", sys.executable, "-c", CHILD, path, str(steps)],
                                     env=env, capture_output=True, text=True, check=True).stdout.split()
                rows.append((float(out[-2]), float(out[-1])))
            comp = ", ".join(f"{c:.2f}" for c, _ in rows)
            step = ", ".join(f"{s:.3f}" for _, s in rows)
            print(f"{Path(path).name}: {label}: compile {comp} s; ms/step {step}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
