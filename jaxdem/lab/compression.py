"""Compression tests on a bonded cube (docs/model.md §9), each a short list of loading stages.

    uniaxial:   axial loading, lateral faces free
    triaxial:   isotropic sigma_3; axial loading with the lateral faces servo-held at sigma_3
    polyaxial:  isotropic sigma_3; x held at sigma_3 while y and z rise to sigma_2; axial
                loading with x at sigma_3 and y at sigma_2
    biaxial:    isotropic sigma_3; x held at sigma_3, z loaded, y servo-controlled to
                the current sigma_z at every step (sigma_1 = sigma_2 whatever the anisotropy)

Strains are compression positive and measured from the start of the loading stage: the
axial strain from the platens, lateral strains from servo walls or, on free faces, from
the best affine fit of the particle displacements. E is the secant modulus of the
deviator stress at 50 % of its peak; nu = -d(lateral)/d(axial) between 30 % and 60 % of
the peak deviator.

``run`` is one test; ``prepare``, ``result_file`` and ``finish`` are the steps every
stage-table test shares (the Brazilian test uses them too).
"""
from __future__ import annotations

import dataclasses
import hashlib
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from criteria.fracture_tensor import fracture_tensor
from criteria.joints import parse_system
from jaxdem import genesis
from jaxdem.sample import Sample
from jaxdem.joints import as_joint_sets
from jaxdem.lab import measure, plots
from jaxdem.lab.results import CHECKPOINT_S, LabResult, NoResult, ResultFile, complete_summary
from jaxdem.lab.samples import SAMPLE_CACHE, cached_sample
from jaxdem.lab.stages import Equilibrium, PostPeak, Progress, RateSchedule, Stage, StageResult, WallMode, run_stages
from jaxdem.params import MicroParams
from jaxdem.provenance import dumps, run_key
from jaxdem.timestep import TimestepRule, critical_timestep

F, S, V = WallMode.FREE, WallMode.SERVO, WallMode.VELOCITY
DESCRIPTIONS = {  # the compression kinds (the registry's entries are made from these)
    "uniaxial": "axial loading, lateral faces free",
    "triaxial": "sigma_3 on the lateral faces, axial loading",
    "polyaxial": "sigma_3 on x, sigma_2 on y, axial loading",
    "biaxial": "sigma_3 on x, axial loading, sigma_y servo-held at the current sigma_z",
}
KINDS = tuple(DESCRIPTIONS)
DEFAULT_STRAIN_RATE = 0.1  # 1/s; see docs/lab_tests.md for the loading-rate study
ROWS_PER_PERCENT = 200  # default history rows per 1 % axial strain
# A loading stage also ends once sigma_1 has not risen by 1 % over 0.5 % axial strain: the
# peak of a block sliding on its joints, which breaks no bond (docs/model.md §9).
PLATEAU_STRAIN = 0.005


def check_loading(sigma3: float, sigma2: float, rate: float) -> None:
    """The checks every stage table makes on its stresses (Pa) and strain rate (1/s)."""
    if not (np.isfinite(sigma3) and np.isfinite(sigma2)) or sigma3 < 0:
        raise ValueError(f"sigma_3 must be finite and >= 0, got {sigma3 / 1e6} MPa")
    if sigma2 < sigma3:
        raise ValueError(f"sigma_2 ({sigma2 / 1e6} MPa) must be >= sigma_3 ({sigma3 / 1e6} MPa)")
    if not rate > 0:
        raise ValueError(f"strain rate must be positive, got {rate} 1/s")


def stages_for(kind: str, sigma3: float, sigma2: float, rate: float, drop_to: float, strain_limit: float,
               equilibrium: Equilibrium = Equilibrium(), schedule: RateSchedule | None = None) -> list[Stage]:
    """The loading stages of a compression test (stresses in Pa, compression positive);
    ``equilibrium``: the end of the stages that set the confinement; ``schedule``: the
    loading stage's ``RateSchedule`` (None: ``rate`` throughout)."""
    if kind not in KINDS:
        raise ValueError(f"unknown test {kind!r}; choose one of {', '.join(KINDS)}")
    check_loading(sigma3, sigma2, rate)
    post = PostPeak(axes=(2,), drop_to=drop_to, strain_limit=strain_limit, plateau_strain=PLATEAU_STRAIN)
    if kind == "uniaxial" or (kind == "triaxial" and sigma3 == 0):
        if sigma3 > 0 or sigma2 > 0:
            raise ValueError("a uniaxial test has sigma_2 = sigma_3 = 0")
        return [Stage("axial", (F, F, V), strain_rate=(0, 0, rate), end=post, reset_strain=True, schedule=schedule)]
    lateral_x = S if sigma3 > 0 else F
    iso = Stage("isotropic", (lateral_x, S, S) if sigma3 > 0 else (F, F, F), target_Pa=(sigma3,) * 3, end=equilibrium)
    stages = [iso] if sigma3 > 0 else []
    if kind == "triaxial":
        if sigma2 != sigma3:
            raise ValueError(f"a triaxial test has sigma_2 = sigma_3, got {sigma2 / 1e6} and {sigma3 / 1e6} MPa")
        stages.append(Stage("axial", (S, S, V), target_Pa=(sigma3, sigma3, 0), strain_rate=(0, 0, rate),
                            end=post, reset_strain=True))
    elif kind == "polyaxial":
        if sigma2 > sigma3:
            stages.append(Stage("raise_sigma2", (lateral_x, S, S), target_Pa=(sigma3, sigma2, sigma2), end=equilibrium))
        stages.append(Stage("axial", (lateral_x, S, V), target_Pa=(sigma3, sigma2, 0), strain_rate=(0, 0, rate),
                            end=post, reset_strain=True))
    elif kind == "biaxial":
        if sigma2 != sigma3:
            raise ValueError("a biaxial test sets sigma_2 = sigma_1; pass sigma_2 = sigma_3 (or omit it)")
        # z strain-controlled, y servo-controlled to follow the current sigma_z at every step.
        stages.append(Stage("axial", (lateral_x, S, V), target_Pa=(sigma3, sigma3, 0), strain_rate=(0, 0, rate),
                            follow=(None, 2, None), end=post, reset_strain=True))
    stages[-1] = dataclasses.replace(stages[-1], schedule=schedule)
    return stages


def cracks(rows: dict, k: int) -> dict:
    """Broken bonds at row ``k`` (the peak) and at the end, by mode."""
    return {"cracks_at_peak": int(rows["broken_tensile"][k] + rows["broken_shear"][k]),
            "cracks_tensile": int(rows["broken_tensile"][-1]), "cracks_shear": int(rows["broken_shear"][-1])}


def summary(kind: str, loading: StageResult, sigma3: float, sigma2: float) -> dict:
    """Peak, E, nu, strain at the peak and cracks of the loading stage (SI in, MPa/GPa
    out). Strength = sigma_1 (z) at its peak, the biaxial test's too (its sigma_y follows
    sigma_z; both at the peak reported, and their largest relative difference up to it)."""
    r = loading.rows
    sig = r["stress_Pa"]
    s1 = sig[:, 2]
    ax = r["wall_strain"][:, 2]
    lat_axes = [0] if kind == "biaxial" else [0, 1]
    free = kind == "uniaxial" or sigma3 == 0
    lat_src = r["fit_strain"] if free else r["wall_strain"]
    lat = lat_src[:, lat_axes].mean(1)
    dev = s1 - s1[0] if len(s1) else s1
    kp, peak = measure.peak(s1)
    undefined = {}  # why a value is null (strict JSON)
    try:
        e_mod, _ = measure.secant_modulus(dev, ax, 0.5)
    except ValueError as e:
        e_mod, undefined["E_GPa"] = float("nan"), " ".join(str(e).split())
    try:
        nu = measure.poisson_ratio(ax, lat, dev)
    except ValueError as e:
        nu, undefined["nu"] = float("nan"), " ".join(str(e).split())
    out = {"peak_MPa": peak / 1e6, "E_GPa": e_mod / 1e9, "nu": nu, "strain_at_peak": float(ax[kp]),
           "E_definition": "secant of the deviator stress at 50 % of its peak"}
    out.update(cracks(r, kp))
    for k in ("E_GPa", "nu"):
        if not np.isfinite(out[k]):
            undefined.setdefault(k, "not finite")
    if undefined:
        out["undefined"] = undefined
    out.update({"sigma2_reached_MPa": float(sig[0, 1] / 1e6) if kind != "biaxial" else None,
                "sigma3_reached_MPa": float(sig[0, 0] / 1e6)})
    if kind == "biaxial":
        out.update({"sigma_y_at_peak_MPa": float(sig[kp, 1] / 1e6), "sigma_z_at_peak_MPa": float(sig[kp, 2] / 1e6),
                    "sigma_y_over_z_max_deviation": float(np.max(np.abs(sig[: kp + 1, 1] / sig[: kp + 1, 2] - 1)))})
    return out


def prepare(sample: Sample, params: MicroParams, dtype, dt: float | None, dt_safety: float, joint_sets=(),
            joint_sides_checking: bool = True):
    """The engine state of ``sample`` (joints cut if given), the timestep (``dt``, else
    ``dt_safety`` x the critical one) and the model. Returns (state, model, dt)."""
    state = genesis.to_state(sample, params, dtype, joint_sets=joint_sets, joint_sides_checking=joint_sides_checking)
    if dt is None:
        dt = dt_safety * critical_timestep(state, params.model(1.0, dtype))
    elif not dt > 0:
        raise ValueError(f"timestep must be positive, got {dt} s")
    return state, params.model(dt, dtype), dt


def run_settings(kind: str, sample: Sample, params: MicroParams, sigma3_MPa: float, sigma2_MPa: float,
                 strain_rate: float, joint_sets=(), joint_sides_checking: bool = True, **rest) -> dict:
    """Everything that decides a stage-table test's result (``provenance.run_key`` hashes
    it; ``rest``: the timestep rule, end of test, recording, dtype, ...)."""
    return {"test": kind, "sigma3_MPa": float(sigma3_MPa), "sigma2_MPa": float(sigma2_MPa), "params": params.as_settings(),
            "particles": sample.n_particles, "seed": sample.seed, "sample_sha256": sample_digest(sample),
            "strain_rate_per_s": float(strain_rate), "joints": "+".join(js.label for js in joint_sets),
            "joint_sets": [dataclasses.asdict(js) for js in joint_sets],
            "joint_sides_checking": bool(joint_sides_checking) if joint_sets else True, **rest}


def sample_digest(sample: Sample) -> str:
    """A hash of the sample's particles and bonds (the same size and seed, another packing: another key)."""
    h = hashlib.sha256()
    for a in (sample.pos, sample.radius, sample.bond_i, sample.bond_j, sample.bond_score, sample.bond_score_cohesion):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def result_path(out, settings: dict) -> Path:
    """The result file of ``settings`` in folder ``out``: readable fields, then the run key."""
    js = settings["joints"]
    tag = "" if not js else "_j" + js.replace("/", "-") + (
        "" if settings["joint_sides_checking"] else "_noJSC")
    return Path(out) / (f"{settings['test']}_s3-{settings['sigma3_MPa']:g}_s2-{settings['sigma2_MPa']:g}_"
                        f"N{settings['particles']}_seed{settings['seed']}{tag}_{run_key(settings)}.h5")


def result_file(out, settings: dict, sample: Sample, resume: bool = True, checkpoint_s: float | None = CHECKPOINT_S):
    """(path, ResultFile) of a stage-table test in folder ``out``, or (None, None); taken
    (locked) before any work, resumed from its checkpoint if there is one."""
    if out is None:
        return None, None
    path = result_path(out, settings)
    attrs = {k: settings[k] for k in ("test", "sigma3_MPa", "sigma2_MPa", "params", "strain_rate_per_s",
                                      "joint_sets", "joint_sides_checking")}
    return path, ResultFile(path, {**attrs, "sample": sample.report}, key=run_key(settings), settings=settings,
                            resume=resume, checkpoint_s=checkpoint_s)


def finish(kind: str, sample: Sample, state, results: list[StageResult], summary_: dict, sigma3_MPa: float,
           sigma2_MPa: float, t0: float, dt: float, strain_rate: float, path, rf,
           joint_sets=(), joint_sides_checking: bool = True) -> LabResult:
    """Add the keys every stage-table test's summary has, write it and return the result."""
    summary_.update({
        "test": kind, "particles": sample.n_particles, "sigma2_MPa": sigma2_MPa if kind != "biaxial" else None,
        "sigma3_MPa": sigma3_MPa, "steps": int(sum(r.steps for r in results)), "wall_s": time.perf_counter() - t0,
        "dt_s": dt, "strain_rate_per_s": strain_rate, "loading_ended_by": results[-1].ended_by,
        # How the test ended: "failure" / "plateau" (peak reached), "strain_limit" or "max_steps" (not).
        "end_reason": results[-1].reason if results[-1].ended_by == "criterion" else "max_steps",
        "peak_reached": results[-1].peak_reached,
        "dt_final_s": float(results[-1].dt_s) if np.isfinite(results[-1].dt_s) else dt,
        "dt_reductions": int(sum(len(r.dt_changes) for r in results)),
        "result_file": str(path) if path else None,
    })
    summary_["failure"] = failure(summary_)
    if joint_sets:
        ft = np.asarray(fracture_tensor(joint_sets, sample.box_lo, sample.box_hi))
        summary_.update({
            "joints": "+".join(js.label for js in joint_sets),
            "joint_spacing_m": [js.spacing_m for js in joint_sets], "joint_count": [js.count for js in joint_sets],
            "joint_sides_checking": bool(joint_sides_checking),
            "bonds_removed": int(sample.n_bonds - state.bonds.i.shape[0]),
            "F11": float(ft[2, 2]), "F22": float(ft[1, 1]), "F33": float(ft[0, 0]),
        })
    if rf:
        rf.finish(summary_)
    return LabResult(kind, summary_, results, path, state)


def run(
    kind: str,
    sample: Sample,
    params: MicroParams = MicroParams(),
    sigma3_MPa: float = 0.0,
    sigma2_MPa: float | None = None,
    strain_rate: float = DEFAULT_STRAIN_RATE,
    dt_safety: float = 0.8,
    dt: float | None = None,
    dtype=jnp.float64,
    drop_to: float = 0.8,
    strain_limit: float = 0.03,
    out: str | Path | None = None,
    progress: bool = False,
    record_every: int | None = None,
    chunk_records: int = 1,
    joint_sets=(),
    joint_sides_checking: bool = True,
    equilibrium_tol: float | None = None,
    resume: bool = True,
    checkpoint_s: float | None = CHECKPOINT_S,
    rate_schedule: RateSchedule | None = None,
) -> LabResult:
    """Run one compression test on ``sample`` and return its result (written to ``out`` if given).

    Stresses in MPa at this edge, SI inside. ``drop_to``: stop when the loaded stress
    falls below this fraction of its peak; ``strain_limit``: or past this axial strain.
    ``record_every``: steps between history rows (default: ``ROWS_PER_PERCENT`` rows per
    1 % axial strain). ``dt``: fixed timestep (s) instead of ``dt_safety`` x the critical
    timestep. ``joint_sets``: ``criteria.joints.JointSet`` items cut through the sample's
    box (persistent joints, smooth-joint law with ``params.joint_*``; see
    ``genesis.to_state``); the summary then adds ``joints``, ``bonds_removed`` and the
    fracture tensor components ``F11``, ``F22``, ``F33`` (sigma_1 = z, sigma_2 = y,
    sigma_3 = x; docs/model.md §11). ``equilibrium_tol``: the unbalanced-force ratio
    that ends the confining stages (default ``Equilibrium.unbalanced``).
    ``rate_schedule``: load fast while elastic (``stages.RateSchedule``; its ``fast``
    rounded to a whole factor), None: ``strain_rate`` throughout.

    Timestep: from the safety factor, it follows ``dt_safety`` x the critical timestep
    down as the load stiffens the joints (checked between chunks, ``TimestepRule``); a
    fixed ``dt`` is refused (``TimestepError``) once above the critical timestep.
    The summary says how the loading ended (``end_reason``) and ``peak_reached``.

    Result file: ``result_path`` (the settings' run key in the name; ``run_settings``),
    locked while the test runs (``results.ResultLocked`` for a second writer); a run killed
    before the end resumes from its checkpoint (``resume``; every ``checkpoint_s`` s).
    """
    sigma2_MPa = sigma3_MPa if sigma2_MPa is None else sigma2_MPa
    s3, s2 = sigma3_MPa * 1e6, sigma2_MPa * 1e6
    if not 0 < dt_safety <= 1:
        raise ValueError(f"timestep safety factor must be in (0, 1], got {dt_safety}")
    eq = Equilibrium() if equilibrium_tol is None else Equilibrium(unbalanced=float(equilibrium_tol))
    if not eq.unbalanced > 0:
        raise ValueError(f"equilibrium tolerance must be > 0, got {equilibrium_tol}")
    rule = TimestepRule.of_run(dt, dt_safety)
    if rate_schedule is not None:
        rate_schedule = dataclasses.replace(rate_schedule, fast=float(max(1, round(rate_schedule.fast))))
    stages = stages_for(kind, s3, s2, strain_rate, drop_to, strain_limit, eq, rate_schedule)
    t0 = time.perf_counter()
    joint_sets = as_joint_sets(joint_sets)
    settings = run_settings(kind, sample, params, sigma3_MPa, sigma2_MPa, strain_rate, joint_sets,
                            joint_sides_checking, **timing_settings(dt_safety, dt, dtype, drop_to, strain_limit,
                                                                    record_every, chunk_records, eq),
                            rate_schedule=None if rate_schedule is None else dataclasses.asdict(rate_schedule))
    path, rf = result_file(out, settings, sample, resume, checkpoint_s)
    try:
        state, model, dt = prepare(sample, params, dtype, dt, dt_safety, joint_sets, joint_sides_checking)
        check_step_budget(stages, strain_rate, dt)
        fast = 1 if rate_schedule is None else int(rate_schedule.fast)
        chunk_steps = None
        if record_every is None:
            chunk_steps = measure.record_interval(0.01 / (fast * strain_rate * dt), ROWS_PER_PERCENT)
        elif fast > 1:
            chunk_steps = max(1, int(record_every) // fast)
        if chunk_steps is not None:
            record_every = fast * chunk_steps  # rows at the same strain spacing in both phases
        prog = Progress(progress, 0)
        try:
            state, results = run_stages(state, model, stages, record_every, chunk_records, prog, rf, timestep=rule,
                                        chunk_steps=chunk_steps)
        finally:
            prog.close()  # also on a failure: its line starts after the bar
        summary_ = summary(kind, results[-1], s3, s2)
        summary_["rate_schedule"] = None if rate_schedule is None else dataclasses.asdict(rate_schedule)
        summary_["rate_switch_step"] = results[-1].rate_switch_step
        r = finish(kind, sample, state, results, summary_, sigma3_MPa, sigma2_MPa,
                   t0, dt, strain_rate, path, rf, joint_sets, joint_sides_checking)
    finally:
        if rf is not None:
            rf.close()
    r.settings = settings
    return r


def timing_settings(dt_safety, dt, dtype, drop_to, strain_limit, record_every, chunk_records, eq) -> dict:
    """The settings of a stage-table test beyond its loading (``run_settings``' ``rest``)."""
    return {"dt_safety": float(dt_safety), "dt_fixed_s": None if dt is None else float(dt),
            "dtype": jnp.dtype(dtype).name, "drop_to": float(drop_to), "strain_limit": float(strain_limit),
            "record_every": record_every, "chunk_records": int(chunk_records),
            "equilibrium": None if eq is None else dataclasses.asdict(eq)}


def check_step_budget(stages, strain_rate: float, dt: float, factor: float = 10.0) -> None:
    """Refuse a loading stage that could not reach 1 / ``factor`` of its strain limit
    within its step limit at this timestep and rate (absurd micro-parameters: a timestep
    far too small). One that reaches less than its whole limit ends at the step limit,
    and a run that ends there without a peak is a failure (``NoPeak``)."""
    for st in stages:
        limit = getattr(st.end, "strain_limit", None)
        if st.strain_rate[2] > 0 and limit is not None:
            need = limit / (strain_rate * dt)
            if need > factor * st.max_steps:
                raise StepBudget(
                    f"stage {st.name!r}: {100 * limit:g} % strain at --rate {strain_rate:g} 1/s needs {need:.3g} steps "
                    f"of dt = {dt:.3g} s, over {factor:g} x the stage's limit of {st.max_steps} steps: the "
                    f"micro-parameters give far too small a timestep (E_c_GPa / Ebar_c_GPa too high or "
                    f"density_kg_m3 too low in --params), or raise --rate")


class StepBudget(ValueError):
    """A loading that cannot reach its strain limit within its step limit."""


# --- command line (``python -m jaxdem test uniaxial|triaxial|polyaxial|biaxial``) ---------

def cli_joint_sets(args):
    """The --joints system ('030/15,075/45' or '030/15+075/45') as JointSets, or ()."""
    if args.joints is None:
        return ()
    text = args.joints.replace(",", "+")
    try:
        return parse_system(text, args.spacing / 1e3, args.count)
    except ValueError as e:
        raise ValueError(f"--joints {args.joints!r}: {e}") from None


def cli_check(args) -> None:
    """The checks of a compression test's options (before any sample genesis)."""
    if args.no_jsc and args.joints is None:
        raise ValueError("--no-jsc needs joints (--joints, or direct-shear / joint-normal)")
    cli_joint_sets(args)
    if args.kind == "triaxial" and args.s2 is not None and args.s2 != args.s3:
        raise ValueError(f"triaxial needs --s2 = --s3 (or no --s2), got --s2 {args.s2} --s3 {args.s3}")
    if args.s2 is not None and args.s2 < args.s3:
        raise ValueError(f"--s2 ({args.s2} MPa) must be >= --s3 ({args.s3} MPa)")


def intact_peak(out, settings: dict):
    """Peak (MPa) of the complete result file in ``out`` of the intact test with the same
    settings as ``settings`` (a jointed test's: the key, so never another parameter set's
    or rate's run), else None."""
    s = complete_summary(result_path(out, {**settings, "joints": "", "joint_sets": [], "joint_sides_checking": True}))
    try:
        return None if s is None or s.get("failure") else float(s["peak_MPa"])
    except (KeyError, ValueError, TypeError):
        return None


def cli_sample(args) -> Sample:
    """The cached cube of the command line's --particles (default: the command's) and --seed."""
    if args.particles is None:
        args.particles = args.default_particles
    if not args.json:
        print(f"sample: {args.particles} particles, seed {args.seed} (cached in {SAMPLE_CACHE})", file=sys.stderr)
    return cached_sample(args.particles, args.seed)


def failure(s: dict) -> str | None:
    """Why a finished stage-table test has no result (None: it has one): it reached its
    step limit without a peak, measured no load, or its E is undefined."""
    if s.get("end_reason") == "max_steps":
        strain = s["strain_rate_per_s"] * s["steps"] * s["dt_final_s"]
        return (f"the loading reached its step limit ({s['steps']} steps of dt = {s['dt_final_s']:.3g} s, about "
                f"{100 * strain:.2g} % strain at {s['strain_rate_per_s']:g} 1/s) without a peak: the "
                f"micro-parameters give too small a timestep (E_c_GPa / Ebar_c_GPa too high or density_kg_m3 "
                f"too low in --params), or raise --rate")
    peak = s.get("peak_MPa")
    if peak is None or not np.isfinite(peak) or peak <= 0:
        return f"no load was measured (peak {peak} MPa): the sample carries none (too few particles or bonds?)"
    e = s.get("E_GPa", 0.0)
    if e is not None and not np.isfinite(e) and "E_GPa" in s.get("undefined", {}):
        return f"E is undefined ({s['undefined']['E_GPa']}): too few rows before the peak (more --particles or a lower --rate)"
    return None


def cli_report(r: LabResult, quiet: bool) -> int:
    """Print a stage-table test's summary (one strict JSON object with --json); a test
    without a result (``failure``) then raises NoResult."""
    s = r.summary
    if quiet:
        print(dumps(s))
    else:
        print(f"{s['test']}: peak {s['peak_MPa']:.3f} MPa, E {s['E_GPa']} GPa, nu {s['nu']}, "
              f"{s['steps']} steps in {s['wall_s']:.1f} s -> {s['result_file']}")
    if s.get("failure"):
        raise NoResult(f"{s['test']}: {s['failure']} (rows in {s['result_file']})")
    if s.get("peak_reached") is False:
        print(f"warning: the peak was not reached (the test ended by {s['end_reason']}); peak_MPa is the "
              f"largest stress so far", file=sys.stderr)
    return 0


def cli(args, params: MicroParams, dtype, out: Path) -> int:
    joint_sets = cli_joint_sets(args)
    sample = cli_sample(args)
    r = run(args.kind, sample, params, args.s3, args.s2, strain_rate=args.rate or DEFAULT_STRAIN_RATE, dtype=dtype,
            out=out, progress=not args.json, joint_sets=joint_sets, joint_sides_checking=not args.no_jsc,
            rate_schedule=None if args.rate_schedule is None else RateSchedule(fast=args.rate_schedule))
    plots.plot(r, out / f"{Path(r.path).stem}.png")
    if joint_sets:
        r.summary["intact_peak_MPa"] = intact_peak(out, r.settings)
    return cli_report(r, args.json)
