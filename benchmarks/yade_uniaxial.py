"""YADE half of the jaxdem-vs-YADE speed benchmark (run by YADE, not by the project's python).

Scene: a bonded packing read from an .npz file (``pos`` (N, 3) m, ``radius`` (N,) m; optional
``box_lo``/``box_hi`` (3,) m, the wall faces, and ``bond_gap`` m, the same keys ``python -m jaxdem
bench --packing`` reads) inside six box walls; every sphere pair whose surface gap is below the
bond gap gets a JCFpm cohesive bond at step 0; the top and bottom platens (z) move towards each other at ``--platen-velocity``
(m/s) each; the four lateral walls stand ``--lateral-clearance`` (m) off the faces, so the sides
are free (uniaxial). After ``--warmup`` steps, ``--steps`` steps of fixed ``--dt`` (s) are timed
and one JSON line is printed (and written to ``--out`` if given).

Usage (headless; ``-j`` sets the OpenMP threads)::

    yade -n -x -j 2 benchmarks/yade_uniaxial.py --packing cube.npz --dt 3e-7 \
        --platen-velocity 0.01 --warmup 1000 --steps 1000

Bad arguments end the run with one line on stderr and exit status 2.
"""

import argparse
import json
import math
import os
import platform
import sys
import time

import numpy as np

from yade import O, utils
from yade import (  # noqa: F401  (names YADE exports into its own namespace)
    Bo1_Box_Aabb, Bo1_Sphere_Aabb, ForceResetter, Ig2_Box_Sphere_ScGeom,
    Ig2_Sphere_Sphere_ScGeom, InsertionSortCollider, InteractionLoop,
    Ip2_JCFpmMat_JCFpmMat_JCFpmPhys, JCFpmMat, Law2_ScGeom_JCFpmPhys_JointedCohesiveFrictionalPM,
    NewtonIntegrator,
)
import yade.config


def fail(msg):
    """One line on stderr, exit status 2 (project CLI rule)."""
    sys.stderr.write(f"yade_uniaxial: {msg}\n")
    sys.stderr.flush()
    sys.exit(2)


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        fail(message)


def parse_args(argv):
    p = _Parser(prog="yade_uniaxial.py", description=__doc__.split("\n")[0])
    p.add_argument("--packing", required=True, help=".npz with pos (N,3) m and radius (N,) m")
    p.add_argument("--dt", type=float, required=True, help="fixed timestep, s")
    p.add_argument("--bond-gap", type=float, default=None,
                   help="pairs with gap below this (m) are bonded (default: the packing's bond_gap, "
                        "else 0.01 x its smallest radius, as jaxdem)")
    p.add_argument("--platen-velocity", type=float, default=0.01, help="speed of each platen, m/s")
    p.add_argument("--warmup", type=int, default=50, help="untimed steps before timing")
    p.add_argument("--steps", type=int, default=500, help="timed steps")
    p.add_argument("--young", type=float, default=1.25e9, help="JCFpm young, Pa")
    p.add_argument("--kn-ks", type=float, default=2.5, help="k_n/k_s (JCFpm poisson = 1/this)")
    p.add_argument("--friction", type=float, default=0.6, help="friction coefficient (angle = atan)")
    p.add_argument("--tensile-strength", type=float, default=4.4e6, help="Pa")
    p.add_argument("--cohesion", type=float, default=4.4e6, help="Pa")
    p.add_argument("--density", type=float, default=2000.0, help="kg/m3")
    p.add_argument("--damping", type=float, default=0.7, help="local (non-viscous) damping")
    p.add_argument("--lateral-clearance", type=float, default=None,
                   help="gap between the sample and each lateral wall, m (default 5 %% of the edge)")
    p.add_argument("--out", default=None, help="also write the JSON line to this file")
    a = p.parse_args(argv)
    for name in ("dt", "young", "kn_ks", "density"):
        v = getattr(a, name)
        if v is None:
            continue
        if not (math.isfinite(v) and v > 0):
            fail(f"--{name.replace('_', '-')} must be a positive number, got {v}")
    for name in ("bond_gap", "friction", "tensile_strength", "cohesion", "platen_velocity"):
        v = getattr(a, name)
        if v is None:
            continue
        if not (math.isfinite(v) and v >= 0):
            fail(f"--{name.replace('_', '-')} must be a non-negative number, got {v}")
    if not 0 <= a.damping < 1:
        fail(f"--damping must be in [0, 1), got {a.damping}")
    if a.warmup < 1 or a.steps < 1:
        fail(f"--warmup and --steps must be >= 1, got {a.warmup} and {a.steps}")
    return a


def load_packing(path):
    if not os.path.isfile(path):
        fail(f"--packing file not found: {path}")
    try:
        with np.load(path) as f:
            pos = np.asarray(f["pos"], dtype=float)
            radius = np.asarray(f["radius"], dtype=float)
            box = (np.asarray(f["box_lo"], dtype=float), np.asarray(f["box_hi"], dtype=float)) \
                if "box_lo" in f and "box_hi" in f else None
            gap = float(f["bond_gap"]) if "bond_gap" in f else None
            if gap is not None and not (math.isfinite(gap) and gap >= 0):
                fail(f"--packing {path}: bond_gap must be >= 0, got {gap}")
    except (KeyError, ValueError, OSError) as e:
        fail(f"--packing {path}: cannot read pos/radius ({e})")
    if pos.ndim != 2 or pos.shape[1] != 3 or radius.shape != (pos.shape[0],) or len(radius) < 2:
        fail(f"--packing {path}: need pos (N,3) and radius (N,), got {pos.shape} and {radius.shape}")
    if not (np.isfinite(pos).all() and np.isfinite(radius).all() and (radius > 0).all()):
        fail(f"--packing {path}: pos/radius must be finite and radius > 0")
    if box is None:  # jaxdem bench's default box
        box = (pos.min(axis=0) - radius.max(), pos.max(axis=0) + radius.max())
    if box[0].shape != (3,) or box[1].shape != (3,) or not (box[1] > box[0]).all():
        fail(f"--packing {path}: box_lo/box_hi must be (3,) with box_hi > box_lo, got {box[0]} {box[1]}")
    return pos, radius, box, gap


def bonded_pairs(pos, radius, gap_tol):
    """Pairs (i < j) with surface gap |x_j - x_i| - r_i - r_j below gap_tol; shape (M, 2)."""
    reach = 2.0 * radius.max() + gap_tol
    try:
        from scipy.spatial import cKDTree
        p = cKDTree(pos).query_pairs(reach, output_type="ndarray")
    except ImportError:  # brute force in row blocks; fine for the N of this benchmark
        rows = []
        for s in range(0, len(pos), 512):
            d = np.linalg.norm(pos[s:s + 512, None, :] - pos[None, :, :], axis=2)
            i, j = np.nonzero(d < reach)
            i = i + s
            keep = i < j
            rows.append(np.stack([i[keep], j[keep]], axis=1))
        p = np.concatenate(rows)
    gap = np.linalg.norm(pos[p[:, 1]] - pos[p[:, 0]], axis=1) - radius[p[:, 0]] - radius[p[:, 1]]
    return p[gap < gap_tol]


def build_scene(a, pos, radius, box):
    O.reset()
    rock = O.materials.append(JCFpmMat(
        young=a.young, poisson=1.0 / a.kn_ks, frictionAngle=math.atan(a.friction),
        density=a.density, tensileStrength=a.tensile_strength, cohesion=a.cohesion, label="rock"))
    # zero strengths: Ip2 never bonds a sphere to a wall
    steel = O.materials.append(JCFpmMat(
        young=a.young, poisson=1.0 / a.kn_ks, frictionAngle=math.atan(a.friction),
        density=a.density, tensileStrength=0.0, cohesion=0.0, label="walls"))

    lo, hi = box
    centre, edge = 0.5 * (lo + hi), hi - lo
    big = edge.max()
    clear = 0.05 * big if a.lateral_clearance is None else a.lateral_clearance
    thick = 0.1 * big
    half = 0.5 * edge + 0.5 * big  # wall extents overhang the faces
    walls = {}
    for axis in range(3):
        for side, face in ((-1, lo[axis]), (1, hi[axis])):
            off = 0.0 if axis == 2 else clear
            c = centre.copy()
            c[axis] = face + side * (off + 0.5 * thick)
            ext = half.copy()
            ext[axis] = 0.5 * thick
            walls[(axis, side)] = O.bodies.append(
                utils.box(center=tuple(c), extents=tuple(ext), fixed=True, wire=True, material=steel))
    O.bodies.append([utils.sphere(tuple(x), float(r), material=rock) for x, r in zip(pos, radius)])
    # platens move together at the given speed; NewtonIntegrator moves fixed bodies with their vel
    O.bodies[walls[(2, -1)]].state.vel = (0, 0, a.platen_velocity)
    O.bodies[walls[(2, 1)]].state.vel = (0, 0, -a.platen_velocity)

    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb(), Bo1_Box_Aabb()]),
        InteractionLoop(
            [Ig2_Sphere_Sphere_ScGeom(interactionDetectionFactor=1.0), Ig2_Box_Sphere_ScGeom()],
            [Ip2_JCFpmMat_JCFpmMat_JCFpmPhys(cohesiveTresholdIteration=1)],
            [Law2_ScGeom_JCFpmPhys_JointedCohesiveFrictionalPM()],
        ),
        NewtonIntegrator(damping=a.damping, gravity=(0, 0, 0)),
    ]
    O.dt = a.dt

    # Bonds exactly on the gap criterion: interactions made by hand at iter 0 (forced geometry,
    # so pairs with a small positive gap count too); JCFpm stores the initial distance on the
    # first step, so bonds start unstressed.
    first = len(walls)
    pairs = bonded_pairs(pos, radius, a.bond_gap)
    for i, j in pairs:
        utils.createInteraction(first + int(i), first + int(j))
    return len(pairs), (walls[(2, -1)], walls[(2, 1)])


def count_interactions():
    contacts = bonds = 0
    for i in O.interactions:
        if i.isReal:
            contacts += 1
            if i.phys.isCohesive:
                bonds += 1
    return contacts, bonds


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


def main(argv):
    a = parse_args(argv)
    pos, radius, box, gap = load_packing(a.packing)
    if a.bond_gap is None:
        a.bond_gap = gap if gap is not None else 0.01 * float(radius.min())
    n_bonds0, platens = build_scene(a, pos, radius, box)
    dt_p = utils.PWaveTimeStep()
    if a.dt > dt_p:
        fail(f"--dt {a.dt:g} s is above the P-wave critical timestep {dt_p:g} s of this packing (unstable)")
    O.run(a.warmup, True)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    O.run(a.steps, True)
    run_s = time.perf_counter() - t0
    contacts, bonds = count_interactions()
    # axial stress check: mean platen force over the box's cross-section (compression positive)
    f_platen = 0.5 * (O.forces.f(platens[0])[2] - O.forces.f(platens[1])[2])
    area = float((box[1][0] - box[0][0]) * (box[1][1] - box[0][1]))
    pos_now = np.array([tuple(b.state.pos) for b in O.bodies])
    if not np.isfinite(pos_now).all():
        fail(f"non-finite positions after {O.iter} steps (dt={a.dt} too large?)")
    if bonds < 0.5 * n_bonds0:
        fail(f"{n_bonds0 - bonds} of {n_bonds0} bonds broke by step {O.iter}: the sample failed "
             f"(platen velocity {a.platen_velocity} m/s or dt {a.dt} s too large); timing not comparable")
    n = len(radius)
    out = {
        "code": "yade",
        "law": "JCFpm",
        "particles": n,
        "contacts": contacts,
        "bonds": bonds,
        "bonds_initial": n_bonds0,
        "axial_stress_pa": -f_platen / area,
        "axial_strain": 2.0 * a.platen_velocity * O.time / float(box[1][2] - box[0][2]),
        "steps": a.steps,
        "warmup": a.warmup,
        "dt": a.dt,
        "bond_gap": a.bond_gap,
        "run_s": run_s,
        "particle_steps_per_s": n * a.steps / run_s,
        "threads": int(O.numThreads),
        "loadavg_1min_before": load_before,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"),
        "yade_version": str(yade.config.version),
        "machine": {"processor": platform.processor(), "cpu": cpu_model(), "nproc": os.cpu_count()},
    }
    line = json.dumps(out)
    print(line, flush=True)
    if a.out:
        with open(a.out, "w") as f:
            f.write(line + "\n")


main(sys.argv[1:])
