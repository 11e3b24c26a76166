"""Old engine against the working tree, in one process: ms per step, alternating rounds.

    python benchmarks/engine_ab.py --old REV [--particles 8000 | --packing SCENE.npz] [--rounds 7]
    taskset -c 0 python benchmarks/engine_ab.py --old REV ...      # one core

The package at git revision REV is extracted to a temporary directory as ``jaxdem_old``
(imports renamed), both versions build the same scene (the cached genesis cube of N
particles, or a ``compare_yade`` packing, under uniaxial platens at 0.05 m/s, dt = 0.8 of
the critical timestep), compile a loop of ``--steps`` steps of ``run.simulate``, and run it
alternately ``--rounds`` times. Prints the median and minimum ms per step of each and
their ratios, and how far the two runs' positions and wall forces differ after the
warm-up (two loops): round-off for a pure speed change (amplified by the sign(v) damping
law where velocities cross zero). Timings on a shared machine are noisy: compare only
within one invocation.
"""
from __future__ import annotations

import argparse
import importlib
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def extract(rev: str, where: Path) -> None:
    """``git archive REV jaxdem`` into ``where/jaxdem_old`` with its imports renamed."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "jaxdem"], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(where)], input=archive, check=True)
    pkg = where / "jaxdem_old"
    (where / "jaxdem").rename(pkg)
    for f in pkg.rglob("*.py"):
        text = f.read_text()
        # Module references only; file formats ("jaxdem-sample") keep their names.
        for a, b in (("from jaxdem.", "from jaxdem_old."), ("from jaxdem import", "from jaxdem_old import"),
                     ("import jaxdem.", "import jaxdem_old."), ("\"jaxdem.", "\"jaxdem_old.")):
            text = text.replace(a, b)
        f.write_text(text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--old", required=True, help="git revision of the baseline engine")
    ap.add_argument("--particles", type=int, default=8000)
    ap.add_argument("--packing", default=None, help="a compare_yade .npz scene instead of the genesis cube")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--steps", type=int, default=100)
    a = ap.parse_args()
    if a.rounds < 1 or a.steps < 1 or a.particles < 2:
        ap.error("--rounds and --steps must be >= 1 and --particles >= 2")
    tmp = Path(tempfile.mkdtemp(prefix="jaxdem-ab-"))
    try:
        extract(a.old, tmp)
    except subprocess.CalledProcessError as e:
        print(f"engine_ab: cannot extract revision {a.old!r}: {e.stderr.decode().strip()}", file=sys.stderr)
        return 2
    sys.path.insert(0, str(tmp))
    import jax
    import numpy as np

    from jaxdem.bench import sample_from_packing
    from jaxdem.lab.samples import cached_sample

    # One sample for both revisions (to_state reads its fields only).
    sample = sample_from_packing(a.packing) if a.packing else cached_sample(a.particles, 0)
    loops = {}
    for name in ("jaxdem_old", "jaxdem"):
        mod = lambda m: importlib.import_module(f"{name}.{m}")  # noqa: E731
        bench, genesis, run, timestep = (mod(m) for m in ("bench", "genesis", "run", "timestep"))
        params = mod("params").MicroParams()
        st = bench.uniaxial_platens(genesis.to_state(sample, params), 0.05)
        model = params.model(0.8 * timestep.critical_timestep(st, params.model(1.0)))
        loop = jax.jit(lambda s, m=model, r=run: r.simulate(s, m, 1, a.steps)[0])
        warm = jax.block_until_ready(loop(loop(st)))
        loops[name] = (loop, warm)
        print(f"{name}: {sample.n_particles} particles, {st.nlist.capacity} list slots "
              f"({int(np.sum(np.asarray(st.nlist.valid)))} valid), {st.bonds.i.shape[0]} bonds", flush=True)
    times = {k: [] for k in loops}
    for _ in range(a.rounds):
        for k, (loop, warm) in loops.items():
            t0 = time.perf_counter()
            jax.block_until_ready(loop(warm))
            times[k].append(1e3 * (time.perf_counter() - t0) / a.steps)
    for k, v in times.items():
        print(f"{k:10s} ms/step median {statistics.median(v):.3f} min {min(v):.3f}  " + " ".join(f"{x:.2f}" for x in v))
    old, new = times["jaxdem_old"], times["jaxdem"]
    print(f"ratio old/new: median {statistics.median(old) / statistics.median(new):.3f}, min {min(old) / min(new):.3f}")
    a_s, b_s = loops["jaxdem_old"][1], loops["jaxdem"][1]
    dx = float(np.max(np.abs(np.asarray(a_s.particles.pos) - np.asarray(b_s.particles.pos))))
    fw = np.asarray(a_s.walls.force)
    df = float(np.max(np.abs(fw - np.asarray(b_s.walls.force)))) / max(float(np.max(np.abs(fw))), 1e-300)
    print(f"after {2 * a.steps} steps: max |x_old - x_new| = {dx:.3e} m, wall forces differ by {df:.3e} (relative)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
