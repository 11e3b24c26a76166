"""Runs of many steps: a pure scanned simulation (differentiable) and a checked host loop.

``simulate`` is the pure core: ``lax.scan`` over records, each record a checkpointed
``fori_loop`` of ``record_every`` steps, so reverse-mode memory grows with the number
of records, not of steps. ``run`` runs the same steps forward only (``chunk_jit``:
``record_every`` traced, no checkpointing) in chunks on the host: after each chunk it
checks the neighbour-list overflow flag (grow the capacity, redo the chunk from its
saved start: contacts are never dropped) and stability (non-finite values, a particle
moving more than a fraction of the smallest radius in one step, energy blow-up), and
stops with an error that names the step and the cause.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import neighbours
from jaxdem import walls as walls_mod
from jaxdem._pytree import pytree_dataclass
from jaxdem.scene import check_exclusion
from jaxdem.state import Model, SimState, StepInfo
from jaxdem.step import step
from jaxdem.timestep import critical_timestep


class InstabilityError(RuntimeError):
    """A run went unstable; the message names the step and the cause."""


@pytree_dataclass
class Record:
    """One row of a run's history (SI units, compression positive).

    step: () int; time: () s; wall_stress: (6,) Pa; wall_position: (6,) m; strain: (3,)
    kinetic_energy, contact_energy, bond_energy: () J; unbalanced_ratio: ();
    broken_tensile, broken_shear: () int cumulative broken bonds by mode;
    bond_damage: () sum of (1 - intact) over bonds; max_step_disp: () m (max over the record interval);
    finite: () bool (all steps of the interval finite); overflow: () bool.
    """

    step: jnp.ndarray
    time: jnp.ndarray
    wall_stress: jnp.ndarray
    wall_position: jnp.ndarray
    strain: jnp.ndarray
    kinetic_energy: jnp.ndarray
    contact_energy: jnp.ndarray
    bond_energy: jnp.ndarray
    unbalanced_ratio: jnp.ndarray
    broken_tensile: jnp.ndarray
    broken_shear: jnp.ndarray
    bond_damage: jnp.ndarray
    max_step_disp: jnp.ndarray
    finite: jnp.ndarray
    overflow: jnp.ndarray


def _record(s: SimState, info: StepInfo, max_disp, finite) -> Record:
    h = s.bonds.history
    return Record(
        step=s.step, time=s.time, wall_stress=walls_mod.stresses(s.walls), wall_position=s.walls.position,
        strain=walls_mod.strains(s.walls), kinetic_energy=info.kinetic_energy,
        contact_energy=info.contact_energy, bond_energy=info.bond_energy,
        unbalanced_ratio=info.unbalanced_ratio,
        broken_tensile=jnp.sum(h.break_mode == 1), broken_shear=jnp.sum(h.break_mode == 2),
        bond_damage=jnp.sum(1.0 - h.intact), max_step_disp=max_disp, finite=finite,
        overflow=s.nlist.overflow | s.walls.overflow,
    )


def _sqrt_checkpointed_scan(f, carry, n: int):
    """``lax.scan`` of ``f: carry -> (carry, out)`` applied ``n`` times, outputs stacked.

    Reverse mode keeps O(sqrt n) carries, not n: the n calls run in about sqrt(n) blocks
    of about sqrt(n) checkpointed calls, each block itself checkpointed (one more forward
    recomputation). Calls past n in the last block are skipped by a ``lax.cond``.
    """
    f = jax.checkpoint(f)
    b = math.isqrt(n - 1) + 1 if n > 1 else 1  # ceil(sqrt(n))
    q = -(-n // b)
    if q == 1 or b == 1:
        return jax.lax.scan(lambda c, _: f(c), carry, None, length=n)
    _, out_shape = jax.eval_shape(f, carry)

    def call(c, k):
        if q * b == n:
            return f(c)
        skip = lambda c: (c, jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), out_shape))
        return jax.lax.cond(k < n, f, skip, c)

    block = jax.checkpoint(lambda c, ks: jax.lax.scan(call, c, ks))
    carry, out = jax.lax.scan(block, carry, jnp.arange(q * b, dtype=jnp.int32).reshape(q, b))
    return carry, jax.tree_util.tree_map(lambda a: a.reshape((q * b,) + a.shape[2:])[:n], out)


def _interval(s: SimState, model: Model, n_steps, step_fn=step) -> tuple[SimState, Record]:
    """``n_steps`` steps of ``step_fn`` and the record after them. A Python int ``n_steps``
    is a static trip count (reverse-differentiable); a traced one runs forward only."""
    def body(_, carry):
        s, _info, max_disp, finite = carry
        s, info = step_fn(s, model)
        return s, info, jnp.maximum(max_disp, info.max_step_disp), finite & info.finite

    _, info0 = jax.eval_shape(step, s, model)
    zero_info = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), info0)
    carry = (s, zero_info, jnp.zeros((), s.particles.pos.dtype), jnp.ones((), bool))
    s, info, max_disp, finite = jax.lax.fori_loop(0, n_steps, body, carry)
    return s, _record(s, info, max_disp, finite)


def simulate(state: SimState, model: Model, n_records: int, record_every: int) -> tuple[SimState, Record]:
    """Pure run of ``n_records * record_every`` steps; returns the final state and a Record
    pytree whose leaves have leading axis ``n_records`` (state after each interval).

    Differentiable end to end. Reverse-mode memory: about record_every + 2 sqrt(n_records)
    states (each step checkpointed inside a record, records checkpointed in blocks of
    sqrt(n_records)), so tens of thousands of steps fit (see docs/differentiability.md).
    """
    step_ckpt = jax.checkpoint(step)
    return _sqrt_checkpointed_scan(lambda s: _interval(s, model, record_every, step_ckpt), state, n_records)


simulate_jit = jax.jit(simulate, static_argnums=(2, 3))
"""``simulate`` compiled (``n_records`` and ``record_every`` static)."""


def _chunk(state: SimState, model: Model, n_records: int, record_every) -> tuple[SimState, Record]:
    return jax.lax.scan(lambda s, _: _interval(s, model, record_every), state, None, length=n_records)


chunk_jit = jax.jit(_chunk, static_argnums=(2,))
_INT32_MAX = int(np.iinfo(np.int32).max)  # record_every travels as an int32 (state.step is one)
"""One chunk of a run as ``run`` calls it between its host checks (no overflow or
stability check of its own): ``n_records`` static, ``record_every`` a traced step count,
so runs and stages with other record intervals on the same system share one compiled
program (each interval compiled ~7-12 s of the suite's 300-particle runs). The same steps
as ``simulate``, forward only (not reverse-differentiable: the step count is traced)."""


@dataclass
class History:
    """A run's history as numpy arrays (leading axis = records); fields as in ``Record``."""

    data: dict[str, np.ndarray]

    def __getitem__(self, k: str) -> np.ndarray:
        return self.data[k]

    def __len__(self) -> int:
        return len(self.data["step"])

    @staticmethod
    def concat(parts: list["History"]) -> "History":
        if not parts:
            return History({})
        return History({k: np.concatenate([p.data[k] for p in parts]) for k in parts[0].data})


def _to_history(rec: Record) -> History:
    return History({k: np.asarray(v) for k, v in vars(rec).items()})


def check_stability(h: History, min_radius: float, max_disp_fraction: float = 0.1) -> None:
    """Raise InstabilityError naming the first bad record's step and the cause."""
    if len(h) == 0:
        return
    bad_finite = np.nonzero(~h["finite"])[0]
    if bad_finite.size:
        k = bad_finite[0]
        raise InstabilityError(
            f"non-finite positions or velocities by step {int(h['step'][k])}: the timestep is "
            f"probably above critical or a parameter is invalid"
        )
    limit = max_disp_fraction * min_radius
    bad_disp = np.nonzero(h["max_step_disp"] > limit)[0]
    if bad_disp.size:
        k = bad_disp[0]
        raise InstabilityError(
            f"a particle moved {float(h['max_step_disp'][k]):.3g} m in one step by step "
            f"{int(h['step'][k])} (limit {limit:.3g} m = {max_disp_fraction} x smallest radius): "
            f"numerical blow-up, reduce the timestep"
        )


def run(
    state: SimState,
    model: Model,
    n_steps: int,
    record_every: int = 100,
    chunk_records: int = 20,
    callback: Callable[[SimState, History], bool | None] | None = None,
    max_disp_fraction: float = 0.1,
    check_timestep: bool = True,
) -> tuple[SimState, History]:
    """Run ``n_steps`` (rounded up to whole records) with host checks between chunks.

    callback(state, chunk_history) is called after each good chunk; returning True stops
    the run early (used by loading stages for their end criteria and by progress bars).
    check_timestep: refuse up front (ValueError) a ``model.dt`` above the critical
    timestep of the starting configuration (``timestep.critical_timestep``, safety 1);
    contacts that form later are covered by the instability checks.
    Returns the final state and the concatenated history.
    """
    if n_steps < 0 or not 1 <= record_every <= _INT32_MAX or chunk_records < 1:
        raise ValueError(f"need n_steps >= 0, 1 <= record_every <= 2**31 - 1, chunk_records >= 1; got "
                         f"{n_steps}, {record_every}, {chunk_records}")
    check_exclusion(state)
    if check_timestep:
        dt, dt_crit = float(model.dt), critical_timestep(state, model)
        if not dt <= dt_crit:
            raise ValueError(
                f"run: model.dt = {dt:.4g} s is above the critical timestep {dt_crit:.4g} s of the "
                f"starting state at step {int(state.step)} (ratio {dt / dt_crit:.3g}); use a safety "
                f"factor below 1, density_scaling, or check_timestep=False"
            )
    n_records = -(-n_steps // record_every)
    min_radius = float(jnp.min(state.particles.radius))
    parts: list[History] = []
    done = 0
    while done < n_records:
        k = min(chunk_records, n_records - done)
        start = state
        new_state, rec = chunk_jit(start, model, k, np.int32(record_every))
        if bool(new_state.nlist.overflow):
            # Size from the overflowed list's peaks, rebuild at the chunk's start.
            state = grow_neighbours(start, overflowed=new_state.nlist)
            continue
        if bool(new_state.walls.overflow):
            state = start.replace(walls=walls_mod.with_capacity(start.walls, 2 * start.walls.capacity))
            continue
        h = _to_history(rec)
        check_stability(h, min_radius, max_disp_fraction)
        state = new_state
        parts.append(h)
        done += k
        if callback is not None and callback(state, h):
            break
    return state, History.concat(parts)


def grow_neighbours(state: SimState, factor: float = 2.0,
                    overflowed: neighbours.NeighbourList | None = None) -> SimState:
    """A state whose neighbour list has a larger capacity, built at the state's positions,
    contact history remapped by key. ``overflowed``: the list that overflowed later in the
    chunk (its peak counts size the new one; default the state's own list)."""
    p = state.particles
    sized_by = state.nlist if overflowed is None else overflowed
    new_nl = neighbours.grow(sized_by, p.pos, p.radius, factor)
    hist = neighbours.remap_history(state.nlist, new_nl, state.contacts)
    joints = state.joints
    if joints is not None:
        joints = joints.replace(history=neighbours.remap_history(state.nlist, new_nl, joints.history))
    return state.replace(nlist=new_nl, contacts=hist, joints=joints)
