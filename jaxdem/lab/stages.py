"""Loading stages: a lab test is a short list of these, run one after the other.

A stage sets each axis's pair of walls to one mode — FREE (inactive: a free face),
SERVO (held at a target stress, SPEC 6.4) or VELOCITY (closing at a strain rate) — and
runs the engine in chunks until its end criterion holds: ``Equilibrium`` (servo stresses
within a tolerance of their targets and a small unbalanced-force ratio) or ``PostPeak``
(the loaded stress has fallen to a fraction of its peak, or a strain limit is reached).
Between chunks the host records a row of the test history (stresses, strains from walls
and from particle displacements, broken bonds), appends it to the result file and
updates the progress line.
"""
from __future__ import annotations

import enum
import sys
import time
from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from jaxdem import walls as walls_mod
from jaxdem.lab.measure import homogeneous_strain
from jaxdem.run import History, run
from jaxdem.step import Model, SimState


class WallMode(enum.Enum):
    FREE = "free"
    SERVO = "servo"
    VELOCITY = "velocity"


@dataclass(frozen=True)
class Equilibrium:
    """Servo stresses within ``stress_tol`` (relative; absolute ``abs_tol_Pa`` near zero
    targets) of their targets and median unbalanced ratio below ``unbalanced`` over the last
    chunk, for ``hold`` consecutive chunks."""

    stress_tol: float = 0.01
    abs_tol_Pa: float = 1e3
    unbalanced: float = 1e-2
    hold: int = 2


@dataclass(frozen=True)
class PostPeak:
    """Stop once the stress on ``axes`` (mean) has dropped below ``drop_to`` x its peak
    after the peak, or the axial strain exceeds ``strain_limit``. A peak counts only once
    bonds have broken since loading began (a bonded rock fails by cracking; this ignores
    seating transients of the first contacts)."""

    axes: tuple[int, ...] = (2,)
    drop_to: float = 0.8
    strain_limit: float = 0.03
    min_peak_Pa: float = 1e3
    # The drop must last this much further axial strain (the load staying below
    # drop_to x peak throughout): a local crushing drop that the load recovers from
    # does not end the test. 0: stop at the first row below (cube tests).
    confirm_strain: float = 0.0


@dataclass(frozen=True)
class Jaws:
    """The load of a stage taken from two rigid grips (``state.grips``; 0: bottom, 1:
    top) closing along z instead of from the walls: force P = mean of their z reactions
    (N), strain = their closure / ``length_m``, stress = ``stress_per_N`` x P (Pa per N;
    2 / (pi D t) for a Brazilian disc). Rows then add ``jaw_force_N`` and ``jaw_strain``
    and carry these in the z components of ``force_N``, ``stress_Pa`` and ``wall_strain``."""

    length_m: float
    stress_per_N: float


@dataclass(frozen=True)
class Stage:
    """One loading stage.

    modes: per axis (x, y, z) WallMode; target_Pa: (3,) servo targets (compression +);
    strain_rate: (3,) 1/s closing rate for VELOCITY axes (each wall moves at rate L / 2);
    end: Equilibrium or PostPeak; max_steps: hard limit (the stage reports it was hit).
    reset_strain: measure strains from the start of this stage.
    """

    name: str
    modes: tuple[WallMode, WallMode, WallMode]
    target_Pa: tuple[float, float, float] = (0.0, 0.0, 0.0)
    strain_rate: tuple[float, float, float] = (0.0, 0.0, 0.0)
    end: Equilibrium | PostPeak = field(default_factory=Equilibrium)
    max_steps: int = 200_000
    reset_strain: bool = False
    jaws: Jaws | None = None


def apply_stage_walls(state: SimState, stage: Stage) -> SimState:
    """Set the walls' modes, targets and velocities for ``stage``."""
    w = state.walls
    dtype = w.position.dtype
    active, servo, vel, target = [], [], [], []
    lengths = np.asarray(walls_mod.lengths(w))
    for axis, mode in enumerate(stage.modes):
        for side, inward in ((0, 1.0), (1, -1.0)):
            active.append(mode is not WallMode.FREE)
            servo.append(mode is WallMode.SERVO)
            target.append(stage.target_Pa[axis])
            v = stage.strain_rate[axis] * lengths[axis] / 2 if mode is WallMode.VELOCITY else 0.0
            vel.append(inward * v)
    w = w.replace(active=jnp.asarray(active), servo=jnp.asarray(servo),
                  velocity=jnp.asarray(vel, dtype), target_stress=jnp.asarray(target, dtype))
    if stage.reset_strain:
        w = w.replace(initial=w.position)
    # Another set of active walls: candidates for those (refit only if far off).
    return state.replace(walls=walls_mod.fit_capacity(w, state.particles, float(state.nlist.skin)))


def axis_stress(wall_stress: np.ndarray) -> np.ndarray:
    """(..., 3) mean stress of each axis's two walls from (..., 6) wall stresses."""
    s = np.asarray(wall_stress)
    return 0.5 * (s[..., 0::2] + s[..., 1::2])


class Progress:
    """One-line progress on stderr: stage, steps, steps/s, estimated time left."""

    def __init__(self, enabled: bool, total_hint: int = 0):
        self.enabled = bool(enabled)
        self.t0 = time.perf_counter()
        self.total = total_hint
        self.tty = sys.stderr.isatty()
        self.last = -1e9
        self.stage = None

    def update(self, stage: str, steps: int, fraction: float | None):
        if not self.enabled:
            return
        now = time.perf_counter()
        if stage != self.stage:  # rates and estimates per stage
            self.stage, self.t0 = stage, now - 1e-9
        if now - self.last < (0.2 if self.tty else 10.0):  # a log file gets a line per 10 s
            return
        self.last = now
        el = now - self.t0
        rate = steps / el if el > 0.5 else float("nan")
        eta = f", ~{el * (1 - fraction) / fraction:.0f} s left" if fraction and fraction > 0.01 else ""
        end = "" if self.tty else "\n"
        lead = "\r" if self.tty else ""
        print(f"{lead}{stage}: {steps} steps, {rate:.0f} steps/s{eta}   ", end=end, file=sys.stderr, flush=True)

    def close(self):
        if self.enabled and self.tty:
            print(file=sys.stderr)


@dataclass
class StageResult:
    name: str
    rows: dict[str, np.ndarray]
    steps: int
    ended_by: str  # "criterion" or "max_steps"


ROW_FIELDS = ("step", "time_s", "stress_Pa", "force_N", "wall_strain", "fit_strain", "volumetric_strain",
              "broken_tensile", "broken_shear", "unbalanced_ratio", "kinetic_energy_J")


def post_peak_update(end: PostPeak, info: dict, load: float, strain: float, cracks: int) -> bool:
    """One row of the ``PostPeak`` criterion: load (Pa), strain and broken bonds so far;
    ``info`` carries the peak and the drop's start between rows (start with ``{}``).
    Returns True when the stage should stop."""
    info["peak"] = max(info.get("peak", -np.inf), load)
    cracked = cracks > info.setdefault("cracks0", cracks)
    below = cracked and info["peak"] > end.min_peak_Pa and load < end.drop_to * info["peak"]
    if not below:
        info["below_since"] = None
    elif info.get("below_since") is None:
        info["below_since"] = strain
    past_peak = below and strain - info["below_since"] >= end.confirm_strain
    return bool(past_peak or strain > end.strain_limit)


def run_stage(
    state: SimState, model: Model, stage: Stage, pos_ref: np.ndarray, record_every: int = 50,
    chunk_records: int = 10, progress: Progress | None = None, on_rows=None,
) -> tuple[SimState, StageResult]:
    """Run one stage to its end criterion. ``pos_ref`` (N, 3): positions that particle-fit
    strains are measured from (updated by the caller at stage starts that reset strain).
    ``on_rows(rows)`` is called with each chunk's rows (for result files)."""
    state = apply_stage_walls(state, stage)
    fields = ROW_FIELDS + (("jaw_force_N", "jaw_strain") if stage.jaws is not None else ())
    if stage.jaws is not None and (state.grips is None or state.grips.mass.shape[0] != 2):
        raise ValueError("a stage loaded by jaws needs state.grips with two grips (bottom, top)")
    rows: dict[str, list] = {k: [] for k in fields}
    info = {"hold": 0, "peak": -np.inf, "steps": 0, "stop": False}
    servo_axes = [a for a, m in enumerate(stage.modes) if m is WallMode.SERVO]
    targets = np.asarray(stage.target_Pa, float)

    def callback(s: SimState, h: History) -> bool:
        sig = axis_stress(h["wall_stress"][-1])
        fit = np.diag(homogeneous_strain(pos_ref, np.asarray(s.particles.pos)))
        wall_strain = h["strain"][-1]
        new = {
            "step": int(h["step"][-1]), "time_s": float(h["time"][-1]), "stress_Pa": sig,
            "force_N": axis_stress(np.asarray(s.walls.force)),
            "wall_strain": wall_strain, "fit_strain": fit, "volumetric_strain": float(np.sum(fit)),
            "broken_tensile": int(h["broken_tensile"][-1]), "broken_shear": int(h["broken_shear"][-1]),
            "unbalanced_ratio": float(np.median(h["unbalanced_ratio"])),
            "kinetic_energy_J": float(h["kinetic_energy"][-1]),
        }
        if stage.jaws is not None:
            f = np.asarray(s.grips.force)[:, 2]
            u = np.asarray(s.grips.displacement)[:, 2]
            new["jaw_force_N"] = float(0.5 * (f[1] - f[0]))  # the disc pushes the top jaw up, the bottom down
            new["jaw_strain"] = float((u[0] - u[1]) / stage.jaws.length_m)
            # The jaws are the z "platens": their load and closure fill the z columns (the z
            # walls are free), so stress-strain plots and files show the loading curve.
            new["stress_Pa"] = np.array(sig, float)
            new["stress_Pa"][2] = stage.jaws.stress_per_N * new["jaw_force_N"]
            new["force_N"] = np.array(new["force_N"], float)
            new["force_N"][2] = new["jaw_force_N"]
            new["wall_strain"] = np.array(wall_strain, float)
            new["wall_strain"][2] = new["jaw_strain"]
        for k, v in new.items():
            rows[k].append(v)
        if on_rows is not None:
            on_rows({k: np.asarray([v]) for k, v in new.items()})
        info["steps"] += len(h) * record_every
        frac = None
        if isinstance(stage.end, Equilibrium):
            err = np.abs(sig[servo_axes] - targets[servo_axes])
            ok = np.all(err <= np.maximum(stage.end.stress_tol * np.abs(targets[servo_axes]), stage.end.abs_tol_Pa))
            ok = ok and new["unbalanced_ratio"] < stage.end.unbalanced
            info["hold"] = info["hold"] + 1 if ok else 0
            done = info["hold"] >= stage.end.hold
        else:
            e = stage.end
            if stage.jaws is not None:
                load = stage.jaws.stress_per_N * new["jaw_force_N"]
                strain = new["jaw_strain"]
            else:
                load = float(np.mean(sig[list(e.axes)]))
                strain = float(np.mean(wall_strain[list(e.axes)]))
            done = post_peak_update(e, info, load, strain, new["broken_tensile"] + new["broken_shear"])
            frac = min(1.0, strain / e.strain_limit)
        if progress is not None:
            progress.update(stage.name, info["steps"], frac)
        info["stop"] = done
        return done

    state, _ = run(state, model, stage.max_steps, record_every=record_every, chunk_records=chunk_records,
                   callback=callback)
    out = {k: np.asarray(v) for k, v in rows.items()}
    return state, StageResult(stage.name, out, info["steps"], "criterion" if info["stop"] else "max_steps")
