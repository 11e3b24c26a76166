"""The resolution study of the strength ratio S_r = sigma_J / sigma_I (docs/database.md,
"Resolution study"): reads every ``benchmarks/results/resolution/N<particles>/database.csv``
written by

    nice -n 10 python -m jaxdem campaign benchmarks/resolution_study.toml --particles N \\
        --out benchmarks/results/resolution/N<N>

and prints, per (joint system, test), S_r at each resolution and its difference from the
finest resolution run, then the smallest resolution whose every S_r is within
``--tolerance`` (default 3 %) of the finest; draws docs/figures/resolution_sr.png.
Tables of other sample seeds, ``<prefix>N<particles>_seed<s>/`` (plans with
``[loading] seed = s``; the plain folder is seed 0), make S_r a seed mean: the table
then gives the mean, the seeds' standard deviation and the standard error of the
difference from the finest, and the check is made on the means.

    python benchmarks/resolution_chart.py [--tolerance 3] [--prefix ks29_ --title "k_s^J 29 GPa/m"] [--out PNG]
"""
from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path

HERE = Path(__file__).parent
RESULTS = HERE / "results" / "resolution"
TESTS = ("triaxial", "polyaxial", "biaxial")


def ratios(results: Path = RESULTS, prefix: str = "") -> dict[int, dict[tuple[str, str], list[float]]]:
    """{particles: {(system, test): [S_r of each seed]}} over the done jointed rows of each
    table ``<prefix>N<particles>[_seed<s>]/database.csv`` (seeds in ascending order)."""
    found = {}
    for table in sorted(results.glob(f"{prefix}N*/database.csv")):
        m = re.fullmatch(re.escape(prefix) + r"N(\d+)(?:_seed(\d+))?", table.parent.name)
        if not m:
            continue
        rows = {}
        for r in csv.DictReader(table.open()):
            if r["status"] == "done" and r["system"] and r["sigma_I_MPa"]:
                rows[(r["system"], r["test"])] = float(r["sigma1_MPa"]) / float(r["sigma_I_MPa"])
        if rows:
            found[(int(m.group(1)), int(m.group(2) or 0))] = rows
    out = {}
    for (n, _seed), rows in sorted(found.items()):
        for k, v in rows.items():
            out.setdefault(n, {}).setdefault(k, []).append(v)
    return out


def _mean(v):
    return sum(v) / len(v)


def _sem(v):
    """Standard error of the mean (0 for one seed: unknown, shown as such)."""
    if len(v) < 2:
        return 0.0
    m = _mean(v)
    return (sum((x - m) ** 2 for x in v) / (len(v) - 1) / len(v)) ** 0.5


def smallest_converged(sr: dict[int, dict], tolerance_pct: float) -> tuple[int | None, dict[int, float]]:
    """The smallest resolution whose seed-mean S_r all lie within tolerance of the
    finest's (on the cases both have), and each resolution's largest difference in %."""
    finest = max(sr)
    worst = {}
    for n, rows in sr.items():
        common = set(rows) & set(sr[finest])
        worst[n] = max(abs(_mean(rows[k]) / _mean(sr[finest][k]) - 1) * 100 for k in common)
    ok = [n for n in sorted(sr) if worst[n] <= tolerance_pct]
    return (ok[0] if ok else None), worst


def chart(sr: dict[int, dict], path: Path, title: str) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdem.provenance import atomic_path

    systems = sorted({s for rows in sr.values() for s, _ in rows})
    fig, axes = plt.subplots(1, len(systems), figsize=(4 * len(systems), 3.4), sharey=False)
    ns = sorted(sr)
    for ax, system in zip(axes, systems):
        for test, marker in zip(TESTS, "osD"):
            pts = [(n, sr[n][(system, test)]) for n in ns if (system, test) in sr[n]]
            if pts:
                line = ax.errorbar([n for n, _ in pts], [_mean(v) for _, v in pts], [_sem(v) for _, v in pts],
                                   marker=marker, capsize=3, label=test)
                for n, v in pts:  # each seed, faint
                    if len(v) > 1:
                        ax.plot([n] * len(v), v, marker, color=line[0].get_color(), alpha=0.3, ms=4)
        ax.set_xscale("log")
        ax.set_xticks(ns, [f"{n:,}" for n in ns])
        ax.minorticks_off()
        ax.set_title(system)
        ax.set_xlabel("particles in the 160 mm cube")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("S_r = sigma_J / sigma_I\n(seed mean +- s.e.)")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Strength ratio against resolution (sigma_3 = 0.2 UCS, 0.1 /s; {title})", fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tolerance", type=float, default=3.0, help="percent")
    ap.add_argument("--prefix", default="", help="tables <prefix>N<particles>/ (e.g. ks29_: another parameter set)")
    ap.add_argument("--title", default="default micro-parameters", help="what the parameters were, for the chart")
    ap.add_argument("--out", type=Path, default=None, help="default docs/figures/resolution_<prefix>sr.png")
    a = ap.parse_args(argv)
    a.out = a.out or HERE.parent / "docs" / "figures" / f"resolution_{a.prefix}sr.png"
    sr = ratios(prefix=a.prefix)
    if not sr:
        print(f"no tables under {RESULTS}")
        return 6
    finest = max(sr)
    ns = sorted(sr)
    seeds = {n: max(len(v) for v in sr[n].values()) for n in ns}
    print("| system | test | " + " | ".join(f"{n:,} ({seeds[n]} seed{'s' * (seeds[n] > 1)})" for n in ns)
          + f" | mean difference from {finest:,} +- s.e. (%) |")
    print("|---|---|" + "---|" * len(ns) + "---|")
    for key in sorted(sr[finest]):
        f = sr[finest][key]
        cells, diffs = [], []
        for n in ns:
            v = sr[n].get(key)
            if v is None:
                cells.append("")
                continue
            cells.append(f"{_mean(v):.3f}" + (f" +- {(_sem(v) * len(v) ** 0.5):.3f}" if len(v) > 1 else ""))
            if n != finest:
                d = (_mean(v) / _mean(f) - 1) * 100
                se = 100 * _mean(v) / _mean(f) * ((_sem(v) / _mean(v)) ** 2 + (_sem(f) / _mean(f)) ** 2) ** 0.5
                diffs.append(f"{d:+.1f}" + (f" +- {se:.1f}" if se else ""))
        print(f"| {key[0]} | {key[1]} | " + " | ".join(cells) + f" | {', '.join(diffs)} |")
    print("(a cell: the seed mean +- the seeds' standard deviation)")
    n_ok, worst = smallest_converged(sr, a.tolerance)
    print("largest |S_r / S_r(finest) - 1|: " + ", ".join(f"{n:,}: {w:.1f} %" for n, w in sorted(worst.items())))
    print(f"smallest resolution within {a.tolerance:g} % of {finest:,} particles: "
          + ("none" if n_ok is None else f"{n_ok:,}") + (" (the finest itself: converge against a finer run)" if n_ok == finest else ""))
    print(chart(sr, a.out, a.title))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
