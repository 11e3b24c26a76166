"""Direct shear of a jointed cylinder at constant normal stress (docs/model.md §6, §9).

Sample: a bonded box (``samples.cached_box``, ``samples.SHEAR_SIZE_M``) cut into a
cylinder of axis z (``samples.cylinder_sample``), with one horizontal persistent joint
(dip 0) through mid-height (``samples.mid_joint``). The particles of the lower half whose
centres lie more than ``grip_gap`` x R_max from the joint form a fixed rigid grip; those
of the upper half form a grip moved at a prescribed x velocity (the shear), held in y,
and force-controlled in z under the dead load sigma_n A (``jaxdem.grips``). The bonded
rock between each grip and the joint stays free. Walls are inactive. Stresses use the
nominal area A = pi D^2 / 4 (so tau / sigma_n is the force ratio; the overlapped area
shrinks with the shear displacement u, both stresses alike). Shear displacement u: the
upper grip's x displacement; normal displacement: its z displacement (positive =
dilation, the joint opening).

Two stages on the stage runner: "normal" (the load applied and held until the normal
force on the lower grip is within 1 % of it for 3 rows) and "shear" (the upper grip
moves in x until the shear displacement is reached).
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxdem import genesis
from jaxdem.sample import Sample
from jaxdem.grips import make_grips
from jaxdem.lab import measure, plots
from jaxdem.lab.compression import sample_digest
from jaxdem.lab.results import JointTestResult, ResultFile
from jaxdem.provenance import dumps, run_key
from jaxdem.lab.samples import (DEFAULT_D_MIN_M, SAMPLE_CACHE, SHEAR_SIZE_M, cached_cylinder, cylinder_geometry,
                                mid_joint)
from jaxdem.lab.stages import Hold, NoEquilibrium, Progress, Reach, Stage, run_stage
from jaxdem.params import MicroParams
from jaxdem.timestep import TimestepRule, critical_timestep, limit_timestep

KIND = "direct-shear"
DEFAULT_SHEAR_RATE = 0.2  # m/s; the rate study is in docs/joints.md
SHEAR_ROWS = 400  # default history rows over the shear


def check_positive(name: str, value, where: str = "") -> float:
    """``value`` as a float if it is a finite number > 0, else ValueError naming it."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}{where} must be a number, got {value!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise ValueError(f"{name}{where} must be a finite number > 0, got {value!r}")
    return v


def shear_grips(sample: Sample, joint_z: float, grip_gap: float, normal_force_N: float, params: MicroParams, dtype):
    """Rigid grips of the direct shear box: 0 = lower half (fixed), 1 = upper half (x
    prescribed, y held, z under the dead load ``normal_force_N`` pushing it onto the
    joint). Members: centres more than ``grip_gap`` x R_max from the joint plane."""
    z = np.asarray(sample.pos[:, 2]) - joint_z
    gap = grip_gap * float(np.max(sample.radius))
    member = np.full(sample.n_particles, -1)
    member[z < -gap] = 0
    member[z > gap] = 1
    mass = params.density * 4.0 / 3.0 * np.pi * np.asarray(sample.radius) ** 3
    prescribed = np.array([[True, True, True], [True, True, False]])
    load = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -normal_force_N]])
    return make_grips(member, mass, prescribed=prescribed, load=load, dtype=dtype), member


class GripRows:
    """The probe of the shear box: the upper grip's displacement relative to the lower
    one (from the stage start if it resets strain), the forces on both grips and the
    stresses on the nominal area. The load cell is on the fixed lower box (its reaction:
    what crosses the joint); the moving grip's reaction also carries the free band's
    inertia when it starts."""

    def __init__(self, state, stage: Stage, pos_ref, area: float):
        self.area = area
        g = state.grips
        self.ref = np.asarray(g.displacement[1] - g.displacement[0]) if stage.reset_strain else np.zeros(3)

    def row(self, s, h) -> dict:
        f = np.asarray(s.grips.force)
        d = np.asarray(s.grips.displacement)
        rel = d[1] - d[0] - self.ref
        area = self.area
        return {"step": int(h["step"][-1]), "time_s": float(h["time"][-1]),
                "shear_displacement_m": float(rel[0]), "normal_displacement_m": float(rel[2]),
                "shear_force_N": float(f[0, 0]), "normal_force_N": float(-f[0, 2]),
                "upper_shear_force_N": float(-f[1, 0]), "upper_normal_force_N": float(f[1, 2]),
                "shear_stress_Pa": float(f[0, 0] / area), "normal_stress_Pa": float(-f[0, 2] / area),
                "broken_tensile": int(h["broken_tensile"][-1]), "broken_shear": int(h["broken_shear"][-1]),
                "unbalanced_ratio": float(np.median(h["unbalanced_ratio"]))}


def summary(rows: dict[str, np.ndarray], d_min: float) -> dict:
    """Peak, residual, shear stiffness and dilation of a shear stage's rows (SI in)."""
    u = rows["shear_displacement_m"]
    tau = rows["shear_stress_Pa"]
    v = rows["normal_displacement_m"]
    if u.size < 3:
        raise ValueError(f"direct shear: only {u.size} rows recorded, too few to evaluate")
    k, peak = measure.peak(tau)
    late = u >= 0.8 * u[-1]
    residual = float(np.mean(tau[late]))
    _, u50 = measure.crossing(tau, u, 0.5)  # secant stiffness at 50 % of the peak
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
    displacement reaches ``shear_displacement_m`` (default 3 D_min, D_min = twice the
    smallest radius). ``joint_sides_checking``: see ``jaxdem.joints.Joints``. Rows (SI):
    shear and normal displacement (m), shear and normal stress (Pa, nominal area), forces
    (N). Summary: peak and residual shear stress (MPa; residual = mean over the last 20 %
    of the displacement), secant shear stiffness at 50 % of the peak (GPa/m), dilation (mm).
    """
    sigma_n = check_positive("normal stress", normal_MPa, " (MPa)") * 1e6
    rate = check_positive("shear rate", shear_rate_m_per_s, " (m/s)")
    d_min = 2 * float(np.min(sample.radius))
    u_max = 3 * d_min if shear_displacement_m is None else check_positive("shear displacement", shear_displacement_m, " (m)")
    check_positive("grip gap", grip_gap, " (x R_max)")
    if not 0 < dt_safety <= 1:
        raise ValueError(f"timestep safety factor must be in (0, 1], got {dt_safety}")
    t0 = time.perf_counter()
    lo, hi = np.asarray(sample.box_lo), np.asarray(sample.box_hi)
    diameter, area = cylinder_geometry(sample)
    js = mid_joint(sample)
    joint_z = 0.5 * float(lo[2] + hi[2])
    state = genesis.to_state(sample, params, dtype, joint_sets=[js], joint_sides_checking=joint_sides_checking)
    bonds_removed = sample.n_bonds - int(state.bonds.i.shape[0])
    grips, member = shear_grips(sample, joint_z, grip_gap, sigma_n * area, params, dtype)
    state = state.replace(grips=grips, walls=state.walls.replace(active=jnp.zeros(6, bool)))
    dt = dt_safety * critical_timestep(state, params.model(1.0, dtype))
    model = params.model(dt, dtype)
    if record_every is None:
        record_every = measure.record_interval(u_max / (rate * dt), SHEAR_ROWS)
    path = rf = None
    tag = "" if joint_sides_checking else "_noJSC"
    if out is not None:
        settings = {"test": KIND, "normal_MPa": float(normal_MPa), "params": params.as_settings(),
                    "particles": sample.n_particles, "seed": sample.seed, "sample_sha256": sample_digest(sample),
                    "shear_rate_m_per_s": rate, "shear_displacement_m": u_max, "grip_gap": grip_gap,
                    "joint_sides_checking": bool(joint_sides_checking), "dt_safety": dt_safety,
                    "record_every": record_every, "normal_max_steps": normal_max_steps, "dtype": jnp.dtype(dtype).name}
        key = run_key(settings)
        path = Path(out) / f"direct-shear_sn-{normal_MPa:g}_N{sample.n_particles}_seed{sample.seed}{tag}_{key}.h5"
        rf = ResultFile(path, key=key, settings=settings, checkpoint_s=None, attrs={"test": KIND, "normal_MPa": normal_MPa, "params": params.as_settings(),
                               "sample": sample.report, "dt_s": dt, "shear_rate_m_per_s": rate,
                               "shear_displacement_m": u_max, "joint_sides_checking": bool(joint_sides_checking),
                               "grip_gap_R_max": grip_gap, "area_m2": area, "area": "nominal pi D^2 / 4"})
    prog = Progress(progress)
    probe = lambda s, stage, pos_ref: GripRows(s, stage, pos_ref, area)  # noqa: E731
    normal = Stage("normal", None, end=Hold("normal_force_N", sigma_n * area, 0.01, 3), max_steps=normal_max_steps,
                   reset_strain=True, probe=probe)
    # Stiffer joint contacts under load (K_n = B sigma) lower the critical timestep: dt
    # follows it down between chunks, in both stages.
    rule = TimestepRule(dt_safety)
    state, res_n = run_stage(state, model, normal, None, record_every, 1, prog, result_file=rf, timestep=rule)
    if res_n.ended_by == "max_steps":
        raise NoEquilibrium(f"direct shear: the normal load did not settle in {normal_max_steps} steps")
    model, _ = limit_timestep(state, model, rule)
    dt = float(model.dt)
    g = state.grips
    state = state.replace(grips=g.replace(velocity=g.velocity.at[1, 0].set(rate)))
    shear = Stage("shear", None, end=Reach("shear_displacement_m", u_max),
                  max_steps=int(math.ceil(2 * u_max / (rate * dt))), reset_strain=True, probe=probe)  # room if dt falls
    state, res_s = run_stage(state, model, shear, None, record_every, 1, prog, result_file=rf, timestep=rule)
    prog.close()
    summary_ = summary(res_s.rows, d_min)
    summary_.update({
        "test": KIND, "normal_MPa": float(normal_MPa), "particles": sample.n_particles,
        "diameter_mm": 1e3 * diameter, "height_mm": 1e3 * float(hi[2] - lo[2]), "d_min_mm": 1e3 * d_min,
        "area": "nominal pi D^2 / 4", "joint_sides_checking": bool(joint_sides_checking),
        "joint_dilation_deg": params.joint_dilation_deg, "joint_friction": params.joint_friction,
        "grip_particles": [int((member == 0).sum()), int((member == 1).sum())], "grip_gap_R_max": grip_gap,
        "bonds_removed": bonds_removed, "shear_rate_m_per_s": rate, "dt_s": dt,
        "steps": int(state.step), "wall_s": time.perf_counter() - t0,
        "result_file": str(path) if path else None,
    })
    if rf:
        rf.finish(summary_)
    return JointTestResult(KIND, summary_, {"normal": res_n.rows, "shear": res_s.rows}, path)


# --- command line (``python -m jaxdem test direct-shear --normal MPa [MPa ...]``) ---------

def cli_check(args) -> None:
    """The checks of the joint tests' options (before any sample genesis)."""
    if args.kind == KIND and args.normal is None:
        raise ValueError("direct-shear needs --normal MPa [MPa ...] (normal stress on the joint)")
    if args.particles is not None and args.dmin is not None:
        raise ValueError("give --particles or --dmin, not both")


def cli_cylinder(args, size_m) -> Sample:
    """The jointed tests' cylinder of the command line's --dmin or --particles and --seed."""
    d_min = None if args.particles is not None else (args.dmin / 1e3 if args.dmin else DEFAULT_D_MIN_M)
    if not args.json:
        what = f"{args.particles} particles" if d_min is None else f"D_min {d_min * 1e3:g} mm"
        print(f"sample: {'x'.join(f'{1e3 * v:g}' for v in size_m)} mm box, {what}, seed {args.seed} "
              f"(cached in {SAMPLE_CACHE})", file=sys.stderr)
    return cached_cylinder(size_m, d_min, args.seed, n_particles=args.particles)


def cli(args, params: MicroParams, dtype, out: Path) -> int:
    cyl = cli_cylinder(args, SHEAR_SIZE_M)
    jsc = not args.no_jsc
    runs = []
    for sn in args.normal:
        kw = {"joint_sides_checking": jsc, "dtype": dtype, "out": out, "progress": not args.json}
        if args.shear_rate:
            kw["shear_rate_m_per_s"] = args.shear_rate / 1e3
        if args.displacement:
            kw["shear_displacement_m"] = args.displacement / 1e3
        r = direct_shear(cyl, params, sn, **kw)
        plots.plot(r, out / f"{r.path.stem}.png")
        runs.append(r.summary)
    fit = measure.fit_friction([r["normal_MPa"] for r in runs], [r["peak_shear_MPa"] for r in runs])
    res = {"test": KIND, **fit, "normal_MPa": [r["normal_MPa"] for r in runs],
           "peak_shear_MPa": [r["peak_shear_MPa"] for r in runs],
           "residual_shear_MPa": [r["residual_shear_MPa"] for r in runs],
           "shear_stiffness_GPa_per_m": [r["shear_stiffness_GPa_per_m"] for r in runs],
           "dilation_mm": [r["dilation_mm"] for r in runs],
           "particles": cyl.n_particles, "d_min_mm": runs[0]["d_min_mm"], "joint_sides_checking": jsc,
           "area": runs[0]["area"], "wall_s": sum(r["wall_s"] for r in runs),
           "result_file": [r["result_file"] for r in runs]}
    if args.json:
        print(dumps(res))
    else:
        for r in runs:
            print(f"sigma_n {r['normal_MPa']:g} MPa: peak {r['peak_shear_MPa']:.4f} MPa, residual "
                  f"{r['residual_shear_MPa']:.4f} MPa, K_s {r['shear_stiffness_GPa_per_m']:.3g} GPa/m, "
                  f"dilation {r['dilation_mm']:.3f} mm -> {r['result_file']}")
        print(f"friction angle {fit['friction_deg']:.2f} deg ({fit['friction_method']})")
    return 0
