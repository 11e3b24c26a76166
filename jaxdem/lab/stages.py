"""Loading stages and the one stage runner: a lab test is a short script of stages.

A stage sets each axis's pair of walls to one mode — FREE (inactive: a free face),
SERVO (held at a target stress, docs/model.md §7, or following another axis's current
stress: ``Stage.follow``) or VELOCITY (closing at a strain rate) — or
leaves the walls as they are (``modes=None``: grips carry the load), and runs the engine
in chunks until its end criterion holds. Between chunks the host records a row of the
test history with the stage's probe (``WallRows``: stresses, strains from walls and from
particle displacements, broken bonds; a test may bring its own, e.g. grip forces), hands
it to the result file and updates the progress line.

End criteria (each written once, all used through ``end_update``):
``Equilibrium`` (servo stresses within a tolerance of their targets and a small
unbalanced-force ratio), ``PostPeak`` (the loaded stress has fallen to a fraction of its
peak once bonds have broken, or it has stopped rising — a block sliding on its joints
breaks no bond —, or a strain limit is reached first: then no peak; ``post_peak_update``),
``Hold`` (a row value within a tolerance of a target for some rows), ``Reach`` (a row
value reaches a target) and ``AnyOf`` (the first of several that holds).

Loading rate: a stage with a ``RateSchedule`` closes its VELOCITY walls ``fast`` x its
strain rate while the response is elastic and drops to its strain rate for good once
the load-strain curve bends (``rate_switch_update``; docs/model.md §9). Rows stay at the
same strain spacing: the engine runs chunks of ``chunk_steps`` steps and a row is taken
every chunk in the fast phase, every ``record_every // chunk_steps`` chunks otherwise.

Timestep: with a ``TimestepRule`` the runner re-checks the critical timestep between
chunks (contacts form and joints stiffen under load) and reduces dt, or refuses a fixed
dt (``timestep.limit_timestep``; docs/model.md §3).

Resume: with a result file that checkpoints (``results.ResultFile``), ``run_stages`` saves
the state and its position (stage, rows, end-criterion state, steps, dt) after a chunk
every ``checkpoint_s`` seconds and when interrupted (``Interrupted``), and continues from
the file's ``resume_point``: the same chunks follow, so the result is the uninterrupted one.
"""
from __future__ import annotations

import copy
import enum
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from jaxdem import walls as walls_mod
from jaxdem.lab.measure import homogeneous_strain
from jaxdem.run import History, run
from jaxdem.state import Model, SimState
from jaxdem.timestep import TimestepRule, limit_timestep


class ConfinementFailure(ValueError):
    """A stage that sets the confinement ended because the sample failed under it."""


class NoEquilibrium(RuntimeError):
    """A stage that sets the confinement reached its step limit before equilibrium."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C / SIGTERM during a run; the message says what was saved and how to resume."""


class WallMode(enum.Enum):
    FREE = "free"
    SERVO = "servo"
    VELOCITY = "velocity"


@dataclass(frozen=True)
class Equilibrium:
    """Servo stresses within ``stress_tol`` (relative; absolute ``abs_tol_Pa`` near zero
    targets) of their targets and median unbalanced ratio below ``unbalanced`` over the last
    chunk, for ``hold`` consecutive chunks. A wall strain beyond ``strain_limit`` (either
    sign) ends the stage instead (reason ``"collapse"``): the sample failed under the
    confinement being set (``run_stages`` raises ``ConfinementFailure``)."""

    stress_tol: float = 0.01
    abs_tol_Pa: float = 1e3
    unbalanced: float = 1e-3  # chosen from the tolerance study (docs/lab_tests.md, "Equilibrium tolerance")
    hold: int = 2
    # A jointed 300-particle block compacts by 10.5 % on its way to 8 MPa isotropic and
    # reaches equilibrium; a sample that flows out runs past 20 % (docs/lab_tests.md).
    strain_limit: float = 0.2


@dataclass(frozen=True)
class PostPeak:
    """Stop once the load (the probe's: by default the stress on ``axes``, mean) has
    dropped below ``drop_to`` x its peak after the peak (reason ``"failure"``), or has
    stopped rising (reason ``"plateau"``: not above (1 + ``plateau_rise``) x a load
    reached ``plateau_strain`` of strain before; 0: off), or the strain exceeds
    ``strain_limit`` (reason ``"strain_limit"``: the peak was not reached). A drop counts
    only once bonds have broken since the stage began (a bonded rock fails by cracking;
    this ignores seating transients of the first contacts) and above ``min_peak_Pa``; a
    block sliding on its joints breaks no bond and ends by the plateau."""

    axes: tuple[int, ...] = (2,)
    drop_to: float = 0.8
    strain_limit: float = 0.03
    min_peak_Pa: float = 1e3
    # The drop must last this much further strain (the load staying below drop_to x peak
    # throughout): a local crushing drop that the load recovers from does not end the
    # test. 0: stop at the first row below (cube tests).
    confirm_strain: float = 0.0
    plateau_strain: float = 0.0
    plateau_rise: float = 0.01


@dataclass(frozen=True)
class Hold:
    """``row[key]`` within ``rel_tol`` x |target| of ``target`` for ``rows`` consecutive rows."""

    key: str
    target: float
    rel_tol: float = 0.01
    rows: int = 3
    reason: str = "held"


@dataclass(frozen=True)
class Reach:
    """``row[key]`` at or above ``target``."""

    key: str
    target: float
    reason: str = "reached"


@dataclass(frozen=True)
class AnyOf:
    """The first of ``ends`` (in order) that holds ends the stage, with its reason."""

    ends: tuple


@dataclass(frozen=True)
class RateSchedule:
    """Fast while elastic: the VELOCITY walls close at ``fast`` x the stage's strain rate
    until the secant modulus of the load (the ``PostPeak`` probe's load and strain, from the
    row where the walls reached the fast rate, once the load has doubled since) has fallen
    below (1 - ``bend``) x its largest value so far, or broken bonds
    since the stage began exceed ``cracks`` x the sample's bonds; then at the stage's rate
    to the end. The chord must also exceed ``min_load_Pa``. The rate changes by at most a
    factor ``ramp`` per chunk, up from the stage's rate at the start and down at the
    switch: a sudden start or stop of the platen sends a wave through the sample that
    shifts its strain or breaks bonds (docs/model.md §9)."""

    fast: float = 10.0
    bend: float = 0.05  # above the fast phase's ~2 % stress oscillations (measured: 0.02 switched at 9 % of the peak)
    cracks: float = 0.01
    min_load_Pa: float = 1e4
    ramp: float = 1.2

    def __post_init__(self):
        if not (self.fast >= 1 and self.bend > 0 and self.cracks > 0 and self.ramp > 1):
            raise ValueError(f"rate schedule needs fast >= 1, bend > 0 and cracks > 0, got {self}")


def rate_switch_update(schedule: RateSchedule, info: dict, load: float, strain: float, cracks: int,
                       bonds: int, at_speed: bool = True) -> bool:
    """One row of a ``RateSchedule``: True once the fast phase should end (and after).
    ``at_speed``: the walls have reached the fast rate; before, only the cracks count (the
    secant falls while the rate ramps up: the lag of the sample behind its platens grows)."""
    if info.get("slow"):
        return True
    info.setdefault("cracks0", cracks)
    if at_speed and "load0" not in info:  # the chord starts where the walls reached speed
        info.update(load0=load, strain0=strain, secant_max=0.0)
    d_load, d_strain = load - info.get("load0", 0.0), strain - info.get("strain0", 0.0)
    # A chord at least as long as the load it starts from: the fast phase's stress
    # oscillations (~2 % of the load) move a shorter one by more than ``bend``.
    if at_speed and d_load > max(schedule.min_load_Pa, info["load0"]) and d_strain > 0:
        secant = d_load / d_strain
        info["secant_max"] = max(info["secant_max"], secant)
        info["slow"] = secant < (1 - schedule.bend) * info["secant_max"]
    info["slow"] = info.get("slow", False) or cracks - info["cracks0"] > schedule.cracks * bonds
    return info["slow"]


def scale_wall_velocity(state: SimState, factor: float) -> SimState:
    """The velocity-controlled walls' velocities x ``factor`` (servo walls set their own)."""
    w = state.walls
    return state.replace(walls=w.replace(velocity=jnp.where(w.servo, w.velocity, w.velocity * factor)))


@dataclass(frozen=True)
class Stage:
    """One loading stage.

    modes: per axis (x, y, z) WallMode, or None to leave the walls as they are;
    target_Pa: (3,) servo targets (compression +); strain_rate: (3,) 1/s closing rate for
    VELOCITY axes (each wall moves at rate L / 2); end: an end criterion (see the module);
    max_steps: hard limit (the stage reports it was hit); reset_strain: measure strains
    from the start of this stage; follow: per axis, None or the axis whose current stress
    a SERVO axis follows as its target at every step (biaxial: y follows z);
    probe: the row recorder, ``probe(state, stage, pos_ref)``
    -> an object with ``row(state, history) -> dict`` and ``load_strain(row, end) ->
    (load, strain)`` (default ``WallRows``); schedule: a ``RateSchedule`` (needs a
    ``PostPeak`` end) or None (the strain rate throughout).
    """

    name: str
    modes: tuple[WallMode, WallMode, WallMode] | None
    target_Pa: tuple[float, float, float] = (0.0, 0.0, 0.0)
    strain_rate: tuple[float, float, float] = (0.0, 0.0, 0.0)
    end: Any = field(default_factory=Equilibrium)
    max_steps: int = 200_000
    reset_strain: bool = False
    probe: Any = None
    follow: tuple = (None, None, None)
    schedule: Any = None

    def __post_init__(self):
        if self.schedule is not None and not isinstance(self.end, PostPeak):
            raise ValueError(f"stage {self.name!r}: a rate schedule needs a PostPeak end, got {self.end!r}")
        for axis, f in enumerate(self.follow):
            if f is not None and (self.modes is None or self.modes[axis] is not WallMode.SERVO
                                  or f not in (0, 1, 2) or f == axis or self.follow[f] is not None):
                raise ValueError(f"stage {self.name!r}: axis {axis} cannot follow {f!r} (a SERVO axis follows "
                                 f"another axis that follows none)")


def apply_stage_walls(state: SimState, stage: Stage) -> SimState:
    """Set the walls' modes, targets and velocities for ``stage``."""
    w = state.walls
    dtype = w.position.dtype
    active, servo, vel, target, follow = [], [], [], [], []
    lengths = np.asarray(walls_mod.lengths(w))
    for axis, mode in enumerate(stage.modes):
        for side, inward in ((0, 1.0), (1, -1.0)):
            active.append(mode is not WallMode.FREE)
            servo.append(mode is WallMode.SERVO)
            target.append(stage.target_Pa[axis])
            follow.append(-1 if stage.follow[axis] is None else stage.follow[axis])
            v = stage.strain_rate[axis] * lengths[axis] / 2 if mode is WallMode.VELOCITY else 0.0
            vel.append(inward * v)
    w = w.replace(active=jnp.asarray(active), servo=jnp.asarray(servo),
                  velocity=jnp.asarray(vel, dtype), target_stress=jnp.asarray(target, dtype),
                  follow=jnp.asarray(follow, jnp.int32))
    if stage.reset_strain:
        w = w.replace(initial=w.position)
    # Another set of active walls: candidates for those (refit only if far off).
    return state.replace(walls=walls_mod.fit_capacity(w, state.particles, float(state.nlist.skin)))


def axis_stress(wall_stress: np.ndarray) -> np.ndarray:
    """(..., 3) mean stress of each axis's two walls from (..., 6) wall stresses."""
    s = np.asarray(wall_stress)
    return 0.5 * (s[..., 0::2] + s[..., 1::2])


class Progress:
    """A progress bar per stage on stderr (tqdm): stage, fraction done, elapsed and
    estimated time left, steps and steps/s (at most a line per 10 s when stderr is not a
    terminal). Disabled: silent. ``update`` takes the fraction of the stage done (None:
    unknown)."""

    def __init__(self, enabled: bool, total_hint: int = 0):
        self.enabled = bool(enabled)
        self.stage = None
        self.bar = None

    def update(self, stage: str, steps: int, fraction: float | None):
        if not self.enabled:
            return
        if stage != self.stage:  # rates and estimates per stage
            self.close()
            self.stage, self.t0 = stage, time.perf_counter()
            self.bar = tqdm(total=1.0, desc=stage, file=sys.stderr, mininterval=0.2 if sys.stderr.isatty() else 10.0,
                            bar_format="{desc}: {percentage:3.0f}%|{bar:20}| {elapsed}<{remaining}{postfix}")
        el = time.perf_counter() - self.t0
        rate = f"{steps / el:.0f}" if el > 0.5 else "-"
        self.bar.set_postfix_str(f"{steps} steps, {rate} steps/s", refresh=False)
        done = min(max(float(fraction), 0.0), 1.0) if fraction else 0.0
        self.bar.update(done - self.bar.n)

    def close(self):
        if self.bar is not None:
            self.bar.close()
            self.bar = None


PEAK_REASONS = ("failure", "plateau")  # a stage that ended by one of these reached its peak


@dataclass
class StageResult:
    name: str
    rows: dict[str, np.ndarray]
    steps: int
    ended_by: str  # "criterion" or "max_steps"
    reason: str = ""  # which criterion: "equilibrium", "failure", "plateau", "strain_limit", a Hold's or Reach's
    dt_s: float = float("nan")  # the timestep at the end of the stage
    dt_changes: list = field(default_factory=list)  # (step, dt_s) of each reduction in the stage
    rate_switch_step: int | None = None  # a RateSchedule's step from fast to the stage's rate (None: never)
    start_stress_Pa: Any = None  # (3,) axis stresses on the walls as the stage began (the last step's)

    @property
    def peak_reached(self) -> bool:
        return self.ended_by == "criterion" and self.reason in PEAK_REASONS


ROW_FIELDS = ("step", "time_s", "stress_Pa", "force_N", "wall_strain", "fit_strain", "volumetric_strain",
              "broken_tensile", "broken_shear", "unbalanced_ratio", "kinetic_energy_J")


class WallRows:
    """The default probe: a row of wall stresses (axis means), wall forces, wall strains,
    the particles' affine-fit strains (from ``pos_ref``), broken bonds, the median
    unbalanced ratio and the kinetic energy. Load and strain of a ``PostPeak``: the
    means of the stress and the wall strain over its axes."""

    fields = ROW_FIELDS

    def __init__(self, state: SimState, stage: Stage, pos_ref: np.ndarray):
        self.pos_ref = pos_ref

    def row(self, s: SimState, h: History) -> dict:
        fit = np.diag(homogeneous_strain(self.pos_ref, np.asarray(s.particles.pos)))
        return {
            "step": int(h["step"][-1]), "time_s": float(h["time"][-1]),
            "stress_Pa": axis_stress(h["wall_stress"][-1]),
            "force_N": axis_stress(np.asarray(s.walls.force)),
            "wall_strain": h["strain"][-1], "fit_strain": fit, "volumetric_strain": float(np.sum(fit)),
            "broken_tensile": int(h["broken_tensile"][-1]), "broken_shear": int(h["broken_shear"][-1]),
            "unbalanced_ratio": float(np.median(h["unbalanced_ratio"])),
            "kinetic_energy_J": float(h["kinetic_energy"][-1]),
        }

    def load_strain(self, row: dict, end: PostPeak) -> tuple[float, float]:
        axes = list(end.axes)
        return float(np.mean(row["stress_Pa"][axes])), float(np.mean(row["wall_strain"][axes]))


def post_peak_update(end: PostPeak, info: dict, load: float, strain: float, cracks: int) -> bool:
    """One row of the ``PostPeak`` criterion: load (Pa), strain and broken bonds so far;
    ``info`` carries the peak and the drop's start between rows (start with ``{}``).
    Returns True when the stage should stop (``info["reason"]`` says why)."""
    info["peak"] = max(info.get("peak", -np.inf), load)
    cracked = cracks > info.setdefault("cracks0", cracks)
    below = cracked and info["peak"] > end.min_peak_Pa and load < end.drop_to * info["peak"]
    if not below:
        info["below_since"] = None
    elif info.get("below_since") is None:
        info["below_since"] = strain
    past_peak = below and strain - info["below_since"] >= end.confirm_strain
    # Plateau: the last load that rose by more than plateau_rise, and where.
    if "rise" not in info or load > (1 + end.plateau_rise) * info["rise"]:
        info["rise"], info["rise_strain"] = load, strain
    flat = (end.plateau_strain > 0 and info["peak"] > end.min_peak_Pa
            and strain - info["rise_strain"] >= end.plateau_strain)
    info["reason"] = "failure" if past_peak else "plateau" if flat else "strain_limit"
    return bool(past_peak or flat or strain > end.strain_limit)


def end_update(end, info: dict, stage: Stage, probe, row: dict) -> tuple[bool, float | None, str]:
    """One row of an end criterion: (stop, fraction done or None, reason). ``info``
    carries the criterion's state between rows (start with ``{}``)."""
    if isinstance(end, AnyOf):
        out = [end_update(e, info.setdefault(k, {}), stage, probe, row) for k, e in enumerate(end.ends)]
        fraction = next((f for _, f, _ in out if f is not None), None)
        for done, _, why in out:
            if done:
                return True, fraction, why
        return False, fraction, ""
    if isinstance(end, Equilibrium):
        axes = [a for a, m in enumerate(stage.modes) if m is WallMode.SERVO]
        targets = np.asarray([stage.target_Pa[a] if stage.follow[a] is None else row["stress_Pa"][stage.follow[a]]
                              for a in axes], float)
        err = np.abs(row["stress_Pa"][axes] - targets)
        ok = np.all(err <= np.maximum(end.stress_tol * np.abs(targets), end.abs_tol_Pa))
        ok = ok and row["unbalanced_ratio"] < end.unbalanced
        info["hold"] = info.get("hold", 0) + 1 if ok else 0
        if np.max(np.abs(row["wall_strain"])) > end.strain_limit:
            return True, None, "collapse"
        return info["hold"] >= end.hold, None, "equilibrium"
    if isinstance(end, PostPeak):
        load, strain = probe.load_strain(row, end)
        done = post_peak_update(end, info, load, strain, row["broken_tensile"] + row["broken_shear"])
        return done, min(1.0, strain / end.strain_limit), info["reason"]
    if isinstance(end, Hold):
        ok = abs(row[end.key] - end.target) < end.rel_tol * abs(end.target)
        info["hold"] = info.get("hold", 0) + 1 if ok else 0
        return info["hold"] >= end.rows, None, end.reason
    if isinstance(end, Reach):
        v = row[end.key]
        return bool(v >= end.target), min(1.0, max(v, 0.0) / end.target), end.reason
    raise TypeError(f"unknown end criterion {end!r}")


def run_stage(
    state: SimState, model: Model, stage: Stage, pos_ref: np.ndarray, record_every: int = 50,
    chunk_records: int = 10, progress: Progress | None = None, on_rows=None, result_file=None,
    timestep: TimestepRule | None = None, chunk_steps: int | None = None, resume: dict | None = None,
    save=None,
) -> tuple[SimState, StageResult]:
    """Run one stage to its end criterion. ``pos_ref`` (N, 3): positions that particle-fit
    strains are measured from (updated by the caller at stage starts that reset strain;
    see ``run_stages``). Each row goes to ``result_file`` (a ``results.ResultFile``,
    flushed when the stage ends, also by an error) and to ``on_rows(rows)`` (one-row
    arrays) if given. ``timestep``: re-check the critical timestep at the start and after
    every chunk (``limit_timestep``): a reduced dt runs the rest of the stage (the result's
    ``dt_s`` and ``dt_changes``), a fixed one past the limit raises ``TimestepError``.
    ``chunk_steps``: engine steps per chunk (default ``record_every``; a divisor of it):
    a row every ``record_every // chunk_steps`` chunks, every chunk while a
    ``RateSchedule`` is fast (see the module).
    ``resume``: a saved position in this stage (``state`` is the saved one); ``save(state,
    rows, end_info, steps, changes, dt)``: called after every chunk (see ``run_stages``).
    A stage with a ``RateSchedule`` is not checkpointed (its rate state is not saved)."""
    start_stress = axis_stress(np.asarray(walls_mod.stresses(state.walls)))
    if stage.modes is not None and resume is None:
        state = apply_stage_walls(state, stage)
    chunk_steps = record_every if chunk_steps is None else int(chunk_steps)
    if not (1 <= chunk_steps <= record_every and record_every % chunk_steps == 0):
        raise ValueError(f"chunk_steps must divide record_every ({record_every}), got {chunk_steps}")
    stride = record_every // chunk_steps
    sched = stage.schedule
    if sched is not None:
        save = None
    bonds = int(state.bonds.i.shape[0])
    probe = (stage.probe or WallRows)(state, stage, pos_ref)
    rows: dict[str, list] = {k: [] for k in getattr(probe, "fields", ())}
    info = {"steps": 0, "stop": False, "reason": "", "model": None, "chunks": 0, "fast": sched is not None,
            "rate_switch_step": None, "factor": 1.0}
    end_info: dict = {}
    rate_info: dict = {}
    changes: list = []
    if resume is not None:
        rows.update({k: list(v) for k, v in resume["rows"].items()})
        end_info, changes, info["steps"] = copy.deepcopy(resume["end_info"]), list(resume["changes"]), resume["steps"]
        model = model.replace(dt=jnp.asarray(resume["dt"], model.dt.dtype))
    elif timestep is not None:
        new, _ = limit_timestep(state, model, timestep)
        if new is not model:
            model = new
            changes.append((int(state.step), float(model.dt)))

    def _ramping() -> bool:  # stop the run to set a new wall speed
        info["switch"] = sched is not None and info["new_factor"] != info["factor"]
        return info["switch"]

    def callback(s: SimState, h: History) -> bool:
        info["steps"] += len(h) * chunk_steps
        info["chunks"] += 1
        if sched is not None:  # the rate's next chunk: toward fast, or down after the switch
            # The first row interval at the stage's rate: the platens' start transient and the
            # first row (the deviator's origin, compression.summary) are the constant rate's.
            goal = sched.fast if info["fast"] and info["steps"] >= record_every else 1.0
            f = info["factor"]
            info["new_factor"] = min(goal, f * sched.ramp) if goal > f else max(goal, f / sched.ramp)
        fast_rows = info["fast"] and info["steps"] > record_every
        if not fast_rows and info["chunks"] % stride and info["steps"] < stage.max_steps:
            return _ramping()
        new = probe.row(s, h)
        for k, v in new.items():
            rows.setdefault(k, []).append(v)
        if result_file is not None:
            result_file.row(stage.name, new)
        if on_rows is not None:
            on_rows({k: np.asarray([v]) for k, v in new.items()})
        done, frac, why = end_update(stage.end, end_info, stage, probe, new)
        if info["fast"] and not done and rate_switch_update(
                sched, rate_info, *probe.load_strain(new, stage.end), new["broken_tensile"] + new["broken_shear"],
                bonds, info["factor"] >= sched.fast):
            info["fast"] = False  # from the next chunk down to the stage's rate, for good
            info["rate_switch_step"] = int(s.step)
            info["new_factor"] = max(1.0, info["factor"] / sched.ramp)
            info["switch_info"] = dict(rate_info, factor=info["factor"], load=new["stress_Pa"].tolist())
        if progress is not None:
            progress.update(stage.name, info["steps"], frac)
        info["stop"], info["reason"] = done, why if done else ""
        stop = done
        if not done and timestep is not None:
            new, _ = limit_timestep(s, model, timestep)
            if new is not model:  # stop this run; the stage goes on with the smaller dt
                info["model"] = new
                stop = True
        if save is not None and not done:
            nxt = info["model"] or model
            pending = changes + ([(int(s.step), float(nxt.dt))] if info["model"] is not None else [])
            save(s, rows, end_info, info["steps"], pending, float(nxt.dt))
        return stop or _ramping()

    try:
        while True:
            info["model"], info["switch"] = None, False
            state, _ = run(state, model, stage.max_steps - info["steps"], record_every=chunk_steps,
                           chunk_records=chunk_records, callback=callback)
            if info["stop"]:
                break
            if info["switch"]:
                state = scale_wall_velocity(state, info["new_factor"] / info["factor"])
                info["factor"] = info["new_factor"]
            if info["model"] is not None:
                model = info["model"]
                changes.append((int(state.step), float(model.dt)))
            elif not info["switch"]:
                break
            if info["steps"] >= stage.max_steps:
                break
    finally:
        if result_file is not None:
            result_file.flush()
    out = {k: np.asarray(v) for k, v in rows.items()}
    return state, StageResult(stage.name, out, info["steps"], "criterion" if info["stop"] else "max_steps",
                              info["reason"], float(model.dt), changes, info["rate_switch_step"], start_stress)


def run_stages(state: SimState, model: Model, stages, record_every: int, chunk_records: int = 1,
               progress: Progress | None = None, result_file=None, require_end: bool = True,
               timestep: TimestepRule | None = None, chunk_steps: int | None = None):
    """Run ``stages`` one after the other (strains of the particle fit measured from the
    start of the last stage that resets them), each with the timestep the one before
    ended with (``timestep``, ``chunk_steps``: see ``run_stage``). Every stage but the last must end by its
    criterion (``require_end``), else NoEquilibrium. Checkpoints and resume: see the
    module. Returns (state, [StageResult])."""
    results: list[StageResult] = []
    pos_ref = np.asarray(state.particles.pos)
    point = getattr(result_file, "resume_point", None)
    start, saved = 0, {}
    if point is not None:
        state = jax.tree_util.tree_map(jnp.asarray, point["state"])
        results, pos_ref, start = list(point["results"]), point["pos_ref"], point["stage_index"]

    def position(p):  # a saved position as the checkpoint holds it
        cur = {c: np.asarray(v[:p["counts"][c]]) for c, v in p["rows"].items()}
        done = {r.name: r.rows for r in results}
        return {"state": p["state"], "stage_index": p["k"], "results": list(results), "pos_ref": p["pos_ref"],
                "stage": {"rows": cur, "end_info": p["end_info"], "steps": p["steps"], "changes": p["changes"],
                          "dt": p["dt"]},
                "file_rows": {**done, stages[p["k"]].name: cur}}

    def save(s, rows, end_info, steps, changes, dt):
        saved.update(state=s, rows=rows, counts={c: len(v) for c, v in rows.items()}, k=k, pos_ref=pos_ref,
                    end_info=copy.deepcopy(end_info), steps=steps, changes=list(changes), dt=dt)
        if result_file.checkpoint_due():
            result_file.save_checkpoint(position(saved))

    can_save = getattr(result_file, "checkpoint_s", None) is not None
    try:
        for k, stage in enumerate(stages):
            if k < start:
                continue
            resume = point["stage"] if point is not None and k == start else None
            if stage.reset_strain and resume is None:
                pos_ref = np.asarray(state.particles.pos)
            state, res = run_stage(state, model, stage, pos_ref, record_every, chunk_records, progress,
                                   result_file=result_file, timestep=timestep, chunk_steps=chunk_steps,
                                   resume=resume,
                                   save=save if can_save else None)
            saved.clear()
            results.append(res)
            if res.dt_changes or resume is not None:  # a resumed stage's dt came from the checkpoint
                model = model.replace(dt=jnp.asarray(res.dt_s, model.dt.dtype))
            if require_end and res.ended_by == "max_steps" and k < len(stages) - 1:
                raise NoEquilibrium(f"stage {stage.name!r} did not reach equilibrium in {stage.max_steps} steps")
            if res.reason == "collapse" and k < len(stages) - 1:
                last = {key: v[-1] for key, v in res.rows.items()}
                limit = 100 * getattr(stage.end, "strain_limit", np.nan)
                raise ConfinementFailure(
                    f"stage {stage.name!r}: the sample failed before loading (wall strains "
                    f"{np.round(100 * last['wall_strain'], 2).tolist()} %, past {limit:g} %, at "
                    f"stresses {np.round(last['stress_Pa'] / 1e6, 3).tolist()} MPa, step {last['step']}): the "
                    f"confinement is above the sample's strength")
    except KeyboardInterrupt:
        if can_save and not saved and result_file.checkpoint_path.exists():  # between stages
            raise Interrupted(f"interrupted: the last checkpoint is in {result_file.checkpoint_path}; run the "
                              f"same command again to resume") from None
        if not (can_save and saved):
            raise
        result_file.save_checkpoint(position(saved))
        raise Interrupted(f"interrupted at step {int(saved['state'].step)}: the rows so far are in "
                          f"{result_file.partial} and a checkpoint in {result_file.checkpoint_path}; "
                          f"run the same command again to resume") from None
    return state, results
