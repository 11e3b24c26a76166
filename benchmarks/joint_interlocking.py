"""Interlocking of a smooth joint without joint sides checking (JSC), and its cure.

Direct shear of the jointed 50 x 50 mm cylinder (``jaxdem.lab.direct_shear``) at one
normal stress, to a shear displacement of ``--dmins`` x D_min, with JSC (every pair
across the joint gets the joint law, also pairs that meet during shearing) and without
(PFC without JSC: only pairs present at insertion keep the joint law; later pairs get
the rock contact and interlock). Writes one JSON line per run (summary and curves) to
benchmarks/results/joint_interlocking.jsonl and the chart docs/figures/joint_interlocking.png.

    nice -n 10 python benchmarks/joint_interlocking.py [--dmin 5.5] [--normal 1] [--dmins 3.2]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxdem.lab import direct_shear, samples  # noqa: E402
from jaxdem.params import MicroParams  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dmin", type=float, default=5.5, help="D_min of the sample, mm")
    ap.add_argument("--normal", type=float, default=1.0, help="normal stress, MPa")
    ap.add_argument("--dmins", type=float, default=3.2, help="shear displacement in D_min")
    ap.add_argument("--rate", type=float, default=1e3 * direct_shear.DEFAULT_SHEAR_RATE, help="shear velocity, mm/s")
    ap.add_argument("--grip-gap", type=float, default=1.5,
                    help="grips: particles farther than this x R_max from the joint (small: rigid halves)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "joint_interlocking.jsonl"))
    ap.add_argument("--figure", default=str(ROOT / "docs" / "figures" / "joint_interlocking.png"))
    ap.add_argument("--plot-only", action="store_true", help="redraw the chart from --out")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if not a.plot_only:
        box = samples.cached_box(samples.SHEAR_SIZE_M, a.dmin / 1e3, a.seed)
        cyl = samples.cylinder_sample(box, samples.SHEAR_SIZE_M[0])
        d_min = 2 * float(np.min(cyl.radius))
        lines = []
        for jsc in (True, False):
            r = direct_shear.direct_shear(cyl, MicroParams(), a.normal, shear_displacement_m=a.dmins * d_min,
                                shear_rate_m_per_s=a.rate / 1e3, joint_sides_checking=jsc, grip_gap=a.grip_gap,
                                progress=True)
            sh = r.rows["shear"]
            keep = np.unique(np.linspace(0, len(sh["step"]) - 1, 400).astype(int))
            rec = {"benchmark": "joint_interlocking", "summary": r.summary,
                   "curve": {k: sh[k][keep].tolist() for k in
                             ("shear_displacement_m", "normal_displacement_m", "shear_stress_Pa", "normal_stress_Pa")}}
            lines.append(json.dumps(rec))
            s = r.summary
            print(f"JSC {jsc}: peak {s['peak_shear_MPa']:.4f} MPa, residual {s['residual_shear_MPa']:.4f} MPa, "
                  f"dilation {s['dilation_mm']:.4f} mm, {s['steps']} steps in {s['wall_s']:.0f} s", flush=True)
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("a") as f:
            f.write("\n".join(lines) + "\n")
    plot(out, Path(a.figure), a.normal)


def plot(results: Path, figure: Path, normal_MPa: float | None = None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = [json.loads(ln) for ln in results.read_text().splitlines() if ln.strip()]
    latest = {}
    for r in recs:  # the last run of each (JSC, sample) pair at the chosen normal stress
        s = r["summary"]
        if normal_MPa is not None and abs(s["normal_MPa"] - normal_MPa) > 1e-9:
            continue
        latest[(s["joint_sides_checking"], s["particles"], s["normal_MPa"], s["grip_gap_R_max"])] = r
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    for (jsc, n, sn, gap), r in sorted(latest.items(), key=lambda kv: (kv[0][1], -kv[0][3], not kv[0][0])):
        c = r["curve"]
        d = r["summary"]["d_min_mm"]
        u = np.asarray(c["shear_displacement_m"]) * 1e3 / d
        halves = "rigid halves" if gap < 1 else f"grips {gap:g} R$_{{max}}$ from joint"
        lab = f"{'with' if jsc else 'without'} JSC ({halves}, N = {n}, $\\sigma_n$ = {sn:g} MPa)"
        a.plot(u, np.asarray(c["shear_stress_Pa"]) / 1e6, label=lab)
        b.plot(u, np.asarray(c["normal_displacement_m"]) * 1e3, label=lab)
    a.set(xlabel="shear displacement / $D_{min}$", ylabel="shear stress (MPa)", title="direct shear, smooth joint")
    b.set(xlabel="shear displacement / $D_{min}$", ylabel="normal displacement (mm, + dilation)")
    b.legend(fontsize=7, loc="upper left")
    from jaxdem.lab.plots import save_figure

    save_figure(fig, figure)
    print(f"chart -> {figure}")


if __name__ == "__main__":
    main()
