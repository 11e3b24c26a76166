"""The joint normal stiffness test (docs/model.md §6, §9).

A cylinder (``samples.cylinder_sample`` of a ``samples.NORMAL_SIZE_M`` box) between z
platens closing at a strain rate, lateral faces free; run intact and jointed (the
mid-height joint, ``samples.mid_joint``) on the same particles; closure(sigma) =
delta_jointed(sigma) - delta_intact(sigma) (platen displacements at equal axial stress);
K_n = d sigma / d closure = B sigma, so ln sigma is linear in closure with slope B
(``measure.fit_B``). Each run is one platen stage on the stage runner, ended by the top
stress, the rock's failure or a strain limit.
"""
from __future__ import annotations

import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxdem import genesis
from jaxdem.scene import install_joints
from jaxdem.sample import Sample
from jaxdem.lab import measure, plots
from jaxdem.lab.direct_shear import check_positive, cli_cylinder
from jaxdem.lab.compression import sample_digest
from jaxdem.lab.results import JointTestResult, ResultFile
from jaxdem.provenance import dumps, run_key
from jaxdem.lab.samples import NORMAL_SIZE_M, cylinder_geometry, mid_joint
from jaxdem.lab.stages import AnyOf, PostPeak, Progress, Reach, Stage, WallMode, run_stage
from jaxdem.params import MicroParams
from jaxdem.timestep import TimestepRule, critical_timestep

KIND = "joint-normal"
DEFAULT_NORMAL_RATE = 0.1    # 1/s axial strain rate of the platens (the lab tests' default)
DEFAULT_NORMAL_MAX_MPA = 2.0  # loading stops here (or where the intact cylinder fails, if below)
LOADING_ROWS = 300  # default history rows up to the top stress
ROCK_E_PA = 1e9  # the rock's modulus, order of magnitude: the strain at the top stress for the row interval


class PlatenRows:
    """The probe of a platen loading: axial stress (mean z wall force / ``area``) and the
    platens' displacement from the stage start; PostPeak load and strain: that stress and
    displacement / initial length."""

    def __init__(self, state, stage: Stage, pos_ref, area: float):
        w0 = np.asarray(state.walls.position)
        self.length = float(w0[5] - w0[4])
        self.area = area

    def row(self, s, h) -> dict:
        w = np.asarray(s.walls.position)
        f = np.asarray(s.walls.force)
        return {"step": int(h["step"][-1]), "time_s": float(h["time"][-1]),
                "axial_stress_Pa": float(0.5 * (f[4] + f[5]) / self.area),
                "axial_displacement_m": float(self.length - (w[5] - w[4])),
                "broken_tensile": int(h["broken_tensile"][-1]), "broken_shear": int(h["broken_shear"][-1]),
                "unbalanced_ratio": float(np.median(h["unbalanced_ratio"]))}

    def load_strain(self, row: dict, end: PostPeak) -> tuple[float, float]:
        return row["axial_stress_Pa"], row["axial_displacement_m"] / self.length


def platen_stage(name: str, rate: float, max_stress: float, area: float, max_steps: int,
                 strain_limit: float = 0.02) -> Stage:
    """Close the z platens at ``rate`` (1/s), lateral faces free, until the axial stress
    reaches ``max_stress`` (Pa, reason "max_stress"), the rock fails (reason "failure":
    the stress back below 80 % of its maximum once bonds have broken, the maximum above
    25 % of ``max_stress``; a drop without cracking is seating noise) or the axial strain
    passes ``strain_limit`` (reason "strain_limit")."""
    F, V = WallMode.FREE, WallMode.VELOCITY
    end = AnyOf((Reach("axial_stress_Pa", max_stress, "max_stress"),
                 PostPeak(drop_to=0.8, strain_limit=strain_limit, min_peak_Pa=0.25 * max_stress)))
    return Stage(name, (F, F, V), strain_rate=(0, 0, rate), end=end, max_steps=max_steps, reset_strain=True,
                 probe=lambda s, stage, pos_ref: PlatenRows(s, stage, pos_ref, area))


def _platen_loading(state, model, stage: Stage, rf, prog, record_every, timestep: TimestepRule):
    state, res = run_stage(state, model, stage, None, record_every, 1, prog, result_file=rf, timestep=timestep)
    if res.rows.get("axial_stress_Pa", np.zeros(0)).size < 3:
        raise RuntimeError(f"joint normal test ({stage.name}): fewer than 3 rows recorded")
    return state, res.rows, res.reason if res.ended_by == "criterion" else "max_steps"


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
    strain_limit: float = 0.02,
    dtype=jnp.float64,
    out: str | Path | None = None,
    progress: bool = False,
) -> JointTestResult:
    """Joint normal stiffness test on a cylinder (axis z): platen loading to
    ``max_stress_MPa`` (or its failure) of the intact cylinder, then of the same cylinder
    with the mid-height joint up to the stress the intact one reached; closure(sigma)
    from ``closure_curve``; B from ``measure.fit_B`` over ``fit_range`` (fractions of the
    top stress reached by both). Stresses on the nominal area pi D^2 / 4. The same
    timestep runs both (the smaller of the two safe ones). ``strain_limit``: a run also
    ends once the platens have closed by this fraction of the height (a soft joint, small
    B, closes by millimetres before it carries the top stress)."""
    top = check_positive("maximum stress", max_stress_MPa, " (MPa)") * 1e6
    check_positive("strain limit", strain_limit, "")
    rate = check_positive("strain rate", strain_rate, " (1/s)")
    lo_f, hi_f = (float(x) for x in fit_range)
    if not 0 <= lo_f < hi_f <= 1:
        raise ValueError(f"fit_range must be fractions 0 <= lo < hi <= 1 of the top stress, got {fit_range}")
    t0 = time.perf_counter()
    lo, hi = np.asarray(sample.box_lo), np.asarray(sample.box_hi)
    diameter, area = cylinder_geometry(sample)
    jointed = genesis.to_state(sample, params, dtype, joint_sets=[mid_joint(sample)],
                               joint_sides_checking=joint_sides_checking)
    # The intact run carries one joint plane far above the sample: no pair crosses it, no
    # bond is removed (the physics of the intact cylinder), and both runs share one
    # compiled step (same pytree, same shapes).
    far = np.array([[0.0, 0.0, float(hi[2]) + 10.0 * float(hi[2] - lo[2])]])
    intact, removed = install_joints(genesis.to_state(sample, params, dtype),
                                     (np.array([[0.0, 0.0, 1.0]]), far), checking=joint_sides_checking)
    if removed:
        raise RuntimeError(f"joint normal test: the far plane removed {removed} bonds (sample outside its box?)")
    dt = dt_safety * min(critical_timestep(s, params.model(1.0, dtype)) for s in (intact, jointed))
    model = params.model(dt, dtype)
    # The joint stiffens as B sigma_n under load: dt follows the critical timestep down.
    rule = TimestepRule(dt_safety)
    if record_every is None:
        record_every = measure.record_interval(top / ROCK_E_PA / (rate * dt), LOADING_ROWS)
    path = rf = None
    if out is not None:
        settings = {"test": KIND, "max_stress_MPa": float(max_stress_MPa), "params": params.as_settings(),
                    "particles": sample.n_particles, "seed": sample.seed, "sample_sha256": sample_digest(sample),
                    "strain_rate_per_s": rate, "fit_range": [lo_f, hi_f], "dt_safety": dt_safety,
                    "joint_sides_checking": bool(joint_sides_checking), "record_every": record_every,
                    "max_steps": max_steps, "dtype": jnp.dtype(dtype).name}
        key = run_key(settings)
        path = Path(out) / f"joint-normal_max-{max_stress_MPa:g}_N{sample.n_particles}_seed{sample.seed}_{key}.h5"
        rf = ResultFile(path, key=key, settings=settings, checkpoint_s=None, attrs={"test": KIND, "max_stress_MPa": max_stress_MPa, "params": params.as_settings(),
                               "sample": sample.report, "dt_s": dt, "strain_rate_per_s": rate,
                               "joint_sides_checking": bool(joint_sides_checking), "area_m2": area,
                               "area": "nominal pi D^2 / 4"})
    prog = Progress(progress)
    _, ri, end_i = _platen_loading(intact, model, platen_stage("intact", rate, top, area, max_steps, strain_limit),
                                   rf, prog, record_every, rule)
    # The jointed run goes up to what the intact cylinder reached (it may fail first).
    top_j = min(top, float(np.max(ri["axial_stress_Pa"])))
    _, rj, end_j = _platen_loading(jointed, model,
                                   platen_stage("jointed", rate, top_j, area, max_steps, strain_limit),
                                   rf, prog, record_every, rule)
    prog.close()
    sigma, closure = closure_curve(ri, rj)
    closure = closure - closure[0]
    fit = measure.fit_B(sigma, closure, lo_f * sigma[-1], hi_f * sigma[-1])
    if rf:
        rf.rows("closure", {"axial_stress_Pa": sigma, "closure_m": closure})
    summary = {
        "test": KIND, **fit, "B_paper_per_mm": params.joint_B / 1e3,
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
    return JointTestResult(KIND, summary, {"intact": ri, "jointed": rj,
                                           "closure": {"axial_stress_Pa": sigma, "closure_m": closure}}, path)


# --- command line (``python -m jaxdem test joint-normal``) --------------------------------

def cli(args, params: MicroParams, dtype, out: Path) -> int:
    cyl = cli_cylinder(args, NORMAL_SIZE_M)
    kw = {"joint_sides_checking": not args.no_jsc, "dtype": dtype, "out": out, "progress": not args.json}
    if args.rate:
        kw["strain_rate"] = args.rate
    if args.max_stress:
        kw["max_stress_MPa"] = args.max_stress
    r = joint_normal(cyl, params, **kw)
    plots.plot(r, out / f"{r.path.stem}.png")
    if args.json:
        print(dumps(r.summary))
    else:
        s = r.summary
        print(f"joint normal: B {s['B_per_mm']:.3g} 1/mm (R^2 {s['r2']:.4f} over {s['fit_range_MPa'][0]:.2f}-"
              f"{s['fit_range_MPa'][1]:.2f} MPa), closure {s['closure_at_top_mm']:.4f} mm at "
              f"{s['top_stress_MPa']:.2f} MPa -> {s['result_file']}")
    return 0
