"""Lab test protocols (SPEC section 3), each a short list of loading stages.

    uniaxial:   axial loading, lateral faces free
    triaxial:   isotropic sigma_3; axial loading with the lateral faces servo-held at sigma_3
    polyaxial:  isotropic sigma_3; x held at sigma_3 while y and z rise to sigma_2; axial
                loading with x at sigma_3 and y at sigma_2
    biaxial:    isotropic sigma_3; x held at sigma_3, y and z loaded together
    brazilian:  a disc between two rigid jaws fitted to it (contact arc 2 alpha = 60 deg);
                sigma_t = Hondros' centre stress 2 P / (pi D t) (sin 2a - a) / sin a

Strains are compression positive and measured from the start of the loading stage: the
axial strain from the platens, lateral strains from servo walls or, on free faces, from
the best affine fit of the particle displacements. E is the secant modulus of the
deviator stress at 50 % of its peak; nu = -d(lateral)/d(axial) between 30 % and 60 % of
the peak deviator.
"""
from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import jax.numpy as jnp
import numpy as np

from jaxdem import __version__, genesis
from jaxdem.genesis import Sample
from jaxdem.joints import as_joint_sets
from jaxdem.lab import measure
from jaxdem.lab.stages import Equilibrium, Jaws, PostPeak, Progress, Stage, StageResult, WallMode, run_stage
from jaxdem.params import MicroParams
from jaxdem.timestep import critical_timestep

F, S, V = WallMode.FREE, WallMode.SERVO, WallMode.VELOCITY
KINDS = ("uniaxial", "triaxial", "polyaxial", "biaxial", "brazilian")
DEFAULT_STRAIN_RATE = 0.1  # 1/s; see docs/lab_tests.md for the loading-rate study
JAW_ARC_DEG = 60.0  # contact arc 2 alpha of the Brazilian jaws: least jaw pressure per centre tension (docs/lab_tests.md)
BRAZILIAN_CONFIRM_STRAIN = 0.002  # a Brazilian drop must last 0.2 % more strain: splitting, not seating


@dataclass
class LabResult:
    """A finished (or stopped) lab test: stage histories and the summary (user units)."""

    test: str
    summary: dict
    stages: list[StageResult] = field(default_factory=list)
    path: Path | None = None
    state: object = None  # the final SimState (bond break steps and positions: crack maps)


def stages_for(kind: str, sigma3: float, sigma2: float, rate: float, drop_to: float, strain_limit: float) -> list[Stage]:
    """The loading stages of a test (stresses in Pa, compression positive)."""
    if kind not in KINDS:
        raise ValueError(f"unknown test {kind!r}; choose one of {', '.join(KINDS)}")
    if not (np.isfinite(sigma3) and np.isfinite(sigma2)) or sigma3 < 0:
        raise ValueError(f"sigma_3 must be finite and >= 0, got {sigma3 / 1e6} MPa")
    if sigma2 < sigma3:
        raise ValueError(f"sigma_2 ({sigma2 / 1e6} MPa) must be >= sigma_3 ({sigma3 / 1e6} MPa)")
    if not rate > 0:
        raise ValueError(f"strain rate must be positive, got {rate} 1/s")
    post = PostPeak(axes=(2,), drop_to=drop_to, strain_limit=strain_limit)
    if kind in ("uniaxial", "brazilian") or (kind == "triaxial" and sigma3 == 0):
        if kind != "brazilian" and (sigma3 > 0 or sigma2 > 0):
            raise ValueError("a uniaxial test has sigma_2 = sigma_3 = 0")
        return [Stage("axial", (F, F, V), strain_rate=(0, 0, rate), end=post, reset_strain=True)]
    lateral_x = S if sigma3 > 0 else F
    iso = Stage("isotropic", (lateral_x, S, S) if sigma3 > 0 else (F, F, F), target_Pa=(sigma3,) * 3, end=Equilibrium())
    stages = [iso] if sigma3 > 0 else []
    if kind == "triaxial":
        if sigma2 != sigma3:
            raise ValueError(f"a triaxial test has sigma_2 = sigma_3, got {sigma2 / 1e6} and {sigma3 / 1e6} MPa")
        stages.append(Stage("axial", (S, S, V), target_Pa=(sigma3, sigma3, 0), strain_rate=(0, 0, rate),
                            end=post, reset_strain=True))
    elif kind == "polyaxial":
        if sigma2 > sigma3:
            stages.append(Stage("raise_sigma2", (lateral_x, S, S), target_Pa=(sigma3, sigma2, sigma2), end=Equilibrium()))
        stages.append(Stage("axial", (lateral_x, S, V), target_Pa=(sigma3, sigma2, 0), strain_rate=(0, 0, rate),
                            end=post, reset_strain=True))
    elif kind == "biaxial":
        if sigma2 != sigma3:
            raise ValueError("a biaxial test sets sigma_2 = sigma_1; pass sigma_2 = sigma_3 (or omit it)")
        stages.append(Stage("axial", (lateral_x, V, V), target_Pa=(sigma3, 0, 0), strain_rate=(0, rate, rate),
                            end=PostPeak(axes=(1, 2), drop_to=drop_to, strain_limit=strain_limit), reset_strain=True))
    return stages


def _summary(kind: str, loading: StageResult, sigma3: float, sigma2: float, sample: Sample, disc=None) -> dict:
    r = loading.rows
    sig = r["stress_Pa"]
    if kind == "brazilian":
        jaws = "jaw_force_N" in r
        force = r["jaw_force_N"] if jaws else r["force_N"][:, 2]
        strain = r["jaw_strain"] if jaws else r["wall_strain"][:, 2]
        kp, p_peak = measure.peak(force)
        d, t, arc_deg, jaw_particles = (tuple(disc) + (None, None))[:4]
        # sigma_t: the tensile stress at the disc's centre at the peak load: Hondros' for
        # the jaws' arc, the ISRM formula (its point-load limit) for flat platens.
        out = {"peak_MPa": brazilian_tensile(p_peak, d, t, arc_deg if jaws else None) / 1e6,
               "peak_isrm_MPa": brazilian_tensile(p_peak, d, t) / 1e6, "peak_force_N": p_peak,
               "strain_at_peak": float(strain[kp]), "E_GPa": None, "nu": None,
               "cracks_at_peak": int(r["broken_tensile"][kp] + r["broken_shear"][kp]),
               "cracks_tensile": int(r["broken_tensile"][-1]), "cracks_shear": int(r["broken_shear"][-1]),
               "disc_D_m": d, "disc_t_m": t, "loading": "jaws" if jaws else "flat platens"}
        if jaws:
            out.update({"jaw_arc_deg": arc_deg, "jaw_particles": jaw_particles})
        return out
    axes = [1, 2] if kind == "biaxial" else [2]
    s1 = sig[:, axes].mean(1)
    ax = r["wall_strain"][:, axes].mean(1)
    lat_axes = [0] if kind == "biaxial" else [0, 1]
    free = kind == "uniaxial" or sigma3 == 0
    lat_src = r["fit_strain"] if free else r["wall_strain"]
    lat = lat_src[:, lat_axes].mean(1)
    dev = s1 - s1[0] if len(s1) else s1
    kp, peak = measure.peak(s1)
    try:
        e_mod, _ = measure.secant_modulus(dev, ax, 0.5)
    except ValueError:
        e_mod = float("nan")
    try:
        nu = measure.poisson_ratio(ax, lat, dev)
    except ValueError:
        nu = float("nan")
    return {
        "peak_MPa": peak / 1e6, "E_GPa": e_mod / 1e9, "nu": nu, "strain_at_peak": float(ax[kp]),
        "E_definition": "secant of the deviator stress at 50 % of its peak",
        "cracks_at_peak": int(r["broken_tensile"][kp] + r["broken_shear"][kp]),
        "cracks_tensile": int(r["broken_tensile"][-1]), "cracks_shear": int(r["broken_shear"][-1]),
        "sigma2_reached_MPa": float(sig[0, 1] / 1e6) if kind != "biaxial" else None,
        "sigma3_reached_MPa": float(sig[0, 0] / 1e6),
    }


class ResultFile:
    """HDF5 result file written as the test runs (valid after every chunk): attributes
    ``format``, ``version``, ``complete`` (False until ``finish``) and JSON ``attrs``; rows
    appended under ``stages/<stage>/<column>``; ``summary`` (JSON) at the end."""

    def __init__(self, path: Path, attrs: dict):
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(path, "w") as f:
            f.attrs["format"] = "jaxdem-labtest"
            f.attrs["version"] = __version__
            f.attrs["complete"] = False
            for k, v in attrs.items():
                f.attrs[k] = json.dumps(v)
        self.stage = None

    def rows(self, stage: str, rows: dict):
        with h5py.File(self.path, "a") as f:
            g = f.require_group(f"stages/{stage}")
            for k, v in rows.items():
                v = np.asarray(v, dtype=np.float64 if np.asarray(v).dtype.kind == "f" else np.int64)
                if k not in g:
                    g.create_dataset(k, data=v, maxshape=(None,) + v.shape[1:], chunks=True)
                else:
                    d = g[k]
                    d.resize(d.shape[0] + v.shape[0], axis=0)
                    d[-v.shape[0]:] = v

    def finish(self, summary: dict):
        with h5py.File(self.path, "a") as f:
            f.attrs["summary"] = json.dumps(summary)
            f.attrs["complete"] = True


def brazilian_tensile(force_N: float, diameter: float, thickness: float, arc_deg: float | None = None) -> float:
    """Tensile strength (Pa) from the peak load P (N) of a disc D x t (m): the ISRM
    formula 2 P / (pi D t); with ``arc_deg`` = 2 alpha, Hondros' stress at the centre for
    a radial pressure over two arcs of 2 alpha whose resultant is P:
    2 P / (pi D t) (sin 2 alpha - alpha) / sin alpha (0.964 x ISRM at 20 deg)."""
    s = 2 * force_N / (np.pi * diameter * thickness)
    if arc_deg is None:
        return float(s)
    a = np.radians(arc_deg) / 2
    return float(s * (np.sin(2 * a) - a) / np.sin(a))


def disc_sample(sample: Sample, diameter: float | None = None, thickness: float | None = None,
                flat_angle_deg: float = 0.0) -> tuple[Sample, float, float]:
    """Carve a Brazilian disc (axis along y) out of a cube sample; returns (disc, D, t) in m.

    Defaults: D = the cube's x edge and t = its y edge (t/D = 1, so a coarse sample keeps
    ~78 % of its particles; ISRM suggests t/D ~ 0.5, reachable with ``thickness``).
    ``flat_angle_deg`` = 2 alpha flattens the disc where the platens bear on it (a
    flattened Brazilian disc; flats of 20 deg change 2 P / (pi D t) by about 4 %, left
    uncorrected). ``run_test`` loads the disc with jaws fitted to it (``jaw_members``):
    flat platens on the rough carved surface bear on its one or two highest particles,
    the disc rolls on them and is crushed there instead of splitting (measured 0.02-0.2
    MPa on 300-3,000 particles; docs/lab_tests.md, "Brazilian test"). The bounding box
    is set to touch the top and bottom particles."""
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


def jaw_members(disc: Sample, diameter: float, arc_deg: float = JAW_ARC_DEG) -> np.ndarray:
    """(N,) int: 0 for the particles of the bottom jaw, 1 for the top jaw, -1 for the disc.

    A jaw is the disc's outer layer (outer surface within one mean particle diameter of
    the rim) within +-arc_deg / 2 of the pole, made a rigid grip: a curved jaw that fits
    the carved disc exactly and spreads the load over the arc and the whole thickness,
    where a flat platen on the rough carved surface bears on its one or two highest
    particles (docs/lab_tests.md). Raises ValueError if a jaw has fewer than 3 particles."""
    if not 0 < arc_deg < 90:
        raise ValueError(f"jaw arc must be in (0, 90) deg, got {arc_deg}")
    c = 0.5 * (np.asarray(disc.box_lo) + np.asarray(disc.box_hi))
    x = disc.pos - c
    rho = np.hypot(x[:, 0], x[:, 2])
    shell = 2 * float(np.mean(disc.radius))
    outer = rho + disc.radius >= diameter / 2 - shell
    polar = np.degrees(np.arctan2(np.abs(x[:, 0]), np.abs(x[:, 2])))  # angle from the nearer pole
    member = np.where(outer & (polar <= arc_deg / 2), np.where(x[:, 2] > 0, 1, 0), -1)
    counts = np.bincount(member[member >= 0], minlength=2)
    if counts.min() < 3:
        raise ValueError(f"Brazilian jaws of {arc_deg} deg hold {counts.tolist()} particles (need >= 3 each): "
                         "sample too coarse or arc too small")
    return member


def _jawed(disc: Sample, member: np.ndarray) -> Sample:
    """The disc without the bonds that touch a jaw particle (jaws push, never pull)."""
    free = member < 0
    b = free[disc.bond_i] & free[disc.bond_j]
    return dataclasses.replace(disc, bond_i=disc.bond_i[b], bond_j=disc.bond_j[b], bond_score=disc.bond_score[b])


def run_test(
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
    jaw_arc_deg: float | None = JAW_ARC_DEG,
) -> LabResult:
    """Run one lab test on ``sample`` and return its result (written to ``out`` if given).

    Stresses in MPa at this edge, SI inside. ``drop_to``: stop when the loaded stress
    falls below this fraction of its peak; ``strain_limit``: or past this axial strain.
    ``record_every``: steps between history rows (default: 200 rows per 1 % axial strain).
    ``dt``: fixed timestep (s) instead of ``dt_safety`` x the critical timestep.
    ``joint_sets``: ``criteria.joints.JointSet`` items cut through the sample's box
    (persistent joints, smooth-joint law with ``params.joint_*``; see
    ``genesis.to_state``); the summary then adds ``joints``, ``bonds_removed`` and the
    fracture tensor components ``F11``, ``F22``, ``F33`` (sigma_1 = z, sigma_2 = y,
    sigma_3 = x; SPEC section 4).
    ``jaw_arc_deg`` (Brazilian only): contact arc 2 alpha of the curved jaws that load the
    disc (rigid grips fitted to it, see ``jaw_members``); None: flat platens (the z walls,
    with the particles' friction). Either way the test ends once the load has stayed
    below ``drop_to`` x its peak for a further 0.2 % strain (``BRAZILIAN_CONFIRM_STRAIN``),
    so a local drop at the contacts that the load recovers from does not end it.
    """
    sigma2_MPa = sigma3_MPa if sigma2_MPa is None else sigma2_MPa
    s3, s2 = sigma3_MPa * 1e6, sigma2_MPa * 1e6
    if not 0 < dt_safety <= 1:
        raise ValueError(f"timestep safety factor must be in (0, 1], got {dt_safety}")
    stages = stages_for(kind, s3, s2, strain_rate, drop_to, strain_limit)
    disc = None
    member = None
    if kind == "brazilian":
        sample, d, t = disc_sample(sample)
        end = PostPeak(axes=(2,), drop_to=drop_to, strain_limit=strain_limit, confirm_strain=BRAZILIAN_CONFIRM_STRAIN)
        if jaw_arc_deg is not None:
            member = jaw_members(sample, d, jaw_arc_deg)
            sample = _jawed(sample, member)
            # Walls all free: the jaws (rigid grips, velocity set below) carry the load.
            stages = [Stage("axial", (F, F, F), end=end, reset_strain=True, jaws=Jaws(d, 2 / (np.pi * d * t)))]
        else:
            stages = [dataclasses.replace(stages[0], end=end)]
            # Between frictionless flat platens a disc whose two contacts are not exactly
            # aligned rotates away under the couple (measured: force back to zero with no
            # bond broken); the platens get the particles' friction, as steel jaws would.
            if params.wall_friction == 0:
                params = dataclasses.replace(params, wall_friction=params.friction)
        disc = (d, t, jaw_arc_deg, None if member is None else np.bincount(member[member >= 0]).tolist())
    t0 = time.perf_counter()
    joint_sets = as_joint_sets(joint_sets)
    if joint_sets and kind == "brazilian":
        raise ValueError("joints in a Brazilian disc are not supported")
    state = genesis.to_state(sample, params, dtype, joint_sets=joint_sets,
                             joint_sides_checking=joint_sides_checking)
    if dt is None:
        dt = dt_safety * critical_timestep(state, params.model(1.0, dtype))
    elif not dt > 0:
        raise ValueError(f"timestep must be positive, got {dt} s")
    model = params.model(dt, dtype)
    if kind == "brazilian":
        # Room for the whole strain limit (fine discs need more steps than a cube's default).
        stages = [dataclasses.replace(st, max_steps=max(st.max_steps, int(1.2 * strain_limit / (strain_rate * dt))))
                  for st in stages]
    if member is not None:
        from jaxdem.grips import make_grips

        v = strain_rate * disc[0] / 2  # each jaw closes at rate D / 2, as a platen would
        state = state.replace(grips=make_grips(member, np.asarray(state.particles.mass),
                                               velocity=[[0.0, 0.0, v], [0.0, 0.0, -v]], dtype=dtype))
    if record_every is None:
        record_every = int(max(10, min(2000, 0.01 / (strain_rate * dt) / 200)))
    path = None
    rf = None
    if out is not None:
        tag = "" if not joint_sets else "_j" + "+".join(js.label.replace("/", "-") for js in joint_sets) + (
            "" if joint_sides_checking else "_noJSC")
        path = Path(out) / f"{kind}_s3-{sigma3_MPa:g}_s2-{sigma2_MPa:g}_N{sample.n_particles}_seed{sample.seed}{tag}.h5"
        rf = ResultFile(path, {"test": kind, "sigma3_MPa": sigma3_MPa, "sigma2_MPa": sigma2_MPa,
                                "params": vars(params), "sample": sample.report, "dt_s": dt,
                                "strain_rate_per_s": strain_rate,
                                "joint_sets": [dataclasses.asdict(js) for js in joint_sets],
                                "joint_sides_checking": bool(joint_sides_checking)})
    prog = Progress(progress, 0)
    results: list[StageResult] = []
    pos_ref = np.asarray(state.particles.pos)
    for stage in stages:
        if stage.reset_strain:
            pos_ref = np.asarray(state.particles.pos)
        state, res = run_stage(state, model, stage, pos_ref, record_every, chunk_records, prog,
                               on_rows=(lambda rows, n=stage.name: rf.rows(n, rows)) if rf else None)
        results.append(res)
        if res.ended_by == "max_steps" and stage.name != "axial":
            raise RuntimeError(f"stage {stage.name!r} did not reach equilibrium in {stage.max_steps} steps")
    prog.close()
    summary = _summary(kind, results[-1], s3, s2, sample, disc)
    summary.update({
        "test": kind, "particles": sample.n_particles, "sigma2_MPa": sigma2_MPa if kind != "biaxial" else None,
        "sigma3_MPa": sigma3_MPa, "steps": int(sum(r.steps for r in results)), "wall_s": time.perf_counter() - t0,
        "dt_s": dt, "strain_rate_per_s": strain_rate, "loading_ended_by": results[-1].ended_by,
        "result_file": str(path) if path else None,
    })
    if joint_sets:
        from criteria.fracture_tensor import fracture_tensor

        ft = np.asarray(fracture_tensor(joint_sets, sample.box_lo, sample.box_hi))
        summary.update({
            "joints": "+".join(js.label for js in joint_sets),
            "joint_spacing_m": [js.spacing_m for js in joint_sets], "joint_count": [js.count for js in joint_sets],
            "joint_sides_checking": bool(joint_sides_checking),
            "bonds_removed": int(sample.n_bonds - state.bonds.i.shape[0]),
            "F11": float(ft[2, 2]), "F22": float(ft[1, 1]), "F33": float(ft[0, 0]),
        })
    if rf:
        rf.finish(summary)
    return LabResult(kind, summary, results, path, state)
