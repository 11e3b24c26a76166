"""Pictures of the 12 joint systems of docs/model.md §11, as the engine inserts them.

Each system (030/15, 030/30, 030/45 and 030/a+075/b for a, b in 15, 30, 45; 3 joints per
set, 42 mm apart, the middle one through the centre of the 160 mm cube) is put into a
bonded sample by ``jaxdem.genesis.to_state(..., joint_sets=...)``. One panel per system:
the joint planes clipped by the sample's box (polygons) and the particles coloured by
the block they lie in, a block being the tuple of sides of every plane the engine
recorded at insertion (``state.joints.sides``). A table of the blocks (occupied by
particles) and of the bonds removed per system goes to stdout (markdown).

    python benchmarks/joint_systems.py                      # 1,000-particle sample
    python benchmarks/joint_systems.py --particles 300 --out /tmp/js.png
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SPACING_M, COUNT = 0.042, 3
SYSTEMS = ["030/15", "030/30", "030/45"] + [f"030/{a}+075/{b}" for a in (15, 30, 45) for b in (15, 30, 45)]

def system_data(sample, label: str) -> dict:
    """Insert ``label`` through the engine; planes, per-particle block index and counts."""
    from criteria.joints import clipped_polygon, joint_areas, parse_system
    from jaxdem import genesis
    from jaxdem.params import MicroParams

    sets = parse_system(label, SPACING_M, COUNT)
    state = genesis.to_state(sample, MicroParams(), joint_sets=sets)
    sides = np.asarray(state.joints.sides)
    _, block = np.unique(sides, axis=0, return_inverse=True)
    normals = np.asarray(state.joints.normals)
    from jaxdem.joints import planes_for

    points = np.asarray(planes_for(sets, sample.box_lo, sample.box_hi)[1])
    polys = [clipped_polygon(n, p, sample.box_lo, sample.box_hi) for n, p in zip(normals, points)]
    areas = np.concatenate([np.asarray(joint_areas(js, sample.box_lo, sample.box_hi)) for js in sets])
    sizes = np.bincount(block.ravel())
    return {
        "label": label, "planes": len(normals), "polygons": polys, "block": block.ravel(),
        "blocks": int(block.max()) + 1, "largest_block": int(sizes.max()), "single_particle_blocks": int((sizes == 1).sum()),
        "bonds": int(sample.n_bonds), "bonds_removed": int(sample.n_bonds - state.bonds.i.shape[0]),
        "joint_area_m2": float(areas.sum()),
    }


def draw(sample, rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(16, 12.5))
    pos = sample.pos * 1e3
    lo, hi = sample.box_lo * 1e3, sample.box_hi * 1e3
    size = (sample.radius / sample.radius.max()) ** 2 * 14
    # tab20's dark shades first (ten distinct hues), then the light ones
    palette = plt.get_cmap("tab20")(np.r_[0:20:2, 1:20:2])
    for k, d in enumerate(rows):
        ax = fig.add_subplot(3, 4, k + 1, projection="3d")
        ax.scatter(pos[:, 0], pos[:, 1], pos[:, 2], c=palette[d["block"] % 20], s=size, alpha=0.85,
                   depthshade=False, linewidths=0)
        polys = [q * 1e3 for q in d["polygons"] if len(q)]
        n_first = COUNT
        face = ["tab:red"] * n_first + ["tab:blue"] * (len(polys) - n_first)
        ax.add_collection3d(Poly3DCollection(polys, facecolors=face, edgecolors="k", linewidths=0.6, alpha=0.22))
        for a in range(3):
            getattr(ax, f"set_{'xyz'[a]}lim")(lo[a], hi[a])
        ax.set_box_aspect((1, 1, 1))
        ax.set_xticks([0, 80, 160]), ax.set_yticks([0, 80, 160]), ax.set_zticks([0, 80, 160])
        ax.tick_params(labelsize=6, pad=0)
        ax.set_xlabel("x east (mm)", fontsize=6, labelpad=-8)
        ax.set_ylabel("y north (mm)", fontsize=6, labelpad=-8)
        ax.set_zlabel("z (mm)", fontsize=6, labelpad=-8)
        ax.view_init(elev=22, azim=-60)
        ax.set_title(f"{d['label']}: {d['blocks']} blocks, {d['bonds_removed']} of {d['bonds']} bonds cut",
                     fontsize=9)
    fig.suptitle(f"The 12 joint systems inserted by the engine ({sample.n_particles} particles; 3 joints a set, "
                 f"{SPACING_M * 1e3:.0f} mm apart; set 030 red, set 075 blue; colour = block)", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--particles", type=int, default=1000, help="sample size (cached sample, seed --seed)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures" / "joint_systems.png")
    args = ap.parse_args(argv)
    if args.particles < 2:
        print(f"joint_systems: --particles must be >= 2, got {args.particles}", file=sys.stderr)
        return 2
    import jaxdem  # noqa: F401  (float64)
    from jaxdem.lab.samples import cached_sample

    sample = cached_sample(args.particles, args.seed)
    rows = [system_data(sample, label) for label in SYSTEMS]
    print(f"sample: {sample.n_particles} particles, {sample.n_bonds} bonds, seed {args.seed}\n")
    print("| system | planes | joint area (m^2) | blocks | largest block (particles) | one-particle blocks | bonds removed |")
    print("|---|---|---|---|---|---|---|")
    for d in rows:
        print(f"| {d['label']} | {d['planes']} | {d['joint_area_m2']:.4f} | {d['blocks']} | {d['largest_block']} | "
              f"{d['single_particle_blocks']} | {d['bonds_removed']} ({100 * d['bonds_removed'] / d['bonds']:.0f} %) |")
    draw(sample, rows, args.out)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
