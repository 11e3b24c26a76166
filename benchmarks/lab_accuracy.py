"""Speed-accuracy studies of the lab tests (issue: lab tests, "Accuracy and speed, measured").

    python benchmarks/lab_accuracy.py rate --particles 1000
    python benchmarks/lab_accuracy.py resolution --particles 300 1000 3000 --seeds 0 1 2
    python benchmarks/lab_accuracy.py numerics --particles 1000

Each run appends one JSON line per case to benchmarks/results/<study>.jsonl (a case already
there is skipped, so an interrupted study resumes) and redraws docs/figures/lab_<study>.png.
Samples come from the cache (results/samples), made by genesis on a miss.
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxdem  # noqa: E402,F401
from jaxdem import io  # noqa: E402
from jaxdem.lab.protocols import run_test  # noqa: E402

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"
FIGS = ROOT.parent / "docs" / "figures"


def _done(path: Path) -> list[dict]:
    return [json.loads(l) for l in path.read_text().splitlines()] if path.is_file() else []


def _case(path: Path, key: dict, fn) -> dict:
    for row in _done(path):
        if all(row.get(k) == v for k, v in key.items()):
            return row
    t0 = time.perf_counter()
    row = {**key, **fn(), "case_wall_s": time.perf_counter() - t0, "machine": f"{platform.machine()}, 2 cores"}
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        f.write(json.dumps(row) + "\n")
    print(json.dumps(row), flush=True)
    return row


def _uniaxial(sample, **kw):
    s = run_test("uniaxial", sample, **kw).summary
    return {k: s[k] for k in ("peak_MPa", "E_GPa", "nu", "strain_at_peak", "steps", "wall_s")}


def rate(args):
    path = RESULTS / "rate.jsonl"
    n = args.particles[0]
    sample = io.cached_sample(n, args.seeds[0])
    rows = [_case(path, {"particles": n, "seed": args.seeds[0], "strain_rate": r},
                  lambda r=r: _uniaxial(sample, strain_rate=r)) for r in args.rates]
    rows.sort(key=lambda r: r["strain_rate"])
    x = [r["strain_rate"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.semilogx(x, [r["peak_MPa"] for r in rows], "o-", label="UCS")
    a.set_xlabel("axial strain rate, 1/s")
    a.set_ylabel("UCS, MPa")
    a2 = a.twinx()
    a2.semilogx(x, [r["E_GPa"] for r in rows], "s--", color="C1", label="E")
    a2.set_ylabel("E, GPa")
    a.set_title(f"loading rate, N = {n}")
    b.loglog(x, [r["wall_s"] for r in rows], "o-")
    b.set_xlabel("axial strain rate, 1/s")
    b.set_ylabel("wall time, s")
    fig.tight_layout()
    fig.savefig(FIGS / "lab_rate.png", dpi=110)


def resolution(args):
    path = RESULTS / "resolution.jsonl"
    rows = []
    for n in args.particles:
        for seed in args.seeds:
            sample = io.cached_sample(n, seed)

            def fn(sample=sample):
                u = _uniaxial(sample)
                b = run_test("brazilian", sample, strain_limit=0.01).summary
                return {**u, "tensile_MPa": b["peak_MPa"], "brazilian_wall_s": b["wall_s"],
                        "genesis": sample.report}

            rows.append(_case(path, {"particles": n, "seed": seed}, fn))
    rows = _done(path)  # chart every case measured so far, not only this invocation's
    fig, axes = plt.subplots(1, 5, figsize=(20, 4))
    for ax, key, label in zip(axes, ["peak_MPa", "E_GPa", "nu", "tensile_MPa", "wall_s"],
                              ["UCS, MPa", "E, GPa", "nu", "tensile, MPa", "uniaxial wall time, s"]):
        for n in sorted({r["particles"] for r in rows}):
            v = [r[key] for r in rows if r["particles"] == n]
            ax.plot([n] * len(v), v, "o", color="C0", alpha=0.6)
            ax.plot(n, np.median(v), "_", color="k", ms=20)
        ax.set_xscale("log")
        ax.set_xlabel("particles")
        ax.set_ylabel(label)
    fig.tight_layout()
    fig.savefig(FIGS / "lab_resolution.png", dpi=110)


def numerics(args):
    path = RESULTS / "numerics.jsonl"
    n = args.particles[0]
    sample = io.cached_sample(n, args.seeds[0])
    rows = []
    for dtype in ("float64", "float32"):
        for safety in args.safeties:
            rows.append(_case(path, {"particles": n, "dtype": dtype, "dt_safety": safety},
                              lambda d=dtype, s=safety: _uniaxial(sample, dt_safety=s, dtype=getattr(jnp, d))))
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for dtype, m in (("float64", "o-"), ("float32", "s--")):
        rr = sorted([r for r in rows if r["dtype"] == dtype], key=lambda r: r["dt_safety"])
        a.plot([r["dt_safety"] for r in rr], [r["peak_MPa"] for r in rr], m, label=dtype)
        b.plot([r["dt_safety"] for r in rr], [r["wall_s"] for r in rr], m, label=dtype)
    a.set_xlabel("timestep safety factor")
    a.set_ylabel("UCS, MPa")
    b.set_xlabel("timestep safety factor")
    b.set_ylabel("wall time, s")
    a.legend()
    fig.tight_layout()
    fig.savefig(FIGS / "lab_numerics.png", dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study", choices=["rate", "resolution", "numerics"])
    ap.add_argument("--particles", type=int, nargs="+", default=[1000])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[0.02, 0.05, 0.1, 0.2, 0.5, 1.0])
    ap.add_argument("--safeties", type=float, nargs="+", default=[0.3, 0.5, 0.8, 0.95])
    args = ap.parse_args()
    FIGS.mkdir(parents=True, exist_ok=True)
    {"rate": rate, "resolution": resolution, "numerics": numerics}[args.study](args)


if __name__ == "__main__":
    main()
