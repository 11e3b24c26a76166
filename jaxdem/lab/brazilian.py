"""The Brazilian test, as the ISRM suggested method (ISRM 1978) does it as far as the
resolution allows: a disc of t/D = 0.5 carved from a cube (``isrm_disc``) between two rigid
curved jaws fitted to it (``jaw_members``) of contact arc 2 alpha = the ISRM contact arc at
failure, 10 deg, or the narrowest the particle scale allows (``isrm_jaw_arc_deg``), or
between flat platens. sigma_t = 2 P / (pi D t) at the peak load P (``peak_MPa``); Hondros'
centre stress 2 P / (pi D t) (sin 2a - a) / sin a for the jaws' arc beside it
(``hondros_centre_MPa``; ``measure.brazilian_tensile``). docs/model.md §9.

One loading stage: the jaws (grips 0: bottom, 1: top, each closing at the rate D / 2 as
a platen would) or the z platens load the disc until the load has stayed below
``drop_to`` x its peak for a further ``BRAZILIAN_CONFIRM_STRAIN`` of strain.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxdem.sample import Sample
from jaxdem.grips import make_grips
from jaxdem.lab import measure, plots
from jaxdem.lab.compression import (DEFAULT_STRAIN_RATE, ROWS_PER_PERCENT, check_loading, cli_report, cli_sample,
                                    run_settings, timing_settings,
                                    cracks, finish, prepare, result_file)
from jaxdem.lab.results import CHECKPOINT_S, LabResult
from jaxdem.lab.samples import disc_sample
from jaxdem.lab.stages import PostPeak, Progress, Stage, StageResult, WallMode, WallRows, run_stages
from jaxdem.params import MicroParams
from jaxdem.timestep import TimestepRule

F, V = WallMode.FREE, WallMode.VELOCITY
KIND = "brazilian"
ISRM_CONTACT_ARC_DEG = 10.0  # contact arc at failure under the ISRM jaws (radius 1.5 D)
JAW_SPAN_DIAMETERS = 2.5  # a jaw's arc spans at least this many mean particle diameters (docs/lab_tests.md)
JAW_MIN_PARTICLES = 3  # fewer and a rigid jaw is a point load
JAW_ARC_DEG = "isrm"  # default: isrm_jaw_arc_deg of the disc
ISRM_THICKNESS_RATIO = 0.5  # t/D of the ISRM suggested method's disc (ISRM 1978)
BRAZILIAN_CONFIRM_STRAIN = 0.002  # a Brazilian drop must last 0.2 % more strain: splitting, not seating


def isrm_disc(sample: Sample, thickness_ratio: float = ISRM_THICKNESS_RATIO) -> tuple[Sample, float, float]:
    """The disc of D = the cube's x edge and t = ``thickness_ratio`` x D carved from the
    cube (``samples.disc_sample``): (disc, D, t) in m. Raises ValueError for a ratio
    outside (0, 1] or one that does not fit the cube's y edge."""
    lo, hi = np.asarray(sample.box_lo), np.asarray(sample.box_hi)
    d = float(hi[0] - lo[0])
    if not (np.isfinite(thickness_ratio) and 0 < thickness_ratio <= 1):
        raise ValueError(f"Brazilian disc t/D must be in (0, 1] (ISRM: {ISRM_THICKNESS_RATIO}), got {thickness_ratio}")
    t = min(thickness_ratio * d, float(hi[1] - lo[1]))  # t/D = 1: the whole y edge (a cube's edges differ by ~1e-3)
    if thickness_ratio * d > (hi[1] - lo[1]) * (1 + 1e-2):
        raise ValueError(f"Brazilian disc t/D = {thickness_ratio} needs t = {1e3 * thickness_ratio * d:.1f} mm, "
                         f"more than the sample's y edge of {1e3 * (hi[1] - lo[1]):.1f} mm")
    return disc_sample(sample, d, t)


def isrm_jaw_arc_deg(disc: Sample, diameter: float) -> float:
    """The jaw arc 2 alpha (deg) closest to the ISRM method that the disc's resolution
    allows: the ISRM contact arc at failure (``ISRM_CONTACT_ARC_DEG``) or, where that is
    shorter than ``JAW_SPAN_DIAMETERS`` mean particle diameters along the rim, that
    length (a narrower rigid jaw bears on one or two particles and crushes them; the
    measured arc study is in docs/lab_tests.md), widened if needed until each jaw holds
    ``JAW_MIN_PARTICLES`` particles."""
    span = np.degrees(JAW_SPAN_DIAMETERS * 2 * float(np.mean(disc.radius)) / (diameter / 2))
    outer, polar, top = _rim(disc, diameter)
    need = [np.sort(polar[outer & (top == g)]) for g in (False, True)]
    if min(len(a) for a in need) < JAW_MIN_PARTICLES:
        raise ValueError(f"Brazilian disc rims hold {[len(a) for a in need]} outer particles "
                         f"(need >= {JAW_MIN_PARTICLES} per jaw): sample too coarse")
    fewest = 2 * max(a[JAW_MIN_PARTICLES - 1] for a in need)
    return float(max(ISRM_CONTACT_ARC_DEG, span, fewest))


def _rim(disc: Sample, diameter: float):
    """(outer, polar, top) per particle: outer surface within one mean particle diameter
    of the rim; angle (deg) from the nearer pole of the loaded (z) diameter; above the
    centre."""
    c = 0.5 * (np.asarray(disc.box_lo) + np.asarray(disc.box_hi))
    x = disc.pos - c
    rho = np.hypot(x[:, 0], x[:, 2])
    outer = rho + disc.radius >= diameter / 2 - 2 * float(np.mean(disc.radius))
    polar = np.degrees(np.arctan2(np.abs(x[:, 0]), np.abs(x[:, 2])))
    return outer, polar, x[:, 2] > 0


def jaw_members(disc: Sample, diameter: float, arc_deg: float) -> np.ndarray:
    """(N,) int: 0 for the particles of the bottom jaw, 1 for the top jaw, -1 for the disc.

    A jaw is the disc's outer layer (outer surface within one mean particle diameter of
    the rim) within +-arc_deg / 2 of the pole, made a rigid grip: a curved jaw that fits
    the carved disc exactly and spreads the load over the arc and the whole thickness,
    where a flat platen on the rough carved surface bears on its one or two highest
    particles (docs/lab_tests.md). Raises ValueError if a jaw has fewer than
    ``JAW_MIN_PARTICLES`` particles."""
    if not 0 < arc_deg < 90:
        raise ValueError(f"jaw arc must be in (0, 90) deg, got {arc_deg}")
    outer, polar, top = _rim(disc, diameter)
    member = np.where(outer & (polar <= arc_deg / 2), np.where(top, 1, 0), -1)
    counts = np.bincount(member[member >= 0], minlength=2)
    if counts.min() < JAW_MIN_PARTICLES:
        raise ValueError(f"Brazilian jaws of {arc_deg} deg hold {counts.tolist()} particles (need >= "
                         f"{JAW_MIN_PARTICLES} each): sample too coarse or arc too small")
    return member


def jawed(disc: Sample, member: np.ndarray) -> Sample:
    """The disc without the bonds that touch a jaw particle (jaws push, never pull)."""
    free = member < 0
    return disc.with_bonds(free[disc.bond_i] & free[disc.bond_j])


class JawRows(WallRows):
    """Wall rows plus the jaws' load: force P = mean of the two grips' z reactions (N),
    strain = their closure / D, stress 2 P / (pi D t). These fill the z columns of
    ``force_N``, ``stress_Pa`` and ``wall_strain`` (the z walls are free), so
    stress-strain plots and files show the loading curve; rows add ``jaw_force_N`` and
    ``jaw_strain``."""

    fields = WallRows.fields + ("jaw_force_N", "jaw_strain")

    def __init__(self, state, stage: Stage, pos_ref, length_m: float, stress_per_N: float):
        super().__init__(state, stage, pos_ref)
        if state.grips is None or state.grips.mass.shape[0] != 2:
            raise ValueError("a stage loaded by jaws needs state.grips with two grips (bottom, top)")
        self.length_m, self.stress_per_N = length_m, stress_per_N

    def row(self, s, h) -> dict:
        new = super().row(s, h)
        f = np.asarray(s.grips.force)[:, 2]
        u = np.asarray(s.grips.displacement)[:, 2]
        new["jaw_force_N"] = float(0.5 * (f[1] - f[0]))  # the disc pushes the top jaw up, the bottom down
        new["jaw_strain"] = float((u[0] - u[1]) / self.length_m)
        new["stress_Pa"] = np.array(new["stress_Pa"], float)
        new["stress_Pa"][2] = self.stress_per_N * new["jaw_force_N"]
        new["force_N"] = np.array(new["force_N"], float)
        new["force_N"][2] = new["jaw_force_N"]
        new["wall_strain"] = np.array(new["wall_strain"], float)
        new["wall_strain"][2] = new["jaw_strain"]
        return new

    def load_strain(self, row: dict, end: PostPeak) -> tuple[float, float]:
        return self.stress_per_N * row["jaw_force_N"], row["jaw_strain"]


def summary(loading: StageResult, d: float, t: float, arc_deg: float | None, jaw_particles) -> dict:
    """sigma_t at the peak load P: ``peak_MPa`` = the ISRM 2 P / (pi D t) (the lab's
    definition), ``hondros_centre_MPa`` = Hondros' centre stress for the jaws' arc (the
    ISRM value for flat platens, its point-load limit); the peak force, strain, cracks."""
    r = loading.rows
    jaws = "jaw_force_N" in r
    force = r["jaw_force_N"] if jaws else r["force_N"][:, 2]
    strain = r["jaw_strain"] if jaws else r["wall_strain"][:, 2]
    kp, p_peak = measure.peak(force)
    out = {"peak_MPa": measure.brazilian_tensile(p_peak, d, t) / 1e6,
           "tensile_definition": "ISRM 2 P / (pi D t) at the peak load P",
           "hondros_centre_MPa": measure.brazilian_tensile(p_peak, d, t, arc_deg if jaws else None) / 1e6,
           "peak_force_N": p_peak, "strain_at_peak": float(strain[kp]), "E_GPa": None, "nu": None}
    out.update(cracks(r, kp))
    out.update({"disc_D_m": d, "disc_t_m": t, "disc_t_over_D": t / d, "loading": "jaws" if jaws else "flat platens"})
    if jaws:
        out.update({"jaw_arc_deg": arc_deg, "jaw_particles": jaw_particles})
    return out


def run(
    sample: Sample,
    params: MicroParams = MicroParams(),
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
    jaw_arc_deg: float | str | None = JAW_ARC_DEG,
    sigma3_MPa: float = 0.0,
    sigma2_MPa: float | None = None,
    thickness_ratio: float = ISRM_THICKNESS_RATIO,
    resume: bool = True,
    checkpoint_s: float | None = CHECKPOINT_S,
) -> LabResult:
    """A Brazilian test on the disc of t/D = ``thickness_ratio`` (default the ISRM 0.5)
    carved from the cube ``sample`` (``isrm_disc``). ``jaw_arc_deg``: contact arc 2 alpha
    (deg) of the curved jaws that load the disc (rigid grips fitted to it, see
    ``jaw_members``); "isrm" (default): ``isrm_jaw_arc_deg``; None: flat platens (the z
    walls, with the particles' friction). Either way the test ends once the load has stayed
    below ``drop_to`` x its peak for a further ``BRAZILIAN_CONFIRM_STRAIN`` of strain, so
    a local drop at the contacts that the load recovers from does not end it.
    ``strain_limit``: or past this closure / D. Other arguments as ``compression.run``;
    ``sigma3_MPa``/``sigma2_MPa`` are only recorded."""
    sigma2_MPa = sigma3_MPa if sigma2_MPa is None else sigma2_MPa
    if not 0 < dt_safety <= 1:
        raise ValueError(f"timestep safety factor must be in (0, 1], got {dt_safety}")
    check_loading(sigma3_MPa * 1e6, sigma2_MPa * 1e6, strain_rate)
    disc, d, t = isrm_disc(sample, thickness_ratio)
    end = PostPeak(axes=(2,), drop_to=drop_to, strain_limit=strain_limit, confirm_strain=BRAZILIAN_CONFIRM_STRAIN)
    member = None
    if isinstance(jaw_arc_deg, str):
        if jaw_arc_deg != "isrm":
            raise ValueError(f"jaw_arc_deg must be a number of degrees, 'isrm' or None (flat platens), "
                             f"got {jaw_arc_deg!r}")
        jaw_arc_deg = isrm_jaw_arc_deg(disc, d)
    if jaw_arc_deg is not None:
        member = jaw_members(disc, d, jaw_arc_deg)
        disc = jawed(disc, member)
        # Walls all free: the jaws (rigid grips, velocity set below) carry the load.
        probe = lambda state, stage, pos_ref: JawRows(state, stage, pos_ref, d, 2 / (np.pi * d * t))  # noqa: E731
        stage = Stage("axial", (F, F, F), end=end, reset_strain=True, probe=probe)
    else:
        stage = Stage("axial", (F, F, V), strain_rate=(0, 0, strain_rate), end=end, reset_strain=True)
        # Between frictionless flat platens a disc whose two contacts are not exactly
        # aligned rotates away under the couple (force back to zero with no bond broken);
        # the platens get the particles' friction, as steel jaws would.
        if params.wall_friction == 0:
            params = dataclasses.replace(params, wall_friction=params.friction)
    t0 = time.perf_counter()
    settings = run_settings(KIND, disc, params, sigma3_MPa, sigma2_MPa, strain_rate, **timing_settings(
        dt_safety, dt, dtype, drop_to, strain_limit, record_every, chunk_records, None),
        jaw_arc_deg=jaw_arc_deg, thickness_ratio=thickness_ratio)
    path, rf = result_file(out, settings, disc, resume, checkpoint_s)
    try:
        r = _run(disc, params, dtype, dt, dt_safety, stage, strain_limit, strain_rate, member, d, t, record_every,
                 chunk_records, progress, path, rf, t0, sigma3_MPa, sigma2_MPa, jaw_arc_deg)
    finally:
        if rf is not None:
            rf.close()
    r.settings = settings
    return r


def _run(disc, params, dtype, dt, dt_safety, stage, strain_limit, strain_rate, member, d, t, record_every,
         chunk_records, progress, path, rf, t0, sigma3_MPa, sigma2_MPa, jaw_arc_deg):
    dt_user = dt
    state, model, dt = prepare(disc, params, dtype, dt, dt_safety)
    # Room for the whole strain limit (fine discs need more steps than a cube's default).
    stage = dataclasses.replace(stage, max_steps=max(stage.max_steps, int(1.2 * strain_limit / (strain_rate * dt))))
    if member is not None:
        v = strain_rate * d / 2  # each jaw closes at rate D / 2, as a platen would
        state = state.replace(grips=make_grips(member, np.asarray(state.particles.mass),
                                               velocity=[[0.0, 0.0, v], [0.0, 0.0, -v]], dtype=dtype))
    if record_every is None:
        record_every = measure.record_interval(0.01 / (strain_rate * dt), ROWS_PER_PERCENT)
    prog = Progress(progress, 0)
    try:
        state, results = run_stages(state, model, [stage], record_every, chunk_records, prog, rf,
                                    timestep=TimestepRule.of_run(dt_user, dt_safety))
    finally:
        prog.close()
    jaw_particles = None if member is None else np.bincount(member[member >= 0]).tolist()
    return finish(KIND, disc, state, results, summary(results[-1], d, t, jaw_arc_deg, jaw_particles),
                  sigma3_MPa, sigma2_MPa, t0, dt, strain_rate, path, rf)


# --- command line (``python -m jaxdem test brazilian``) -----------------------------------

def cli(args, params: MicroParams, dtype, out: Path) -> int:
    sample = cli_sample(args)
    r = run(sample, params, strain_rate=args.rate or DEFAULT_STRAIN_RATE, dtype=dtype, out=out,
            progress=not args.json)
    plots.plot(r, out / f"{Path(r.path).stem}.png")
    return cli_report(r, args.json)
