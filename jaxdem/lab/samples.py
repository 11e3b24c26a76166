"""Lab samples: cached bonded cubes and boxes, and the shapes carved from them.

Genesis is expensive, so every test reuses a sample from a cache folder
(``SAMPLE_CACHE`` = results/samples under the working directory): ``cached_sample``
(a cube of N particles) and ``cached_box`` (a box of given edges at a given D_min, or of
N particles), made by ``genesis.generate`` and saved there on a miss. Carved shapes:
``disc_sample`` (Brazilian disc, axis y) and ``cylinder_sample`` (axis z), both with
``genesis.select`` (the kept particles and the bonds between them); ``mid_joint`` is the
horizontal joint through a sample's mid-height.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from criteria.joints import JointSet
from jaxdem import genesis
from jaxdem.sample import Sample
from jaxdem.io import load_sample, save_sample

SAMPLE_CACHE = Path("results") / "samples"
SHEAR_SIZE_M = (0.05, 0.05, 0.05)    # 50 mm cylinder, 50 mm high (direct shear)
NORMAL_SIZE_M = (0.05, 0.05, 0.10)   # 50 mm cylinder, 100 mm high (joint normal stiffness)
DEFAULT_D_MIN_M = 0.0055             # coarse default of the joint tests' boxes
PAPER_D_MIN_M = 0.0027               # the paper's resolution


def cube_name(n_particles: int, seed: int) -> str:
    return f"cube_N{n_particles}_seed{seed}"


def cached_sample(n_particles: int, seed: int = 0, cache=SAMPLE_CACHE, verbose: bool = False) -> Sample:
    """The bonded cube of ``n_particles`` (seed ``seed``) from the cache folder, made by
    genesis and saved there on a miss: genesis is expensive, every test reuses it."""
    path = Path(cache) / f"{cube_name(n_particles, seed)}.h5"
    if path.is_file():
        return load_sample(path)
    s = genesis.generate(n_particles=n_particles, seed=seed, verbose=verbose)
    save_sample(path, s)
    return s


def box_name(size_m, d_min_m: float | None, seed: int, n_particles: int | None = None) -> str:
    dims = "x".join(f"{1e3 * s:g}" for s in size_m)
    res = f"N{n_particles}" if n_particles is not None else f"dmin{1e3 * d_min_m:g}mm"
    return f"box_{dims}mm_{res}_seed{seed}"


def cached_box(size_m, d_min_m: float | None = DEFAULT_D_MIN_M, seed: int = 0, cache=SAMPLE_CACHE,
               n_particles: int | None = None, verbose: bool = False) -> Sample:
    """A bonded box of edges ``size_m`` (3,) m at D_min ``d_min_m`` (m), or of
    ``n_particles`` particles (then d_min_m is ignored), from the cache folder; made by
    ``genesis.generate(size=...)`` and saved there on a miss."""
    if n_particles is not None:
        d_min_m = None
    elif not (d_min_m is not None and d_min_m > 0 and math.isfinite(d_min_m)):
        raise ValueError(f"D_min must be a finite number > 0, got {d_min_m} m")
    path = Path(cache) / f"{box_name(size_m, d_min_m, seed, n_particles)}.h5"
    if path.is_file():
        return load_sample(path)
    s = genesis.generate(n_particles=n_particles, d_min=d_min_m, size=tuple(size_m), seed=seed, verbose=verbose)
    save_sample(path, s)
    return s


def disc_sample(sample: Sample, diameter: float | None = None, thickness: float | None = None,
                flat_angle_deg: float = 0.0) -> tuple[Sample, float, float]:
    """Carve a Brazilian disc (axis along y) out of a cube sample; returns (disc, D, t) in m.

    Defaults: D = the cube's x edge and t = its y edge (t/D = 1; ISRM suggests t/D ~ 0.5,
    reachable with ``thickness``). ``flat_angle_deg`` = 2 alpha flattens the disc where
    the platens bear on it (a flattened Brazilian disc; 2 P / (pi D t) is left
    uncorrected for the flats). The Brazilian test loads the disc with jaws fitted to it
    (``lab.brazilian.jaw_members``): flat platens on the rough carved surface bear on its
    one or two highest particles, the disc rolls on them and is crushed there instead of
    splitting (docs/lab_tests.md, "Brazilian test"). The bounding box is set to touch the
    top and bottom particles."""
    lo, hi = np.asarray(sample.box_lo), np.asarray(sample.box_hi)
    c = 0.5 * (lo + hi)
    d = float(hi[0] - lo[0]) if diameter is None else float(diameter)
    t = float(hi[1] - lo[1]) if thickness is None else float(thickness)
    if not (d > 0 and t > 0) or t > hi[1] - lo[1]:
        raise ValueError(f"disc D = {d} m, t = {t} m does not fit the sample")
    x = sample.pos - c
    r = sample.radius
    if not 0 <= flat_angle_deg < 90:
        raise ValueError(f"flat_angle_deg must be in [0, 90), got {flat_angle_deg}")
    half_height = d / 2 * np.cos(np.radians(flat_angle_deg) / 2)
    keep = ((x[:, 0] ** 2 + x[:, 2] ** 2 <= (d / 2 - r) ** 2) & (np.abs(x[:, 1]) <= t / 2 - r)
            & (np.abs(x[:, 2]) <= half_height - r))
    z_lo = float(np.min(sample.pos[keep, 2] - r[keep]))
    z_hi = float(np.max(sample.pos[keep, 2] + r[keep]))
    box_lo = np.array([c[0] - d / 2, c[1] - t / 2, z_lo])
    box_hi = np.array([c[0] + d / 2, c[1] + t / 2, z_hi])
    disc = genesis.select(sample, keep, box_lo, box_hi, disc=[d, t])
    return disc, d, t


def cylinder_sample(sample: Sample, diameter: float | None = None) -> Sample:
    """Carve a cylinder of axis z (diameter default: the box's x edge, m) out of a box
    sample: particles wholly inside it, bonds between kept particles. The new box is
    the cylinder's bounding box in x, y and the particles' extent in z."""
    lo, hi = np.asarray(sample.box_lo), np.asarray(sample.box_hi)
    c = 0.5 * (lo + hi)
    d = float(min(hi[0] - lo[0], hi[1] - lo[1])) if diameter is None else float(diameter)
    if not d > 0 or d > min(hi[0] - lo[0], hi[1] - lo[1]) * (1 + 1e-9):
        raise ValueError(f"cylinder diameter {d} m does not fit the sample's {hi - lo} m box")
    x = sample.pos - c
    r = sample.radius
    keep = x[:, 0] ** 2 + x[:, 1] ** 2 <= (d / 2 - r) ** 2
    z_lo = float(np.min(sample.pos[keep, 2] - r[keep]))
    z_hi = float(np.max(sample.pos[keep, 2] + r[keep]))
    box_lo = np.array([c[0] - d / 2, c[1] - d / 2, z_lo])
    box_hi = np.array([c[0] + d / 2, c[1] + d / 2, z_hi])
    out = genesis.select(sample, keep, box_lo, box_hi, cylinder_diameter_m=d, cylinder_height_m=z_hi - z_lo)
    return dataclasses.replace(out, report={**out.report, "particles": out.n_particles, "bonds": out.n_bonds})


def mid_joint(sample: Sample) -> JointSet:
    """The horizontal persistent joint (dip 0) through the box centre, as a
    ``criteria.joints.JointSet`` of one plane."""
    h = float(sample.box_hi[2] - sample.box_lo[2])
    return JointSet(0.0, 0.0, spacing_m=h, count=1)


def cylinder_geometry(sample: Sample) -> tuple[float, float]:
    """(diameter, nominal area pi D^2 / 4) of a carved cylinder (m, m^2)."""
    lo, hi = np.asarray(sample.box_lo), np.asarray(sample.box_hi)
    diameter = float(sample.report.get("cylinder_diameter_m", hi[0] - lo[0]))
    return diameter, math.pi * diameter**2 / 4


def cached_cylinder(size_m, d_min_m: float | None, seed: int = 0, n_particles: int | None = None,
                    cache=SAMPLE_CACHE) -> Sample:
    """The cylinder of diameter ``size_m[0]`` cut from the cached box of edges ``size_m``."""
    box = cached_box(size_m, d_min_m, seed, cache=cache, n_particles=n_particles)
    return cylinder_sample(box, size_m[0])
