"""Gradients of a scalar taken from a run with respect to the micro-parameters, by name.

    report = micro_gradient(state, params, axial_stress, n_records=10, record_every=100, dt=dt)
    report.value                    # f, in the objective's units (Pa for a stress)
    report.gradient["E_c"]          # d f / d E_c (Pa / Pa)
    report.log_gradient["E_c"]      # d f / d ln E_c = E_c d f / d E_c (Pa), for calibration
    report.ok, report.problems      # finite, not exploding (and agreeing with a FD probe)

The gradient is reverse mode (``jax.value_and_grad``) through the whole checkpointed
``simulate`` scan. Two smoothings make it meaningful (see docs/differentiability.md):

* ``damping_smoothing`` (kappa, default 1): PFC's local damping uses sign(v), whose
  derivative is zero; the tangent dynamics then misses the force jump at every velocity
  reversal and grows exponentially (docs/differentiability.md). ``integrate.local_damping`` with kappa > 0 replaces sign(v) near
  reversals by a bounded smooth function. Forward runs to compare with must use the
  same kappa (``make_model``).
* ``softening`` (eps, default 0 = brittle) of the parallel bond: with eps > 0 a bond
  fails over an exceedance band eps instead of in one step, so gradients of peak
  strength exist.

Past failure the dynamics is chaotic: gradients through long runs grow with the number
of steps until they no longer predict the change of the objective. ``GradientReport``
flags that: non-finite entries, a log-sensitivity |d ln f / d ln p| above
``max_sensitivity``, and optionally (``verify_step``) a directional central finite
difference along the gradient that disagrees with it. ``on_bad`` chooses warn (default),
raise or ignore.
"""
from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import genesis
from jaxdem import walls as walls_mod
from jaxdem.params import MicroParams
from jaxdem.run import Record, simulate
from jaxdem.sample import Sample
from jaxdem.state import Model, SimState

Objective = Callable[[SimState, Record], jnp.ndarray]

# Where each micro-parameter lives in the Model pytree (E_c and k_ratio also set the
# sphere-wall contact, as in ``MicroParams.model``).
_MODEL_LEAVES: dict[str, tuple[tuple[str, str | None], ...]] = {
    "E_c": (("contact", "E_c"), ("wall_contact", "E_c")),
    "k_ratio": (("contact", "k_ratio"), ("wall_contact", "k_ratio")),
    "friction": (("contact", "friction"),),
    "wall_friction": (("wall_contact", "friction"),),
    "Ebar_c": (("bond", "Ebar_c"),),
    "k_ratio_bar": (("bond", "k_ratio_bar"),),
    "radius_multiplier": (("bond", "radius_multiplier"),),
    "beta": (("bond", "beta"),),
    "friction_angle_bar_deg": (("bond", "friction_angle_bar_deg"),),
    "damping": (("damping", None),),
}
# Per-bond strengths live in the state: strength = mean + std * score.
_STRENGTH = ("bond_strength_mean", "bond_strength_std")
NAMES = tuple(_MODEL_LEAVES) + _STRENGTH
DEFAULT_NAMES = ("E_c", "Ebar_c", "k_ratio", "k_ratio_bar", "friction", "radius_multiplier")


# ------------------------------------------------------------------ objectives


def axial_stress(final: SimState, records: Record) -> jnp.ndarray:
    """() Pa: mean stress of the two z walls (platens) in the last step, compression positive."""
    return jnp.mean(walls_mod.stresses(final.walls)[4:6])


def smooth_max(x: jnp.ndarray, temperature) -> jnp.ndarray:
    """T logsumexp(x / T): a smooth maximum of x, in [max x, max x + T ln len(x)]."""
    return temperature * jax.scipy.special.logsumexp(x / temperature)


@functools.lru_cache(maxsize=None)
def peak_axial_stress(temperature: float = 0.0) -> Objective:
    """Objective: peak over the records of the mean z-wall stress (Pa).

    temperature (Pa) > 0 takes ``smooth_max`` (it exceeds the max by at most
    T ln n_records); 0 takes the max itself (its gradient is that of the largest record).
    Cached, so the same temperature gives the same function (and compiled code).
    """
    if not temperature >= 0:
        raise ValueError(f"peak_axial_stress: temperature = {temperature} Pa must be >= 0")

    def peak(final: SimState, records: Record) -> jnp.ndarray:
        s = jnp.mean(records.wall_stress[:, 4:6], axis=1)
        return smooth_max(s, temperature) if temperature > 0 else jnp.max(s)

    peak.__name__ = f"peak_axial_stress_T{temperature:g}"
    return peak


# ------------------------------------------------------------------ parameters


def _check_names(names: Sequence[str]) -> tuple[str, ...]:
    names = tuple(names)
    if not names:
        raise ValueError("micro_gradient: names is empty")
    for n in names:
        if n not in NAMES:
            raise ValueError(f"micro_gradient: unknown micro-parameter {n!r}; known: {', '.join(NAMES)}")
    if len(set(names)) != len(names):
        raise ValueError(f"micro_gradient: names {names} has duplicates")
    return names


def make_model(params: MicroParams, dt: float, dtype=jnp.float64, softening: float = 0.0,
               damping_smoothing: float = 1.0) -> Model:
    """The Model that ``micro_gradient`` differentiates (use it for forward runs to compare)."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"micro_gradient: dt = {dt} s must be finite and > 0")
    if not damping_smoothing >= 0:
        raise ValueError(f"micro_gradient: damping_smoothing = {damping_smoothing} must be >= 0")
    return params.model(dt, dtype, softening).replace(damping_smoothing=float(damping_smoothing))


def _scores(state: SimState, params: MicroParams, names) -> tuple:
    """Standard scores of the per-bond strengths (B,) x 2, recovered from the state."""
    if not any(n in _STRENGTH for n in names):
        return ()
    if not params.bond_strength_std > 0:
        raise ValueError("micro_gradient: gradients w.r.t. bond strengths need params.bond_strength_std > 0 "
                         f"(got {params.bond_strength_std} Pa): the per-bond scores come from the state")
    h = state.bonds.history
    return tuple((s - params.bond_strength_mean) / params.bond_strength_std
                 for s in (h.tensile_strength, h.cohesion / params.bond_cohesion_ratio))


def apply_params(x, names, state: SimState, model: Model, scores: tuple, base: dict) -> tuple[SimState, Model]:
    """State and model with micro-parameter ``names[k]`` set to ``x[k]`` (traceable in ``x``).

    ``scores`` and ``base`` come from ``prepare``: the per-bond strength scores (empty unless
    a bond strength is among ``names``) and the strength mean and spread not in ``names``.
    """
    for k, name in enumerate(names):
        for part, leaf in _MODEL_LEAVES.get(name, ()):
            if leaf is None:
                model = model.replace(**{part: x[k]})
            else:
                model = model.replace(**{part: getattr(model, part).replace(**{leaf: x[k]})})
    if scores:
        v = dict(base)
        v.update({n: x[k] for k, n in enumerate(names)})
        # Bonds floored at genesis (far below 4 standard deviations) get slope 1 here.
        t, c = (v["bond_strength_mean"] + v["bond_strength_std"] * z for z in scores)
        c = c * v["bond_cohesion_ratio"]
        h = state.bonds.history.replace(tensile_strength=t, cohesion=c)
        state = state.replace(bonds=state.bonds.replace(history=h))
    return state, model


def _value(x, state, model, scores, base, names, objective, n_records, record_every):
    s, m = apply_params(x, names, state, model, scores, base)
    final, rec = simulate(s, m, n_records, record_every)
    return objective(final, rec)


_STATIC = ("names", "objective", "n_records", "record_every")
value_jit = jax.jit(_value, static_argnames=_STATIC)
"""Compiled f(x): ``value_jit(x, state, model, scores, base, names=, objective=, n_records=,
record_every=)``, the objective after ``simulate`` of the state and model with the
micro-parameters ``names`` set to ``x`` (``apply_params``; the arguments from ``prepare``)."""
value_and_grad_jit = jax.jit(jax.value_and_grad(_value), static_argnames=_STATIC)
"""Compiled (f(x), df/dx) (reverse mode), same arguments as ``value_jit``."""


def prepare(state, params, names, n_records, record_every, dt, softening, damping_smoothing):
    """Check the arguments of ``micro_gradient`` and return (names, model, scores, base, x0):
    the names as a tuple, the ``make_model`` Model, the per-bond strength scores and the
    strength mean and spread (for ``apply_params``), and the parameter values x0 (n,)."""
    names = _check_names(names)
    if int(n_records) != n_records or n_records < 1 or int(record_every) != record_every or record_every < 1:
        raise ValueError(f"micro_gradient: n_records = {n_records} and record_every = {record_every} "
                         "must be positive integers")
    model = make_model(params, dt, state.particles.pos.dtype, softening, damping_smoothing)
    scores = _scores(state, params, names)
    base = {n: float(getattr(params, n)) for n in _STRENGTH + ("bond_cohesion_ratio",)}
    x0 = np.array([float(getattr(params, n)) for n in names])
    return names, model, scores, base, x0


# ------------------------------------------------------------------ public API


@dataclass(frozen=True)
class GradientReport:
    """A gradient and whether to trust it (SI units).

    value:        f at ``params``, in the objective's units
    params:       {name: value} where the gradient was taken
    gradient:     {name: d f / d p}
    log_gradient: {name: d f / d ln p = p d f / d p} (units of f; 0 where p = 0)
    sensitivity:  {name: |p d f / d p| / |f|}, the relative change of f per relative
                  change of p (inf if f = 0 and the gradient is not)
    finite:       every entry of the gradient and the value is finite
    check:        relative mismatch of the directional finite-difference probe, or None
    problems:     human-readable reasons the gradient is not trustworthy (empty: ok)
    """

    value: float
    params: dict
    gradient: dict
    log_gradient: dict
    sensitivity: dict
    finite: bool
    check: float | None
    problems: tuple

    @property
    def ok(self) -> bool:
        return not self.problems

    def raise_if_bad(self) -> "GradientReport":
        if self.problems:
            raise GradientError("; ".join(self.problems))
        return self


class GradientError(RuntimeError):
    """A gradient through a run is non-finite or no longer predicts the objective."""


def micro_gradient(
    state: SimState,
    params: MicroParams,
    objective: Objective,
    n_records: int,
    record_every: int,
    dt: float,
    names: Sequence[str] = DEFAULT_NAMES,
    softening: float = 0.0,
    damping_smoothing: float = 1.0,
    max_sensitivity: float = 1e3,
    verify_step: float | None = None,
    verify_tol: float = 0.1,
    on_bad: str = "warn",
) -> GradientReport:
    """Value and gradient of ``objective(final_state, records)`` after
    ``simulate(state, model, n_records, record_every)`` w.r.t. the micro-parameters ``names``.

    state: the run's start (loading set up: wall velocities, servo); its bond strengths are
      those of ``params`` (as from ``genesis.to_state``); params: where to differentiate.
    dt: timestep (s), held fixed. softening: the bond law's eps. damping_smoothing: kappa
      of the local damping (see module docstring; >= damping / 2 for usable gradients).
    max_sensitivity: flag |d ln f / d ln p| above this as exploding (elastic responses
      are O(1): the axial stress is about proportional to E_c).
    verify_step: if given (h > 0), also evaluate f at exp(+-h u) times the parameters, u
      the unit log-gradient direction, and flag a relative mismatch above ``verify_tol``
      between that central difference and |log-gradient| (2 more runs).
    on_bad: "warn" (a RuntimeWarning naming the problems), "raise" (GradientError) or "ignore".
    Names: any of ``NAMES``: the Model's micro-parameters and bond_strength_mean/std.
    """
    if on_bad not in ("warn", "raise", "ignore"):
        raise ValueError(f"micro_gradient: on_bad = {on_bad!r} must be 'warn', 'raise' or 'ignore'")
    if not max_sensitivity > 0:
        raise ValueError(f"micro_gradient: max_sensitivity = {max_sensitivity} must be > 0")
    if verify_step is not None and not verify_step > 0:
        raise ValueError(f"micro_gradient: verify_step = {verify_step} must be > 0")
    names, model, scores, base, x0 = prepare(state, params, names, n_records, record_every, dt,
                                              softening, damping_smoothing)
    static = dict(names=names, objective=objective, n_records=int(n_records), record_every=int(record_every))
    val, g = value_and_grad_jit(jnp.asarray(x0), state, model, scores, base, **static)
    val, g = float(val), np.asarray(g, np.float64)
    logg = g * x0
    problems = []
    finite = bool(np.isfinite(val) and np.all(np.isfinite(g)))
    if not finite:
        bad = [n for n, v in zip(names, g) if not np.isfinite(v)]
        problems.append(f"non-finite gradient w.r.t. {', '.join(bad) or 'the value'}")
    with np.errstate(divide="ignore", invalid="ignore"):
        sens = np.where(logg == 0, 0.0, np.abs(logg) / abs(val)) if val != 0 else np.where(logg == 0, 0.0, np.inf)
    if finite:
        worst = int(np.argmax(sens))
        if sens[worst] > max_sensitivity:
            problems.append(
                f"exploding gradient: |d ln f / d ln {names[worst]}| = {sens[worst]:.3g} > {max_sensitivity:g} "
                f"after {n_records * record_every} steps (chaotic run or near-brittle failure: fewer steps, "
                f"larger softening)")
    check = None
    if verify_step is not None and finite:
        norm = float(np.linalg.norm(logg))
        if norm > 0:
            u = logg / norm
            fp, fm = (float(value_jit(jnp.asarray(x0 * np.exp(s * verify_step * u)), state, model, scores, base,
                                       **static)) for s in (1.0, -1.0))
            fd = (fp - fm) / (2 * verify_step)
            check = abs(fd - norm) / max(abs(fd), norm)
            if not check <= verify_tol:
                problems.append(
                    f"gradient disagrees with a finite difference along it: {norm:.4g} vs {fd:.4g} per unit "
                    f"ln p (relative mismatch {check:.3g} > {verify_tol:g}, step {verify_step:g})")
    report = GradientReport(
        value=val, params=dict(zip(names, x0.tolist())), gradient=dict(zip(names, g.tolist())),
        log_gradient=dict(zip(names, logg.tolist())), sensitivity=dict(zip(names, sens.tolist())),
        finite=finite, check=check, problems=tuple(problems),
    )
    if problems and on_bad == "raise":
        report.raise_if_bad()
    if problems and on_bad == "warn":
        warnings.warn("micro_gradient: " + "; ".join(problems), RuntimeWarning, stacklevel=2)
    return report


def finite_difference(
    state: SimState,
    params: MicroParams,
    objective: Objective,
    n_records: int,
    record_every: int,
    dt: float,
    names: Sequence[str] = DEFAULT_NAMES,
    softening: float = 0.0,
    damping_smoothing: float = 1.0,
    rel_step: float | dict = 1e-5,
) -> dict:
    """Central differences {name: (f(p + h) - f(p - h)) / (2 h)}, h = rel_step |p| (rel_step
    itself, in p's units, where p = 0); same arguments as ``micro_gradient``. 2 runs per name.
    rel_step may be a {name: step} dict (names missing from it get 1e-5)."""
    steps = rel_step if isinstance(rel_step, dict) else {}
    default = 1e-5 if isinstance(rel_step, dict) else rel_step
    for n, v in [("default", default), *steps.items()]:
        if not v > 0:
            raise ValueError(f"finite_difference: rel_step for {n} = {v} must be > 0")
    names, model, scores, base, x0 = prepare(state, params, names, n_records, record_every, dt,
                                              softening, damping_smoothing)
    static = dict(names=names, objective=objective, n_records=int(n_records), record_every=int(record_every))
    out = {}
    for k, name in enumerate(names):
        rs = steps.get(name, default)
        h = rs * abs(x0[k]) if x0[k] != 0 else rs
        f = []
        for s in (1.0, -1.0):
            x = x0.copy()
            x[k] += s * h
            f.append(float(value_jit(jnp.asarray(x), state, model, scores, base, **static)))
        out[name] = (f[0] - f[1]) / (2 * h)
    return out


def value(state, params, objective, n_records, record_every, dt, names: Sequence[str] = DEFAULT_NAMES,
          softening=0.0, damping_smoothing=1.0) -> float:
    """f at ``params`` (one forward run; the compiled code of ``finite_difference`` for the same names)."""
    names, model, scores, base, x0 = prepare(state, params, names, n_records, record_every, dt,
                                              softening, damping_smoothing)
    return float(value_jit(jnp.asarray(x0), state, model, scores, base, names=names, objective=objective,
                            n_records=int(n_records), record_every=int(record_every)))


# ------------------------------------------------------------------ small samples


def lattice_sample(cells: int = 2, seed: int = 0, radius: float = 1e-3, radius_spread: float = 0.05,
                   jitter: float = 0.02, bond_gap: float = 0.2) -> Sample:
    """A small bonded cube for gradient studies: an FCC lattice of ``cells``^3 unit cells
    (faces included: 63 spheres for 2 cells, 172 for 3), nearest neighbours touching at
    ``radius`` (m); radii uniform in [1 - radius_spread, 1] x radius, centres jittered by a
    normal law of std ``jitter`` x radius, each radius then capped at half the distance
    to its nearest neighbour (no sphere starts overlapping another), bonds on gaps below ``bond_gap`` x radius; walls
    on the outermost sphere surfaces. Reproducible from ``seed``.
    """
    if int(cells) != cells or cells < 1:
        raise ValueError(f"lattice_sample: cells = {cells} must be a positive integer")
    if not (radius > 0 and 0 <= radius_spread < 1 and jitter >= 0 and bond_gap >= 0):
        raise ValueError(f"lattice_sample: need radius > 0, 0 <= radius_spread < 1, jitter >= 0, bond_gap >= 0; "
                         f"got {radius}, {radius_spread}, {jitter}, {bond_gap}")
    rng = np.random.default_rng(seed)
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    grid = np.stack(np.meshgrid(*[np.arange(cells + 1)] * 3, indexing="ij"), -1).reshape(-1, 1, 3)
    pts = (grid + basis[None]).reshape(-1, 3)
    pts = pts[np.all(pts <= cells + 1e-9, axis=1)]
    pos = pts * (2 * math.sqrt(2) * radius)
    r = radius * rng.uniform(1 - radius_spread, 1.0, len(pos))
    pos = pos + rng.normal(0.0, jitter * radius, pos.shape)
    # No sphere reaches past half the distance to a neighbour: no initial overlap (force).
    ni, nj = genesis.bond_pairs(pos, np.full(len(pos), radius), 0.5 * radius)
    half = 0.5 * np.linalg.norm(pos[nj] - pos[ni], axis=1)
    reach = np.full(len(pos), np.inf)
    np.minimum.at(reach, ni, half)
    np.minimum.at(reach, nj, half)
    r = np.minimum(r, reach)
    bi, bj = genesis.bond_pairs(pos, r, bond_gap * radius)
    lo, hi = (pos - r[:, None]).min(0), (pos + r[:, None]).max(0)
    return Sample(pos=pos, radius=r, box_lo=lo, box_hi=hi, bond_i=bi, bond_j=bj,
                          bond_score=rng.standard_normal(bi.size), seed=int(seed),
                          report={"lattice": "fcc", "cells": int(cells), "particles": len(pos), "bonds": int(bi.size)})
