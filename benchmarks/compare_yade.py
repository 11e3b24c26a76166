"""Driver of the jaxdem-vs-YADE speed benchmark (run with the project's python).

For each particle count it builds one bonded-cube packing (.npz: ``pos`` (N, 3) m, ``radius``
(N,) m), runs the same uniaxial scene in YADE (``benchmarks/yade_uniaxial.py``, JCFpm) and, when
``python -m jaxdem bench`` exists, in jaxdem, one after the other on this machine, and prints the
median particle-steps per second of each and their ratio (jaxdem / YADE).

    python benchmarks/compare_yade.py --particles 1000 8000 --threads 2 1 --repeats 3

Bad arguments: one line on stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
YADE_SCRIPT = HERE / "yade_uniaxial.py"

# Scene parameters shared by both codes (docs/model.md §2-§8; the engine speed benchmark of docs/benchmarks.md).
EDGE = 0.16  # m, cube edge (docs/model.md §8)
RADIUS_RATIO = 1.66  # R_max / R_min
YOUNG = 1.25e9  # Pa
KN_KS = 2.5
FRICTION = 0.6
STRENGTH = 4.4e6  # Pa, tensile strength = cohesion
DENSITY = 2000.0  # kg/m3
DAMPING = 0.7
DT_SAFETY = 0.3  # default dt = DT_SAFETY * R_min * sqrt(density / E), ~0.4 of jaxdem's critical estimate
BOND_GAP_REL = 0.01  # default bond gap = BOND_GAP_REL * R_min


class UsageError(Exception):
    pass


# ---------------------------------------------------------------- packing (one source)

def _overlap_pairs(pos, radius):
    from scipy.spatial import cKDTree  # scipy ships with jax

    p = cKDTree(pos).query_pairs(2.0 * radius.max(), output_type="ndarray")
    i, j = p[:, 0], p[:, 1]
    d = pos[j] - pos[i]
    dist = np.linalg.norm(d, axis=1)
    ov = radius[i] + radius[j] - dist
    m = ov > 0
    return i[m], j[m], d[m], dist[m], ov[m]


def _relax(pos, radius, edge, iters):
    """Push overlapping pairs apart (Jacobi projection, half the overlap per sweep)."""
    n = len(radius)
    for _ in range(iters):
        i, j, d, dist, ov = _overlap_pairs(pos, radius)
        step = (0.5 * ov / dist)[:, None] * d
        wi = radius[j] ** 3 / (radius[i] ** 3 + radius[j] ** 3)  # the heavier sphere moves less
        disp = np.stack([np.bincount(j, step[:, k] * (1 - wi), n) - np.bincount(i, step[:, k] * wi, n)
                         for k in range(3)], axis=1)
        pos = np.clip(pos + disp, radius[:, None], edge - radius[:, None])
    return pos


def random_dense_packing(n: int, edge: float = EDGE, ratio: float = RADIUS_RATIO,
                         solid_fraction: float = 0.55, seed: int = 0):
    """Stand-in for jaxdem genesis: a random packing of n spheres in a cube without overlaps.

    Radii uniform in [R, ratio R] (R from the nominal solid fraction), random centres, radii grown
    in 40 stages with overlap-removal sweeps, then every sphere shrunk by half its largest
    remaining overlap, so no pair overlaps (radii end up to ~2 % below the drawn ones).
    Returns pos (n, 3) m in [0, edge]^3 and radius (n,) m.
    """
    rng = np.random.default_rng(seed)
    u = rng.uniform(1.0, ratio, n)
    r_unit = (solid_fraction * edge ** 3 / (4.0 / 3.0 * math.pi * (u ** 3).sum())) ** (1.0 / 3.0)
    radius = u * r_unit
    pos = rng.uniform(0.0, edge, (n, 3))
    stages = 40
    for s in range(1, stages + 1):
        grow = (0.3 / solid_fraction + (1 - 0.3 / solid_fraction) * s / stages) ** (1.0 / 3.0)
        pos = _relax(pos, radius * grow, edge, 20)
    pos = _relax(pos, radius, edge, 400)
    i, j, _, _, ov = _overlap_pairs(pos, radius)
    need = np.zeros(n)
    np.maximum.at(need, i, 0.5 * ov)
    np.maximum.at(need, j, 0.5 * ov)
    return pos, radius - need


def build_packing(n: int, seed: int, workdir: Path) -> Path:
    """The one place the packing comes from (to be switched to jaxdem genesis): a cached .npz
    with pos (n, 3) m, radius (n,) m and the wall faces box_lo, box_hi (3,) m."""
    path = workdir / f"cube_n{n}_seed{seed}_edge{EDGE:g}.npz"
    if not path.exists():
        pos, radius = random_dense_packing(n, seed=seed)
        _save(path, pos=pos, radius=radius, box_lo=np.zeros(3), box_hi=np.full(3, EDGE))
    return path


def write_scene(packing: Path, bond_gap: float) -> Path:
    """The packing plus the bond gap (m): the one file both codes read (same keys as
    ``jaxdem bench --packing``)."""
    with np.load(packing) as f:
        arrays = {k: f[k] for k in f.files}
    path = packing.with_name(f"{packing.stem}_gap{bond_gap:.6e}.npz")
    _save(path, **arrays, bond_gap=np.float64(bond_gap))
    return path


def _save(path: Path, **arrays):
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)


def packing_stats(path: Path, bond_gap: float) -> dict:
    with np.load(path) as f:
        pos, radius = f["pos"], f["radius"]
    from scipy.spatial import cKDTree

    p = cKDTree(pos).query_pairs(2.0 * radius.max() + bond_gap, output_type="ndarray")
    gap = np.linalg.norm(pos[p[:, 1]] - pos[p[:, 0]], axis=1) - radius[p[:, 0]] - radius[p[:, 1]]
    bonds = int((gap < bond_gap).sum())
    lo, hi = (pos - radius[:, None]).min(0), (pos + radius[:, None]).max(0)
    porosity = 1.0 - (4.0 / 3.0 * math.pi * radius ** 3).sum() / np.prod(hi - lo)
    return {"particles": len(radius), "r_min": float(radius.min()), "r_max": float(radius.max()),
            "porosity": float(porosity), "bonds": bonds, "bond_coordination": 2.0 * bonds / len(radius)}


# ---------------------------------------------------------------- runners

def _last_json(text: str) -> dict | None:
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{") and line.endswith("}"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
    return None


def run_yade(yade: str, packing: Path, threads: int, policy: str, scene: dict, timeout: float) -> dict:
    """One YADE run; ``policy`` is OMP_WAIT_POLICY ("default" leaves it unset)."""
    cmd = [yade, "-n", "-x", "-j", str(threads), str(YADE_SCRIPT), "--packing", str(packing),
           "--dt", repr(scene["dt"]),
           "--platen-velocity", repr(scene["platen_velocity"]),
           "--warmup", str(scene["warmup"]), "--steps", str(scene["steps"])]
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    env.pop("DISPLAY", None)
    env.pop("OMP_WAIT_POLICY", None)
    if policy != "default":
        env["OMP_WAIT_POLICY"] = policy
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    res = _last_json(p.stdout)
    if p.returncode != 0 or res is None:
        tail = (p.stderr.strip().splitlines() or p.stdout.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"YADE run failed (exit {p.returncode}): {tail}")
    res["command"] = ("" if policy == "default" else f"OMP_WAIT_POLICY={policy} ") + " ".join(cmd)
    return res


def jaxdem_bench_flags() -> str | None:
    """Help text of `python -m jaxdem bench`, or None where it does not exist yet."""
    try:
        p = subprocess.run([sys.executable, "-m", "jaxdem", "bench", "--help"], capture_output=True,
                           text=True, timeout=300, cwd=HERE.parent)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return p.stdout if p.returncode == 0 and "--particles" in p.stdout else None


def run_jaxdem(help_text: str, packing: Path, n: int, scene: dict, timeout: float) -> dict:
    cmd = [sys.executable, "-m", "jaxdem", "bench", "--particles", str(n), "--steps", str(scene["steps"]),
           "--dtype", "float64", "--json"]
    missing = []
    for flag, value in (("--packing", str(packing)), ("--dt", repr(scene["dt"])),
                        ("--platen-velocity", repr(scene["platen_velocity"])),
                        ("--warmup", str(scene["warmup"]))):
        if flag in help_text:
            cmd += [flag, value]
        elif not (flag == "--warmup" and scene["warmup"] == scene["steps"]):  # its warm-up is a run as long
            missing.append(f"no {flag} flag")
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=HERE.parent)
    res = _last_json(p.stdout)
    if p.returncode != 0 or res is None:
        tail = (p.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"jaxdem bench failed (exit {p.returncode}): {tail}")
    res["command"] = " ".join(cmd)
    if res.get("steps") != scene["steps"]:  # jaxdem bench rounds to whole recording intervals
        missing.append(f"steps ({res.get('steps')} timed, not {scene['steps']})")
    res["flags_not_supported"] = missing  # the scene differs from YADE's where this is not empty
    return res


# ---------------------------------------------------------------- CLI

def parse_args(argv):
    class P(argparse.ArgumentParser):
        def error(self, message):
            raise UsageError(message)

    p = P(prog="compare_yade.py", description=__doc__.split("\n")[0])
    p.add_argument("--particles", type=int, nargs="+", default=[1000, 8000])
    p.add_argument("--threads", type=int, nargs="+", default=[2, 1], help="YADE OpenMP threads")
    p.add_argument("--omp-wait-policy", nargs="+", default=["default", "passive"],
                   choices=["default", "passive", "active"],
                   help="OMP_WAIT_POLICY for multi-threaded YADE runs (passive matters on a busy machine)")
    p.add_argument("--repeats", type=int, default=3, help="runs per case; the median is reported")
    p.add_argument("--steps", type=int, default=1000, help="timed steps")
    p.add_argument("--warmup", type=int, default=None,
                   help="untimed steps first (default --steps: jaxdem bench warms up with a run as long)")
    p.add_argument("--dt", type=float, default=None,
                   help=f"timestep, s (default {DT_SAFETY} R_min sqrt(density/E) of each packing)")
    p.add_argument("--bond-gap", type=float, default=None,
                   help=f"bond pairs with gap below this, m (default {BOND_GAP_REL} R_min)")
    p.add_argument("--platen-velocity", type=float, default=0.01, help="speed of each platen, m/s")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "jaxdem-bench",
                   help="where packings are cached")
    p.add_argument("--yade", default="yade", help="YADE executable")
    p.add_argument("--no-jaxdem", action="store_true", help="time YADE only")
    p.add_argument("--timeout", type=float, default=1800.0, help="per run, s")
    p.add_argument("--json-out", type=Path, default=None, help="write all results here")
    a = p.parse_args(argv)
    for name in ("particles", "threads"):
        bad = [v for v in getattr(a, name) if v < 1]
        if bad:
            raise UsageError(f"--{name} values must be >= 1, got {bad[0]}")
    if a.warmup is None:
        a.warmup = a.steps
    if a.repeats < 1 or a.steps < 1 or a.warmup < 1:
        raise UsageError(f"--repeats, --steps, --warmup must be >= 1, got {a.repeats}, {a.steps}, {a.warmup}")
    for name in ("dt", "bond_gap"):
        v = getattr(a, name)
        if v is not None and not (math.isfinite(v) and (v > 0 or (name == "bond_gap" and v == 0))):
            raise UsageError(f"--{name.replace('_', '-')} must be a positive number, got {v}")
    if not (math.isfinite(a.platen_velocity) and a.platen_velocity >= 0):
        raise UsageError(f"--platen-velocity must be >= 0, got {a.platen_velocity}")
    if shutil.which(a.yade) is None:
        raise UsageError(f"--yade executable not found: {a.yade} (Debian: apt-get install yade)")
    return a


def main(argv=None) -> int:
    try:
        a = parse_args(sys.argv[1:] if argv is None else argv)
    except UsageError as e:
        print(f"compare_yade: {e}", file=sys.stderr)
        return 2
    a.workdir.mkdir(parents=True, exist_ok=True)
    help_text = None if a.no_jaxdem else jaxdem_bench_flags()
    if not a.no_jaxdem and help_text is None:
        print("jaxdem: skipped (`python -m jaxdem bench` does not exist yet); timing YADE only", flush=True)
    results = []
    print(f"machine: {platform.processor() or platform.machine()}, nproc={os.cpu_count()}", flush=True)
    for n in a.particles:
        packing = build_packing(n, a.seed, a.workdir)
        stats0 = packing_stats(packing, 0.0)
        rmin = stats0["r_min"]
        scene = {"dt": a.dt if a.dt is not None else DT_SAFETY * rmin * math.sqrt(DENSITY / YOUNG),
                 "bond_gap": a.bond_gap if a.bond_gap is not None else BOND_GAP_REL * rmin,
                 "platen_velocity": a.platen_velocity, "warmup": a.warmup, "steps": a.steps}
        stats = packing_stats(packing, scene["bond_gap"])
        packing = write_scene(packing, scene["bond_gap"])
        print(f"N={n}: packing {packing} porosity={stats['porosity']:.3f} bonds={stats['bonds']} "
              f"(Z_bond={stats['bond_coordination']:.2f}) dt={scene['dt']:.3e} s "
              f"bond_gap={scene['bond_gap']:.3e} m", flush=True)
        case = {"particles": n, "packing": str(packing), "packing_stats": stats, "scene": scene, "yade": {}}
        yade_cases = [(t, pol) for t in a.threads for pol in (a.omp_wait_policy if t > 1 else ["default"])]
        for t, pol in yade_cases:
            runs = []
            for _ in range(a.repeats):
                try:
                    runs.append(run_yade(a.yade, packing, t, pol, scene, a.timeout))
                except (RuntimeError, subprocess.TimeoutExpired) as e:
                    print(f"compare_yade: N={n} threads={t}: {e}", file=sys.stderr)
                    return 1
            med = statistics.median(r["particle_steps_per_s"] for r in runs)
            key = f"threads={t}" + (f",OMP_WAIT_POLICY={pol}" if pol != "default" else "")
            case["yade"][key] = {"threads": t, "omp_wait_policy": pol, "median_particle_steps_per_s": med,
                                 "runs": runs}
            each = ", ".join(f"{r['particle_steps_per_s']:.4g}" for r in runs)
            loads = ", ".join(f"{r['loadavg_1min_before']:.1f}" for r in runs)
            print(f"  YADE  {key}: {med:.4g} particle-steps/s (median of {a.repeats}: {each}; "
                  f"contacts={runs[-1]['contacts']} bonds={runs[-1]['bonds']}; load1 {loads})", flush=True)
        if help_text is not None:
            runs = []
            for _ in range(a.repeats):
                try:
                    runs.append(run_jaxdem(help_text, packing, n, scene, a.timeout))
                except (RuntimeError, subprocess.TimeoutExpired) as e:
                    print(f"compare_yade: N={n} jaxdem: {e}", file=sys.stderr)
                    return 1
            med = statistics.median(r["particle_steps_per_s"] for r in runs)
            case["jaxdem"] = {"median_particle_steps_per_s": med, "runs": runs}
            note = (f" [scene differs: {'; '.join(runs[0]['flags_not_supported'])}]"
                    if runs[0]["flags_not_supported"] else "")
            each = ", ".join(f"{r['particle_steps_per_s']:.4g}" for r in runs)
            print(f"  jaxdem float64: {med:.4g} particle-steps/s (median of {a.repeats}: {each}; "
                  f"neighbour slots={runs[-1].get('contacts')} bonds={runs[-1].get('bonds')}){note}")
            for t, y in case["yade"].items():
                ratio = med / y["median_particle_steps_per_s"]
                case.setdefault("ratio_jaxdem_over_yade", {})[t] = ratio
                print(f"  ratio jaxdem / YADE({t}) = {ratio:.3g}", flush=True)
        results.append(case)
    if a.json_out:
        a.json_out.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
