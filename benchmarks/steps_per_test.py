"""Steps per test: peak, E and nu against the steps a test takes, constant loading rates
against the loading-rate schedule (``stages.RateSchedule``), errors against a slow
constant-rate reference (issue 14).

    python benchmarks/steps_per_test.py run --test uniaxial --particles 1000 --seeds 0 1 2 \
        --protocols c0.02 c0.1 s5 s10
    python benchmarks/steps_per_test.py chart

A protocol is ``cR`` (constant rate R 1/s) or ``sF`` (the schedule, fast = F x 0.1 /s,
otherwise its defaults); ``cR+`` / ``cR-``: rate R x (1 +- 0.5 %), the spread of the
peak under a perturbation that changes nothing in the physics (the noise floor). Tests:
uniaxial, triaxial (sigma_3 = 1.11 MPa, a lab confinement), polyaxial-j (sigma_3 = 0.5,
sigma_2 = 1 MPa, joints 030/45 + 075/60, three each 42 mm apart). One JSON line per case
in benchmarks/results/steps_per_test.jsonl (a case there is skipped, so a study resumes);
the chart is docs/figures/steps_per_test.png.
"""
from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxdem  # noqa: E402,F401
from criteria.joints import parse_system  # noqa: E402
from jaxdem.lab.registry import run_test  # noqa: E402
from jaxdem.lab.samples import cached_sample  # noqa: E402
from jaxdem.lab.stages import RateSchedule  # noqa: E402

ROOT = Path(__file__).resolve().parent
OUT = ROOT / "results" / "steps_per_test.jsonl"
FIG = ROOT.parent / "docs" / "figures" / "steps_per_test.png"
TESTS = {
    "uniaxial": dict(kind="uniaxial"),
    "triaxial": dict(kind="triaxial", sigma3_MPa=1.11),
    "polyaxial-j": dict(kind="polyaxial", sigma3_MPa=0.5, sigma2_MPa=1.0, joints="030/45+075/60"),
}
REFERENCE = "c0.02"


def options(protocol: str) -> dict:
    if protocol.startswith("c"):
        body, sign = (protocol[1:-1], protocol[-1]) if protocol[-1] in "+-" else (protocol[1:], "")
        rate = float(body) * {"": 1.0, "+": 1.005, "-": 0.995}[sign]
        return {"strain_rate": rate}
    if protocol.startswith("s"):
        return {"rate_schedule": RateSchedule(fast=float(protocol[1:]))}
    raise ValueError(f"protocol {protocol!r}: cR, cR+, cR- or sF")


def case(test: str, n: int, seed: int, protocol: str) -> dict:
    spec = dict(TESTS[test])
    kind = spec.pop("kind")
    joints = spec.pop("joints", None)
    kw = {**spec, **options(protocol)}
    if joints:
        kw["joint_sets"] = parse_system(joints, 0.042, 3)
    r = run_test(kind, cached_sample(n, seed), **kw)
    s = r.summary
    return {k: s[k] for k in ("peak_MPa", "E_GPa", "nu", "steps", "wall_s", "strain_at_peak", "end_reason",
                              "rate_switch_step", "cracks_at_peak")} | {"loading_steps": r.stages[-1].steps}


def rows() -> list[dict]:
    return [json.loads(line) for line in OUT.read_text().splitlines()] if OUT.is_file() else []


def run(args):
    done = {(r["test"], r["particles"], r["seed"], r["protocol"]) for r in rows()}
    for n in args.particles:
        for seed in args.seeds:
            for protocol in args.protocols:
                key = (args.test, n, seed, protocol)
                if key in done:
                    continue
                t0 = time.perf_counter()
                row = {"test": args.test, "particles": n, "seed": seed, "protocol": protocol,
                       **case(args.test, n, seed, protocol), "case_wall_s": time.perf_counter() - t0,
                       "machine": f"{platform.machine()}, 2 cores", "load1": float(open("/proc/loadavg").read().split()[0])}
                OUT.parent.mkdir(parents=True, exist_ok=True)
                with OUT.open("a") as f:
                    f.write(json.dumps(row) + "\n")
                print(json.dumps(row), flush=True)


def _rate(protocol: str) -> float:
    return options(protocol)["strain_rate"] if protocol.startswith("c") else np.inf


def errors() -> list[dict]:
    """Each case against the reference of its (test, particles, seed), the slowest
    constant rate measured there (0.02 /s where it was run): relative errors."""
    all_rows = rows()
    ref: dict = {}
    for r in all_rows:
        key = (r["test"], r["particles"], r["seed"])
        if r["protocol"].startswith("c") and r["protocol"][-1] not in "+-" and (
                key not in ref or _rate(r["protocol"]) < _rate(ref[key]["protocol"])):
            ref[key] = r
    out = []
    for r in all_rows:
        base = ref.get((r["test"], r["particles"], r["seed"]))
        if base is None or r is base:
            continue
        err = {f"{q}_err": (r[q] / base[q] - 1 if r[q] is not None and base[q] is not None else None)
               for q in ("peak_MPa", "E_GPa", "nu")}
        out.append({**{k: r[k] for k in ("test", "particles", "seed", "protocol", "loading_steps", "steps")},
                    "reference": base["protocol"], "steps_fraction": r["steps"] / base["steps"], **err})
    return out


def chart(args):
    errs = errors()
    tests = [t for t in TESTS if any(e["test"] == t for e in errs)]
    fig, axes = plt.subplots(len(tests), 3, figsize=(12, 3.2 * len(tests)), squeeze=False)
    for row, test in zip(axes, tests):
        for ax, q in zip(row, ("peak_MPa", "E_GPa", "nu")):
            for k, proto in enumerate(sorted({e["protocol"] for e in errs if e["test"] == test})):
                es = [e for e in errs if e["test"] == test and e["protocol"] == proto]
                es = [e for e in es if e[f"{q}_err"] is not None]
                for n in sorted({e["particles"] for e in es}):
                    en = [e for e in es if e["particles"] == n]
                    ax.plot([e["steps"] for e in en], [100 * e[f"{q}_err"] for e in en], "os^v<>"[k % 6],
                            label=f"{proto}, N = {n}", color=f"C{k}", linestyle="none",
                            fillstyle="full" if n == min(e["particles"] for e in errs) else "none")
            ax.axhspan(-1, 1, color="0.9", zorder=0)
            ax.set_xlabel("steps per test")
            ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
            ax.set_ylabel(f"{q.split('_')[0]} error vs the slowest rate, %")
            ax.set_title(test)
        row[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(FIG, dpi=110)
    for e in errs:
        print(json.dumps(e))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--test", choices=list(TESTS), default="uniaxial")
    r.add_argument("--particles", type=int, nargs="+", default=[1000])
    r.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    r.add_argument("--protocols", nargs="+", default=[REFERENCE, "c0.1", "s3", "s10"])
    sub.add_parser("chart")
    args = ap.parse_args()
    {"run": run, "chart": chart}[args.cmd](args)


if __name__ == "__main__":
    main()
