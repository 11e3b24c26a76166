"""Joint lab figures: friction angle and shear stiffness from direct shear at several
normal stresses, B from the joint normal stiffness test, the shear-rate check and the
resolution/speed table (``jaxdem.lab.direct_shear``, ``jaxdem.lab.joint_normal``). One JSON line per run to
benchmarks/results/joint_lab.jsonl.

    nice -n 10 python benchmarks/joint_lab.py shear --dmin 5.5 --normal 0.1 0.2 0.3 --displacement 2
    nice -n 10 python benchmarks/joint_lab.py shear --dmin 5.5 --normal 0.2 --displacement 2 --rate 100
    nice -n 10 python benchmarks/joint_lab.py normal --dmin 5.5 --max-stress 1.2 --rate 0.2 --figure docs/figures/joint_normal.png
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxdem.lab import direct_shear, joint_normal, measure, plots, samples  # noqa: E402
from jaxdem.params import MicroParams  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "joint_lab.jsonl"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("test", choices=["shear", "normal"])
    ap.add_argument("--dmin", type=float, default=5.5, help="D_min, mm")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--normal", type=float, nargs="+", default=[0.1, 0.2, 0.3], help="shear: normal stresses, MPa")
    ap.add_argument("--displacement", type=float, default=2.0, help="shear: displacement, mm")
    ap.add_argument("--rate", type=float, default=None, help="shear: mm/s (default 200); normal: 1/s (default 0.1)")
    ap.add_argument("--grip-gap", type=float, default=1.5)
    ap.add_argument("--max-stress", type=float, default=joint_normal.DEFAULT_NORMAL_MAX_MPA, help="normal: MPa")
    ap.add_argument("--figure", default=None, help="normal: PNG of the closure curve")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    size = samples.SHEAR_SIZE_M if a.test == "shear" else samples.NORMAL_SIZE_M
    box = samples.cached_box(size, a.dmin / 1e3, a.seed)
    genesis_s = time.perf_counter() - t0
    cyl = samples.cylinder_sample(box, size[0])
    recs = []
    if a.test == "shear":
        rate = (a.rate or 1e3 * direct_shear.DEFAULT_SHEAR_RATE) / 1e3
        runs = [direct_shear.direct_shear(cyl, MicroParams(), sn, shear_displacement_m=a.displacement / 1e3,
                                shear_rate_m_per_s=rate, grip_gap=a.grip_gap, progress=True).summary
                for sn in a.normal]
        fit = measure.fit_friction([r["normal_MPa"] for r in runs], [r["peak_shear_MPa"] for r in runs])
        recs = [{"benchmark": "joint_lab", "test": "direct-shear", **r} for r in runs]
        recs.append({"benchmark": "joint_lab", "test": "friction-fit", **fit, "d_min_mm": runs[0]["d_min_mm"],
                     "particles": cyl.n_particles, "normal_MPa": a.normal, "shear_rate_m_per_s": rate})
        print(json.dumps(fit))
    else:
        kw = {"strain_rate": a.rate} if a.rate else {}
        r = joint_normal.joint_normal(cyl, MicroParams(), max_stress_MPa=a.max_stress, progress=True, **kw)
        recs = [{"benchmark": "joint_lab", **r.summary}]
        if a.figure:
            plots.joint_normal(r, a.figure)
        print(json.dumps({k: r.summary[k] for k in ("B_per_mm", "r2", "fit_range_MPa", "closure_at_top_mm")}))
    for r in recs:
        r["genesis_or_cache_s"] = genesis_s
    OUT.parent.mkdir(parents=True, exist_ok=True)
    with OUT.open("a") as f:
        f.write("".join(json.dumps(r) + "\n" for r in recs))


if __name__ == "__main__":
    main()
