"""Joint lab tests on jointed cylinders (SPEC 6.3, issue 5): direct shear at constant
normal stress and the joint normal stiffness test.

Samples: a bonded box made by ``genesis.generate(size=...)`` (cached like
``io.cached_sample``), cut into a cylinder of axis z (``cylinder_sample``), with one
horizontal persistent joint (dip 0) through mid-height (``mid_joint``).

Direct shear (``direct_shear``): the particles of the lower half whose centres lie more
than ``grip_gap`` x R_max from the joint form a fixed rigid grip; those of the upper
half form a grip moved at a prescribed x velocity (the shear), held in y, and
force-controlled in z under the dead load sigma_n A (``jaxdem.grips``). The bonded
rock between each grip and the joint stays free. Walls are inactive. Stresses use the
nominal area A = pi D^2 / 4 (so tau / sigma_n is the force ratio; the overlapped area
shrinks with the shear displacement u, both stresses alike). Shear displacement u: the
upper grip's x displacement; normal displacement: its z displacement (positive =
dilation, the joint opening).

Joint normal stiffness (``joint_normal``): a 50 x 100 mm cylinder between z platens
closing at a strain rate, lateral faces free; run intact and jointed on the same
particles; closure(sigma) = delta_jointed(sigma) - delta_intact(sigma) (platen
displacements at equal axial stress); K_n = d sigma / d closure = B sigma, so
ln sigma is linear in closure with slope B (``fit_B``).
"""
from __future__ import annotations

import json
import math
import time
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import jax.numpy as jnp
import numpy as np

from jaxdem import __version__, genesis
from jaxdem.genesis import Sample
from jaxdem.params import MicroParams

SHEAR_SIZE_M = (0.05, 0.05, 0.05)    # 50 mm cylinder, 50 mm high (direct shear)
NORMAL_SIZE_M = (0.05, 0.05, 0.10)   # 50 mm cylinder, 100 mm high (joint normal stiffness)
DEFAULT_D_MIN_M = 0.0055             # coarse default (~300 particles in the 50 x 50 cylinder)
PAPER_D_MIN_M = 0.0027               # the paper's resolution (~2,500 particles)
SAMPLE_CACHE = Path("results") / "samples"


def box_name(size_m, d_min_m: float | None, seed: int, n_particles: int | None = None) -> str:
    dims = "x".join(f"{1e3 * s:g}" for s in size_m)
    res = f"N{n_particles}" if n_particles is not None else f"dmin{1e3 * d_min_m:g}mm"
    return f"box_{dims}mm_{res}_seed{seed}"


def cached_box(size_m, d_min_m: float | None = DEFAULT_D_MIN_M, seed: int = 0, cache=SAMPLE_CACHE,
               n_particles: int | None = None, verbose: bool = False) -> Sample:
    """A bonded box of edges ``size_m`` (3,) m at D_min ``d_min_m`` (m), or of
    ``n_particles`` particles (then d_min_m is ignored), from the cache folder; made by
    ``genesis.generate(size=...)`` and saved there on a miss (genesis is expensive)."""
    from jaxdem import io

    if n_particles is not None:
        d_min_m = None
    elif not (d_min_m is not None and d_min_m > 0 and math.isfinite(d_min_m)):
        raise ValueError(f"D_min must be a finite number > 0, got {d_min_m} m")
    path = Path(cache) / f"{box_name(size_m, d_min_m, seed, n_particles)}.h5"
    if path.is_file():
        return io.load_sample(path)
    s = genesis.generate(n_particles=n_particles, d_min=d_min_m, size=tuple(size_m), seed=seed, verbose=verbose)
    io.save_sample(path, s)
    return s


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


def mid_joint(sample: Sample):
    """The horizontal persistent joint (dip 0) through the box centre, as a
    ``criteria.joints.JointSet`` of one plane."""
    from criteria.joints import JointSet

    h = float(sample.box_hi[2] - sample.box_lo[2])
    return JointSet(0.0, 0.0, spacing_m=h, count=1)


@dataclass
class JointTestResult:
    """A finished (or stopped) joint test: summary (user units), rows per stage (SI), file."""

    test: str
    summary: dict
    rows: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    path: Path | None = None


def _check_positive(name: str, value, where: str = "") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}{where} must be a number, got {value!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise ValueError(f"{name}{where} must be a finite number > 0, got {value!r}")
    return v


class _Rows:
    """Collects one stage's rows and appends them to the result file as they come."""

    def __init__(self, rf, stage: str):
        self.rf, self.stage, self.data = rf, stage, {}

    def add(self, row: dict):
        for k, v in row.items():
            self.data.setdefault(k, []).append(v)
        if self.rf is not None:
            self.rf.rows(self.stage, {k: np.asarray([v]) for k, v in row.items()})

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.data.items()}


def shear_grips(sample: Sample, joint_z: float, grip_gap: float, normal_force_N: float, params: MicroParams, dtype):
    """Rigid grips of the direct shear box: 0 = lower half (fixed), 1 = upper half (x
    prescribed, y held, z under the dead load ``normal_force_N`` pushing it onto the
    joint). Members: centres more than ``grip_gap`` x R_max from the joint plane."""
    from jaxdem.grips import make_grips

    z = np.asarray(sample.pos[:, 2]) - joint_z
    gap = grip_gap * float(np.max(sample.radius))
    member = np.full(sample.n_particles, -1)
    member[z < -gap] = 0
    member[z > gap] = 1
    mass = params.density * 4.0 / 3.0 * np.pi * np.asarray(sample.radius) ** 3
    prescribed = np.array([[True, True, True], [True, True, False]])
    load = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -normal_force_N]])
    return make_grips(member, mass, prescribed=prescribed, load=load, dtype=dtype), member


DEFAULT_SHEAR_RATE = 0.2  # m/s; docs/joints.md: halving it changed the peak by -0.34 %


def direct_shear(
    sample: Sample,
    params: MicroParams = MicroParams(),
    normal_MPa: float = 1.0,
    shear_displacement_m: float | None = None,
    shear_rate_m_per_s: float = DEFAULT_SHEAR_RATE,
    joint_sides_checking: bool = True,
    grip_gap: float = 1.5,
    dt_safety: float = 0.7,
    record_every: int | None = None,
    normal_max_steps: int = 100_000,
    dtype=jnp.float64,
    out: str | Path | None = None,
    progress: bool = False,
) -> JointTestResult:
    """Direct shear of a jointed cylinder (axis z, joint at mid-height) at constant
    normal stress ``normal_MPa`` (a dead load sigma_n A on the upper grip, A = pi D^2/4).

    Stage "normal": the load is applied and held until the normal force on the lower
    grip (the load cell: what crosses the joint) is within 1 % of it for 3 rows. Stage
    "shear": the upper grip moves at ``shear_rate_m_per_s`` in x until the shear
    displacement reaches
    ``shear_displacement_m`` (default 3 D_min, D_min = twice the smallest radius).
    ``joint_sides_checking``: see ``jaxdem.step.Joints``. Rows (SI): shear and normal
    displacement (m), shear and normal stress (Pa, nominal area), forces (N).
    Summary: peak and residual shear stress (MPa; residual = mean over the last 20 % of
    the displacement), secant shear stiffness at 50 % of the peak (GPa/m), dilation (mm).
    """
    from jaxdem.lab.protocols import ResultFile
    from jaxdem.lab.stages import Progress
    from jaxdem.run import run
    from jaxdem.timestep import critical_timestep

    sigma_n = _check_positive("normal stress", normal_MPa, " (MPa)") * 1e6
    rate = _check_positive("shear rate", shear_rate_m_per_s, " (m/s)")
    d_min = 2 * float(np.min(sample.radius))
    u_max = 3 * d_min if shear_displacement_m is None else _check_positive("shear displacement", shear_displacement_m, " (m)")
    _check_positive("grip gap", grip_gap, " (x R_max)")
    if not 0 < dt_safety <= 1:
        raise ValueError(f"timestep safety factor must be in (0, 1], got {dt_safety}")
    t0 = time.perf_counter()
    lo, hi = np.asarray(sample.box_lo), np.asarray(sample.box_hi)
    diameter = float(sample.report.get("cylinder_diameter_m", hi[0] - lo[0]))
    area = math.pi * diameter**2 / 4
    js = mid_joint(sample)
    joint_z = 0.5 * float(lo[2] + hi[2])
    state = genesis.to_state(sample, params, dtype, joint_sets=[js], joint_sides_checking=joint_sides_checking)
    bonds_removed = sample.n_bonds - int(state.bonds.i.shape[0])
    grips, member = shear_grips(sample, joint_z, grip_gap, sigma_n * area, params, dtype)
    state = state.replace(grips=grips, walls=state.walls.replace(active=jnp.zeros(6, bool)))
    dt = dt_safety * critical_timestep(state, params.model(1.0, dtype))
    model = params.model(dt, dtype)
    if record_every is None:  # ~400 rows over the shear
        record_every = int(max(10, min(2000, u_max / (rate * dt) / 400)))
    path = rf = None
    tag = "" if joint_sides_checking else "_noJSC"
    if out is not None:
        path = Path(out) / f"direct-shear_sn-{normal_MPa:g}_N{sample.n_particles}_seed{sample.seed}{tag}.h5"
        rf = ResultFile(path, {"test": "direct-shear", "normal_MPa": normal_MPa, "params": vars(params),
                                "sample": sample.report, "dt_s": dt, "shear_rate_m_per_s": rate,
                                "shear_displacement_m": u_max, "joint_sides_checking": bool(joint_sides_checking),
                                "grip_gap_R_max": grip_gap, "area_m2": area, "area": "nominal pi D^2 / 4"})
    prog = Progress(progress)
    rows: dict[str, _Rows] = {}
    ref = {"u": np.zeros(3)}

    def recorder(stage: str, stop):
        rows[stage] = r = _Rows(rf, stage)

        def callback(s, h):
            g = s.grips
            f = np.asarray(g.force)
            d = np.asarray(g.displacement)
            rel = d[1] - d[0] - ref["u"]
            # The load cell is on the fixed lower box (its reaction: what crosses the joint);
            # the moving grip's reaction also carries the free band's inertia when it starts.
            row = {"step": int(h["step"][-1]), "time_s": float(h["time"][-1]),
                   "shear_displacement_m": float(rel[0]), "normal_displacement_m": float(rel[2]),
                   "shear_force_N": float(f[0, 0]), "normal_force_N": float(-f[0, 2]),
                   "upper_shear_force_N": float(-f[1, 0]), "upper_normal_force_N": float(f[1, 2]),
                   "shear_stress_Pa": float(f[0, 0] / area), "normal_stress_Pa": float(-f[0, 2] / area),
                   "broken_tensile": int(h["broken_tensile"][-1]), "broken_shear": int(h["broken_shear"][-1]),
                   "unbalanced_ratio": float(np.median(h["unbalanced_ratio"]))}
            r.add(row)
            done, frac = stop(row)
            prog.update(stage, row["step"], frac)
            return done
        return callback

    held = {"n": 0}

    def normal_done(row):
        held["n"] = held["n"] + 1 if abs(row["normal_force_N"] - sigma_n * area) < 0.01 * sigma_n * area else 0
        return held["n"] >= 3, None

    state, _ = run(state, model, normal_max_steps, record_every=record_every, chunk_records=1,
                   callback=recorder("normal", normal_done))
    if held["n"] < 3:
        raise RuntimeError(f"direct shear: the normal load did not settle in {normal_max_steps} steps")
    # Stiffer joint contacts under load (K_n = B sigma) may lower the critical timestep.
    dt_crit = critical_timestep(state, model)
    if dt > dt_safety * dt_crit:
        dt = dt_safety * dt_crit
        model = params.model(dt, dtype)
    ref["u"] = np.asarray(state.grips.displacement[1] - state.grips.displacement[0])
    g = state.grips
    state = state.replace(grips=g.replace(velocity=g.velocity.at[1, 0].set(rate)))
    n_shear = int(math.ceil(u_max / (rate * dt))) + 2 * record_every

    def shear_done(row):
        return row["shear_displacement_m"] >= u_max, min(1.0, row["shear_displacement_m"] / u_max)

    state, _ = run(state, model, n_shear, record_every=record_every, chunk_records=1,
                   callback=recorder("shear", shear_done))
    prog.close()
    sh = rows["shear"].arrays()
    summary = shear_summary(sh, d_min)
    summary.update({
        "test": "direct-shear", "normal_MPa": float(normal_MPa), "particles": sample.n_particles,
        "diameter_mm": 1e3 * diameter, "height_mm": 1e3 * float(hi[2] - lo[2]), "d_min_mm": 1e3 * d_min,
        "area": "nominal pi D^2 / 4", "joint_sides_checking": bool(joint_sides_checking),
        "joint_dilation_deg": params.joint_dilation_deg, "joint_friction": params.joint_friction,
        "grip_particles": [int((member == 0).sum()), int((member == 1).sum())], "grip_gap_R_max": grip_gap,
        "bonds_removed": bonds_removed, "shear_rate_m_per_s": rate, "dt_s": dt,
        "steps": int(state.step), "wall_s": time.perf_counter() - t0,
        "result_file": str(path) if path else None,
    })
    if rf:
        rf.finish(summary)
    return JointTestResult("direct-shear", summary, {k: v.arrays() for k, v in rows.items()}, path)


def shear_summary(rows: dict[str, np.ndarray], d_min: float) -> dict:
    """Peak, residual, shear stiffness and dilation of a shear stage's rows (SI in)."""
    u = rows["shear_displacement_m"]
    tau = rows["shear_stress_Pa"]
    v = rows["normal_displacement_m"]
    if u.size < 3:
        raise ValueError(f"direct shear: only {u.size} rows recorded, too few to evaluate")
    k = int(np.argmax(tau))
    peak = float(tau[k])
    late = u >= 0.8 * u[-1]
    residual = float(np.mean(tau[late]))
    # Secant stiffness at 50 % of the peak: first crossing, linear interpolation.
    above = np.nonzero(tau >= 0.5 * peak)[0]
    j = int(above[0]) if above.size else 0
    if j > 0:
        u50 = u[j - 1] + (0.5 * peak - tau[j - 1]) * (u[j] - u[j - 1]) / (tau[j] - tau[j - 1])
    else:
        u50 = u[0]
    k_s = 0.5 * peak / u50 if u50 > 0 else float("nan")
    sig = rows["normal_stress_Pa"]
    return {
        "peak_shear_MPa": peak / 1e6, "shear_displacement_at_peak_mm": 1e3 * float(u[k]),
        "residual_shear_MPa": residual / 1e6,
        "peak_ratio": peak / float(np.mean(sig[: k + 1])) if k >= 0 else float("nan"),
        "residual_ratio": residual / float(np.mean(sig[late])),
        "shear_stiffness_GPa_per_m": k_s / 1e9,
        "shear_stiffness_definition": "secant tau / u at 50 % of the peak shear stress",
        "dilation_mm": 1e3 * float(v[-1]), "max_shear_displacement_mm": 1e3 * float(u[-1]),
        "max_shear_displacement_D_min": float(u[-1] / d_min),
        "dilation_per_slip": float((v[-1] - v[k]) / (u[-1] - u[k])) if u[-1] > u[k] else float("nan"),
    }


def fit_friction(normal_MPa, peak_MPa) -> dict:
    """Coulomb fit tau_peak = c + sigma_n tan(phi) by least squares (two or more normal
    stresses): friction_deg, cohesion_MPa, r2. With one normal stress: the secant angle
    atan(tau / sigma_n) (cohesion taken as 0), ``friction_method`` says which."""
    s = np.asarray(normal_MPa, float).ravel()
    t = np.asarray(peak_MPa, float).ravel()
    if s.size != t.size or s.size == 0:
        raise ValueError(f"fit_friction: need equal, non-empty normal and peak lists, got {s.size} and {t.size}")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(t)) and np.all(s > 0)):
        raise ValueError(f"fit_friction: normal stresses must be finite and > 0 and peaks finite, got {s}, {t}")
    if np.unique(s).size < 2:
        phi = float(np.degrees(np.arctan(np.mean(t / s))))
        return {"friction_deg": phi, "cohesion_MPa": 0.0, "r2": None,
                "friction_method": "secant atan(peak / normal) at one normal stress (cohesion 0)"}
    slope, c = np.polyfit(s, t, 1)
    pred = c + slope * s
    ss = float(np.sum((t - t.mean()) ** 2))
    r2 = 1 - float(np.sum((t - pred) ** 2)) / ss if ss > 0 else 1.0
    return {"friction_deg": float(np.degrees(np.arctan(slope))), "cohesion_MPa": float(c), "r2": r2,
            "friction_method": f"least-squares Coulomb line through {s.size} normal stresses"}


DEFAULT_NORMAL_RATE = 0.1    # 1/s axial strain rate of the platens (the lab tests' default)
DEFAULT_NORMAL_MAX_MPA = 2.0  # loading stops here (or where the intact cylinder fails, if below)


def _platen_loading(state, model, rate, max_stress, area, stage, rf, prog, max_steps, record_every,
                    strain_limit: float = 0.02):
    """Close the z platens at ``rate`` (1/s), lateral faces free, until the axial stress
    (mean z wall force / ``area``) reaches ``max_stress`` (Pa), the rock fails (stress
    back below 80 % of its maximum once bonds have broken) or the axial strain passes
    ``strain_limit``.
    Returns (state, rows, ended_by)."""
    from jaxdem.lab.stages import Equilibrium, Stage, WallMode, apply_stage_walls
    from jaxdem.run import run

    F, V = WallMode.FREE, WallMode.VELOCITY
    state = apply_stage_walls(state, Stage(stage, (F, F, V), strain_rate=(0, 0, rate), end=Equilibrium(),
                                           reset_strain=True))
    w0 = np.asarray(state.walls.position)
    length = float(w0[5] - w0[4])
    r = _Rows(rf, stage)
    info = {"max": 0.0, "ended_by": "max_steps"}

    def callback(s, h):
        w = np.asarray(s.walls.position)
        f = np.asarray(s.walls.force)
        sig = 0.5 * (f[4] + f[5]) / area
        delta = float(length - (w[5] - w[4]))
        row = {"step": int(h["step"][-1]), "time_s": float(h["time"][-1]), "axial_stress_Pa": float(sig),
               "axial_displacement_m": delta,
               "broken_tensile": int(h["broken_tensile"][-1]), "broken_shear": int(h["broken_shear"][-1]),
               "unbalanced_ratio": float(np.median(h["unbalanced_ratio"]))}
        r.add(row)
        info["max"] = max(info["max"], sig)
        prog.update(stage, row["step"], min(1.0, max(sig, 0.0) / max_stress))
        # Failure: a drop to 80 % of the maximum after bonds have broken (as ``PostPeak``);
        # a drop without cracking is seating noise (measured: at 1/s on the 100 mm cylinder).
        cracks = row["broken_tensile"] + row["broken_shear"]
        info.setdefault("cracks0", cracks)
        failed = cracks > info["cracks0"] and info["max"] > 0.25 * max_stress and sig < 0.8 * info["max"]
        for why, hit in (("max_stress", sig >= max_stress), ("failure", failed),
                         ("strain_limit", delta / length > strain_limit)):
            if hit:
                info["ended_by"] = why
                return True
        return False

    state, _ = run(state, model, max_steps, record_every=record_every, chunk_records=1, callback=callback)
    rows = r.arrays()
    if rows.get("axial_stress_Pa", np.zeros(0)).size < 3:
        raise RuntimeError(f"joint normal test ({stage}): fewer than 3 rows recorded")
    return state, rows, info["ended_by"]


def closure_curve(intact: dict, jointed: dict, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Joint closure against axial stress: delta_jointed(sigma) - delta_intact(sigma) at
    equal stress (linear interpolation on each curve's rising envelope). Returns
    (sigma (n,) Pa, closure (n,) m) on a grid from 0 up to the lower of the two maxima;
    closure is the platen displacement difference (its zero is the unloaded state)."""
    def envelope(rows):
        s = np.asarray(rows["axial_stress_Pa"], float)
        d = np.asarray(rows["axial_displacement_m"], float)
        s = np.concatenate([[0.0], s])
        d = np.concatenate([[0.0], d])
        keep = s > np.maximum.accumulate(np.concatenate([[-np.inf], s[:-1]]))  # strictly rising rows
        return s[keep], d[keep]

    si, di = envelope(intact)
    sj, dj = envelope(jointed)
    top = min(si[-1], sj[-1])
    sigma = np.linspace(0.0, top, n + 1)[1:]
    return sigma, np.interp(sigma, sj, dj) - np.interp(sigma, si, di)


def fit_B(sigma, closure, lo_Pa: float, hi_Pa: float) -> dict:
    """K_n = d sigma / d closure = B sigma, i.e. ln sigma = a + B closure: least-squares
    slope over lo_Pa <= sigma <= hi_Pa. Returns B_per_mm, r2, the range (MPa) and the
    points used."""
    s = np.asarray(sigma, float)
    c = np.asarray(closure, float)
    use = (s >= lo_Pa) & (s <= hi_Pa) & (s > 0)
    if use.sum() < 3:
        raise ValueError(f"fit_B: fewer than 3 points between {lo_Pa / 1e6} and {hi_Pa / 1e6} MPa")
    y = np.log(s[use])
    x = c[use]
    if np.ptp(x) <= 0:
        raise ValueError("fit_B: the closure does not change over the fit range (no joint response)")
    b, a = np.polyfit(x, y, 1)
    pred = a + b * x
    ss = float(np.sum((y - y.mean()) ** 2))
    r2 = 1 - float(np.sum((y - pred) ** 2)) / ss if ss > 0 else 1.0
    return {"B_per_mm": float(b) / 1e3, "r2": r2, "fit_range_MPa": [lo_Pa / 1e6, hi_Pa / 1e6], "fit_points": int(use.sum())}


def joint_normal(
    sample: Sample,
    params: MicroParams = MicroParams(),
    max_stress_MPa: float = DEFAULT_NORMAL_MAX_MPA,
    strain_rate: float = DEFAULT_NORMAL_RATE,
    fit_range: tuple[float, float] = (0.3, 1.0),
    joint_sides_checking: bool = True,
    dt_safety: float = 0.5,
    record_every: int | None = None,
    max_steps: int = 400_000,
    dtype=jnp.float64,
    out: str | Path | None = None,
    progress: bool = False,
) -> JointTestResult:
    """Joint normal stiffness test on a cylinder (axis z): platen loading to
    ``max_stress_MPa`` (or its failure) of the intact cylinder, then of the same cylinder
    with the mid-height joint up to the stress the intact one reached; closure(sigma) from ``closure_curve``; B from ``fit_B`` over
    ``fit_range`` (fractions of the top stress reached by both). Stresses on the nominal
    area pi D^2 / 4. The same timestep runs both (the smaller of the two safe ones)."""
    from jaxdem.lab.protocols import ResultFile
    from jaxdem.lab.stages import Progress
    from jaxdem.timestep import critical_timestep

    top = _check_positive("maximum stress", max_stress_MPa, " (MPa)") * 1e6
    rate = _check_positive("strain rate", strain_rate, " (1/s)")
    lo_f, hi_f = (float(x) for x in fit_range)
    if not 0 <= lo_f < hi_f <= 1:
        raise ValueError(f"fit_range must be fractions 0 <= lo < hi <= 1 of the top stress, got {fit_range}")
    t0 = time.perf_counter()
    lo, hi = np.asarray(sample.box_lo), np.asarray(sample.box_hi)
    diameter = float(sample.report.get("cylinder_diameter_m", hi[0] - lo[0]))
    area = math.pi * diameter**2 / 4
    from jaxdem import joints as joints_mod

    jointed = genesis.to_state(sample, params, dtype, joint_sets=[mid_joint(sample)],
                               joint_sides_checking=joint_sides_checking)
    # The intact run carries one joint plane far above the sample: no pair crosses it, no
    # bond is removed (the physics of the intact cylinder), and both runs share one
    # compiled step (same pytree, same shapes).
    far = np.array([[0.0, 0.0, float(hi[2]) + 10.0 * float(hi[2] - lo[2])]])
    intact, removed = joints_mod.install(genesis.to_state(sample, params, dtype),
                                         (np.array([[0.0, 0.0, 1.0]]), far), checking=joint_sides_checking)
    if removed:
        raise RuntimeError(f"joint normal test: the far plane removed {removed} bonds (sample outside its box?)")
    dt = dt_safety * min(critical_timestep(s, params.model(1.0, dtype)) for s in (intact, jointed))
    model = params.model(dt, dtype)
    if record_every is None:  # ~300 rows to the top stress (the rock's E ~ 1 GPa)
        record_every = int(max(10, min(2000, top / 1e9 / (rate * dt) / 300)))
    path = rf = None
    if out is not None:
        path = Path(out) / f"joint-normal_max-{max_stress_MPa:g}_N{sample.n_particles}_seed{sample.seed}.h5"
        rf = ResultFile(path, {"test": "joint-normal", "max_stress_MPa": max_stress_MPa, "params": vars(params),
                                "sample": sample.report, "dt_s": dt, "strain_rate_per_s": rate,
                                "joint_sides_checking": bool(joint_sides_checking), "area_m2": area,
                                "area": "nominal pi D^2 / 4"})
    prog = Progress(progress)
    _, ri, end_i = _platen_loading(intact, model, rate, top, area, "intact", rf, prog, max_steps, record_every)
    # The jointed run goes up to what the intact cylinder reached (it may fail first).
    top_j = min(top, float(np.max(ri["axial_stress_Pa"])))
    _, rj, end_j = _platen_loading(jointed, model, rate, top_j, area, "jointed", rf, prog, max_steps, record_every)
    prog.close()
    sigma, closure = closure_curve(ri, rj)
    closure = closure - closure[0]
    fit = fit_B(sigma, closure, lo_f * sigma[-1], hi_f * sigma[-1])
    if rf:
        rf.rows("closure", {"axial_stress_Pa": sigma, "closure_m": closure})
    summary = {
        "test": "joint-normal", **fit, "B_paper_per_mm": params.joint_B / 1e3,
        "K_n_at_top_GPa_per_m": fit["B_per_mm"] * 1e3 * sigma[-1] / 1e9,
        "closure_at_top_mm": 1e3 * float(closure[-1]), "top_stress_MPa": float(sigma[-1] / 1e6),
        "particles": sample.n_particles, "diameter_mm": 1e3 * diameter, "height_mm": 1e3 * float(hi[2] - lo[2]),
        "d_min_mm": 2e3 * float(np.min(sample.radius)), "area": "nominal pi D^2 / 4",
        "closure_definition": "platen displacement jointed minus intact at equal axial stress, from the first grid stress",
        "intact_ended_by": end_i, "jointed_ended_by": end_j,
        "cracks_intact": int(ri["broken_tensile"][-1] + ri["broken_shear"][-1]),
        "cracks_jointed": int(rj["broken_tensile"][-1] + rj["broken_shear"][-1]),
        "strain_rate_per_s": rate, "dt_s": dt, "steps": int(ri["step"][-1] + rj["step"][-1]),
        "wall_s": time.perf_counter() - t0, "result_file": str(path) if path else None,
    }
    if rf:
        rf.finish(summary)
    return JointTestResult("joint-normal", summary, {"intact": ri, "jointed": rj,
                                                      "closure": {"axial_stress_Pa": sigma, "closure_m": closure}}, path)


def plot_direct_shear(result: JointTestResult, path) -> Path:
    """Shear stress and normal displacement against shear displacement (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdem.lab.plots import save_figure

    r = result.rows["shear"]
    s = result.summary
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.6))
    u = 1e3 * r["shear_displacement_m"]
    a.plot(u, r["shear_stress_Pa"] / 1e6)
    a.axhline(s["joint_friction"] * s["normal_MPa"], ls=":", c="k", lw=0.8, label=r"$\mu_J \sigma_n$")
    a.set(xlabel="shear displacement (mm)", ylabel="shear stress (MPa)",
          title=f"direct shear, $\\sigma_n$ = {s['normal_MPa']:g} MPa")
    a.legend()
    b.plot(u, 1e3 * r["normal_displacement_m"])
    b.set(xlabel="shear displacement (mm)", ylabel="normal displacement (mm, + dilation)")
    return save_figure(fig, path)


def plot_joint_normal(result: JointTestResult, path) -> Path:
    """Axial stress against joint closure, linear and log stress (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxdem.lab.plots import save_figure

    c = result.rows["closure"]
    s = result.summary
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.6))
    x = 1e3 * c["closure_m"]
    a.plot(x, c["axial_stress_Pa"] / 1e6)
    a.set(xlabel="joint closure (mm)", ylabel="normal stress (MPa)", title="joint normal stiffness test")
    b.semilogy(x, c["axial_stress_Pa"] / 1e6)
    b.set(xlabel="joint closure (mm)", ylabel="normal stress (MPa, log)",
          title=f"B = {s['B_per_mm']:.3g} /mm (R$^2$ {s['r2']:.3f})")
    return save_figure(fig, path)
