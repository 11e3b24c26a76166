"""Reference runs for refactors: the same scenes before and after a change, compared.

    python benchmarks/reference_runs.py --out before.npz      # on the old revision
    python benchmarks/reference_runs.py --out after.npz --compare before.npz

Scenes (the test suite's cached samples, tests/data): the uniaxial-platen engine scene
(800 steps, final positions), a jointed state (600 steps, positions), and the lab tests
uniaxial, Brazilian, triaxial, polyaxial, biaxial, jointed triaxial, direct shear and joint
normal (their summaries). ``--compare`` prints the largest position difference (m) and
every summary number that differs by more than 1e-9 relative (timings, ``wall_s``, left
out); exit 1 if any does.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

import jaxdem  # noqa: F401  (float64)
from criteria.joints import parse_system
from jaxdem import genesis
from jaxdem.io import load_sample
from jaxdem.lab.direct_shear import direct_shear
from jaxdem.lab.joint_normal import joint_normal
from jaxdem.lab.registry import run_test
from jaxdem.lab.samples import cylinder_sample
from jaxdem.params import MicroParams
from jaxdem.run import run
from jaxdem.timestep import critical_timestep

DATA = Path(__file__).resolve().parent.parent / "tests" / "data"


def _engine_scenes(sample, out: dict) -> None:
    from jaxdem.bench import uniaxial_platens

    params = MicroParams()
    state = genesis.to_state(sample, params)
    model = params.model(1.0)
    model = model.replace(dt=0.8 * critical_timestep(state, model))
    s = uniaxial_platens(state, 0.05)
    s, _ = run(s, model, 800, record_every=100, chunk_records=4)
    out["pos_uniaxial"] = np.asarray(s.particles.pos)
    js = parse_system("030/45", 0.02, 2)
    state = genesis.to_state(sample, params, joint_sets=js)
    model = params.model(1.0)
    model = model.replace(dt=0.5 * critical_timestep(state, model))
    s = uniaxial_platens(state, 0.05)
    s, _ = run(s, model, 600, record_every=100, chunk_records=3)
    out["pos_jointed"] = np.asarray(s.particles.pos)


def _lab(sample, box, summaries: dict) -> None:
    kw = dict(strain_rate=1.0, drop_to=0.9)
    summaries["uniaxial"] = run_test("uniaxial", sample, **kw).summary
    summaries["brazilian"] = run_test("brazilian", sample, strain_rate=1.0).summary
    summaries["triaxial"] = run_test("triaxial", sample, sigma3_MPa=1.0, **kw).summary
    summaries["polyaxial"] = run_test("polyaxial", sample, sigma3_MPa=0.5, sigma2_MPa=1.0, **kw).summary
    summaries["biaxial"] = run_test("biaxial", sample, sigma3_MPa=0.5, **kw).summary
    summaries["jointed_triaxial"] = run_test("triaxial", sample, sigma3_MPa=0.5,
                                             joint_sets=parse_system("030/45", 0.02, 2), **kw).summary
    cyl = cylinder_sample(box, 0.05)
    summaries["direct_shear"] = direct_shear(cyl, MicroParams(), 0.2, shear_displacement_m=1e-3,
                                             record_every=80).summary
    summaries["joint_normal"] = joint_normal(cyl, MicroParams(), max_stress_MPa=0.6, strain_rate=1.0,
                                             record_every=50).summary


def _numbers(d, prefix=""):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _numbers(v, f"{prefix}{k}.")
    elif isinstance(d, (list, tuple)):
        for k, v in enumerate(d):
            yield from _numbers(v, f"{prefix}{k}.")
    elif isinstance(d, (int, float, np.number)) and not isinstance(d, bool):
        yield prefix[:-1], float(d)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--compare")
    ap.add_argument("--skip-lab", action="store_true")
    a = ap.parse_args(argv)
    sample = load_sample(DATA / "cube_N300_seed0.h5")
    box = load_sample(DATA / "box_50x50x50mm_dmin5.5mm_seed0.h5")
    arrays: dict = {}
    summaries: dict = {}
    _engine_scenes(sample, arrays)
    if not a.skip_lab:
        _lab(sample, box, summaries)
    arrays["summaries"] = np.array(json.dumps(summaries, default=str))
    np.savez(a.out, **arrays)
    if not a.compare:
        return 0
    ref = np.load(a.compare)
    bad = 0
    for k in ("pos_uniaxial", "pos_jointed"):
        d = float(np.max(np.abs(ref[k] - arrays[k])))
        print(f"{k}: max |dx| = {d:.3e} m")
        bad += d > 1e-12
    timing = lambda k: k.rsplit(".", 1)[-1] == "wall_s"  # noqa: E731
    old = {k: v for k, v in _numbers(json.loads(str(ref["summaries"]))) if not timing(k)}
    new = {k: v for k, v in _numbers(summaries) if not timing(k)}
    for k in sorted(set(old) | set(new)):
        o, n = old.get(k), new.get(k)
        if o is None or n is None:
            print(f"{k}: only in {'new' if o is None else 'old'}")
            continue
        if not (o == n or abs(o - n) <= 1e-9 * max(abs(o), abs(n)) or (np.isnan(o) and np.isnan(n))):
            print(f"{k}: {o!r} -> {n!r}")
            bad += 1
    print(f"{len(new)} summary numbers compared, {bad} differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
