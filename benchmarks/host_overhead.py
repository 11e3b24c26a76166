"""How much of a whole lab test is host work between the compiled chunks (records, end
criteria, timestep checks, transfers) and how much is waiting for the chunks: cProfile of
one uniaxial test on the cached cube after a warm-up test (compilation excluded).
docs/benchmarks.md, "Where a step's time goes".

    python benchmarks/host_overhead.py --particles 1000
"""
import argparse
import cProfile
import pstats
import time

import jaxdem  # noqa: F401  (float64)
from jaxdem.lab.registry import run_test
from jaxdem.lab.samples import cached_sample

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--particles", type=int, default=1000)
args = ap.parse_args()
sample = cached_sample(args.particles, 0)
run_test("uniaxial", sample)  # compile and warm up
prof = cProfile.Profile()
t0 = time.perf_counter()
prof.enable()
result = run_test("uniaxial", sample)
prof.disable()
wall = time.perf_counter() - t0
stats = pstats.Stats(prof).stats
# Time blocked on the device: jax.Array.__bool__ / __float__ / _value waiting for a chunk.
waiting = sum(v[3] for k, v in stats.items() if k[0].endswith("jax/_src/array.py") and k[2] == "_value")
steps = int(result.summary["steps"]) if "steps" in result.summary else None
print(f"{args.particles} particles: {steps} steps, {wall:.2f} s, waiting for chunks {waiting:.2f} s "
      f"({100 * waiting / wall:.1f} %), host work {wall - waiting:.2f} s ({100 * (wall - waiting) / wall:.1f} %)")
