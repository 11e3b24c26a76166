"""Where a step's time goes: XLA CPU kernel times attributed to jaxdem source lines.

    python benchmarks/engine_profile.py --particles 8000 [--steps 100] [--one-core]

Builds the cached genesis cube of N particles under uniaxial loading (the ``bench``
scene), compiles a loop of ``steps`` steps of ``run.simulate``, times it (median of 5),
then traces one loop with ``jax.profiler`` and maps each kernel (a fused XLA computation)
to the innermost jaxdem function and line of its root instruction through the HLO dump's
stack frames. Prints ms per step by function and by line. ``--one-core`` sets
``--xla_cpu_multi_thread_eigen=false`` (pin the process with ``taskset -c 0`` as well),
which gives stable per-kernel times. A kernel is credited to the line of its root
instruction only, so a fusion that computes a whole chain shows up under its last line.
"""
from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import shutil
import statistics
import sys
import tempfile
import time


def _sections(txt: str):
    def sec(name):
        return txt.split("\n" + name + "\n")[1].split("\n\n")[0].splitlines()
    files = {int(l.split()[0]): l.split('"')[1] for l in sec("FileNames")}
    funcs = {int(l.split()[0]): l.split('"')[1] for l in sec("FunctionNames")}
    locs = {}
    for l in sec("FileLocations"):
        m = re.match(r"(\d+) \{file_name_id=(\d+) function_name_id=(\d+) line=(\d+)", l)
        locs[int(m.group(1))] = (os.path.relpath(files[int(m.group(2))]), funcs[int(m.group(3))], int(m.group(4)))
    frames = {}
    for l in sec("StackFrames"):
        m = re.match(r"(\d+) \{file_location_id=(\d+) parent_frame_id=(\d+)", l)
        frames[int(m.group(1))] = (int(m.group(2)), int(m.group(3)))
    return locs, frames


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--particles", type=int, default=8000)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--one-core", action="store_true")
    ap.add_argument("--top", type=int, default=25)
    a = ap.parse_args()
    for name in ("particles", "steps", "top"):
        if getattr(a, name) < 1:
            ap.error(f"--{name} must be at least 1, got {getattr(a, name)}")
    dump = tempfile.mkdtemp(prefix="jaxdem-hlo-")
    trace_dir = tempfile.mkdtemp(prefix="jaxdem-trace-")
    flags = f"--xla_dump_to={dump} --xla_dump_hlo_as_text"
    if a.one_core:
        flags += " --xla_cpu_multi_thread_eigen=false"
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flags).strip()

    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    from jaxdem import genesis
    from jaxdem.bench import uniaxial_platens
    from jaxdem.lab.samples import cached_sample
    from jaxdem.params import MicroParams
    from jaxdem.run import simulate
    from jaxdem.timestep import critical_timestep

    params = MicroParams()
    state = uniaxial_platens(genesis.to_state(cached_sample(a.particles, 0), params, jnp.float64), 0.05)
    model = params.model(0.8 * critical_timestep(state, params.model(1.0, jnp.float64)), jnp.float64)
    loop = jax.jit(lambda s: simulate(s, model, 1, a.steps)[0])
    state = jax.block_until_ready(loop(loop(state)))  # compiled, and past the first contacts
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        jax.block_until_ready(loop(state))
        times.append((time.perf_counter() - t0) / a.steps)
    print(f"N = {a.particles}: {1e3 * statistics.median(times):.3f} ms/step (median of 5 loops of {a.steps} steps)")
    with jax.profiler.trace(trace_dir):
        jax.block_until_ready(loop(state))

    hlo = max(glob.glob(f"{dump}/*cpu_after_optimizations.txt"), key=os.path.getsize)
    txt = open(hlo).read()
    locs, frames = _sections(txt)
    root_frame = {}
    for line in txt.splitlines():
        m = re.match(r"\s*(?:ROOT )?%([\w.\-]+) = .*stack_frame_id=(\d+)", line)
        if m:
            root_frame[m.group(1)] = int(m.group(2))
    events = json.load(gzip.open(glob.glob(f"{trace_dir}/**/*.trace.json.gz", recursive=True)[0]))["traceEvents"]
    by_fn, by_line = collections.Counter(), collections.Counter()
    other = 0.0
    for e in events:
        if e.get("ph") != "X":
            continue
        fid = root_frame.get(e["name"])
        if fid is None or fid not in frames:
            if "fusion" in e["name"] or e["name"].startswith("wrapped"):
                other += e["dur"]
            continue
        path, fn, line = locs[frames[fid][0]]
        by_fn[f"{path}:{fn}"] += e["dur"]
        by_line[f"{path}:{line} ({fn})"] += e["dur"]
    scale = 1e-3 / a.steps  # us per loop -> ms per step
    print(f"kernel time attributed: {sum(by_fn.values()) * scale:.3f} ms/step, unattributed kernels {other * scale:.3f}")
    print("by function:")
    for k, v in by_fn.most_common(a.top):
        print(f"  {v * scale:7.3f}  {k}")
    print("by line:")
    for k, v in by_line.most_common(a.top):
        print(f"  {v * scale:7.3f}  {k}")
    shutil.rmtree(dump, ignore_errors=True)
    shutil.rmtree(trace_dir, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
