"""Batched runs: K states of one set of shapes advanced together in one jitted step.

K stress states of one sample (the database's stress grid), K loadings, or K parameter
sets on one sample (a ``Model`` with a leading axis K, ``model_batched=True``) run as one
``vmap`` of ``step`` over a leading axis of the stacked states (``stack``, ``unstack``).
Members must share every shape: the same particles and bonds (one sample; independent
samples of other seeds have other particle and bond counts and are not batched here).

What the batch shares, and why:
- the neighbour-list rebuild: decided once for the batch (any member past skin / 2), so
  the rebuild stays a ``lax.cond`` (under ``vmap`` a per-member condition would run the
  rebuild every step); a member rebuilt early keeps every touching pair (the list is a
  superset) and its pairs in key order, so it matches its single run to round-off;
- the shapes: a list or wall capacity that overflows in any member is grown for every
  member to the batch's largest (``neighbours.resize``) and the chunk rerun;
- nothing else: a member that goes unstable (non-finite, or a particle moving more than
  ``max_disp_fraction`` x the smallest radius in one step) is reported by index with the
  cause (``run_batch``'s ``failed``) and frozen at the start of the chunk where it failed
  (its steps are discarded from then on and it takes no part in the rebuild decision or
  the growth); the other members run on unchanged.

Not differentiable (no checkpointing): gradients go through ``run.simulate``.
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import neighbours
from jaxdem import walls as walls_mod
from jaxdem.run import History, InstabilityError, Record, _record, _to_history, check_stability
from jaxdem.state import Model, SimState
from jaxdem.step import step


def stack(states) -> SimState:
    """One state with a leading axis K from K states of the same shapes and static fields."""
    states = list(states)
    if not states:
        raise ValueError("stack: no states")
    ref = jax.tree_util.tree_structure(states[0])
    for k, s in enumerate(states[1:], 1):
        if jax.tree_util.tree_structure(s) != ref:
            raise ValueError(f"stack: state {k} differs from state 0 in its structure or static fields "
                             f"(neighbour grid, capacities): a batch needs one set of shapes")
        for a, b in zip(jax.tree_util.tree_leaves(states[0]), jax.tree_util.tree_leaves(s)):
            if a.shape != b.shape:
                raise ValueError(f"stack: state {k} has an array of shape {b.shape} where state 0 has {a.shape}")
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)


def unstack(batch: SimState, k: int | None = None):
    """Member ``k`` of a batched state, or the list of all members (k None)."""
    if k is not None:
        return jax.tree_util.tree_map(lambda x: x[k], batch)
    return [unstack(batch, i) for i in range(size(batch))]


def size(batch) -> int:
    """K, the leading axis of a batched pytree."""
    return int(jax.tree_util.tree_leaves(batch)[0].shape[0])


def _where(active, new, old):
    return jax.tree_util.tree_map(
        lambda a, b: jnp.where(active.reshape(active.shape + (1,) * (a.ndim - 1)), a, b), new, old)


def batch_step(states: SimState, model: Model, active: jnp.ndarray, model_batched: bool = False):
    """One step of every active member (K,) bool; inactive members keep their state."""
    p = states.particles
    need = jax.vmap(neighbours.needs_rebuild)(states.nlist, p.pos, p.radius)
    rebuild = jnp.any(need & active)
    new, info = jax.vmap(lambda s, m: step(s, m, rebuild=rebuild),
                         in_axes=(0, 0 if model_batched else None))(states, model)
    return _where(active, new, states), info


def simulate_batch(states: SimState, model: Model, active: jnp.ndarray, n_records: int, record_every: int,
                   model_batched: bool = False) -> tuple[SimState, Record]:
    """``n_records * record_every`` steps of the batch; Record leaves (n_records, K, ...)."""

    def interval(s, _):
        def body(_, carry):
            s, _info, max_disp, finite = carry
            s, info = batch_step(s, model, active, model_batched)
            return s, info, jnp.maximum(max_disp, info.max_step_disp), finite & info.finite

        _, info0 = jax.eval_shape(lambda s: batch_step(s, model, active, model_batched), s)
        zero_info = jax.tree_util.tree_map(lambda x: jnp.zeros(x.shape, x.dtype), info0)
        k = active.shape[0]
        carry = (s, zero_info, jnp.zeros((k,), s.particles.pos.dtype), jnp.ones((k,), bool))
        s, info, max_disp, finite = jax.lax.fori_loop(0, record_every, body, carry)
        return s, jax.vmap(_record)(s, info, max_disp, finite)

    return jax.lax.scan(interval, states, None, length=n_records)


# record_every traced, as in run.chunk_jit: batches with other record intervals share one program.
simulate_batch_jit = jax.jit(simulate_batch, static_argnums=(3, 5))


def _member_history(h: History, k: int) -> History:
    return History({key: v[:, k] for key, v in h.data.items()})


def grow_batch(start: SimState, new: SimState, active: np.ndarray) -> SimState:
    """``start`` with every member's neighbour list (and wall candidates) at the largest
    capacity any active member needed in the chunk that ended in ``new``."""
    members = unstack(start)
    overflowed = unstack(new.nlist)
    lists = []
    for k, m in enumerate(members):
        nl = m.nlist
        if active[k] and bool(overflowed[k].overflow):
            p = m.particles
            nl = neighbours.grow(overflowed[k], p.pos, p.radius)
        lists.append(nl)
    caps = [max(getattr(nl, f) for nl in lists) for f in ("candidate_capacity", "capacity", "contact_capacity")]
    wall_cap = max(int(m.walls.capacity) for m in members)
    if bool(np.any(np.asarray(new.walls.overflow) & active)):
        wall_cap *= 2
    out = []
    for m, nl in zip(members, lists):
        p = m.particles
        grown = neighbours.resize(nl, p.pos, p.radius, *caps)
        joints = m.joints
        if joints is not None:
            joints = joints.replace(history=neighbours.remap_history(m.nlist, grown, joints.history))
        walls = m.walls if m.walls.capacity == wall_cap else walls_mod.with_capacity(m.walls, wall_cap)
        out.append(m.replace(nlist=grown, contacts=neighbours.remap_history(m.nlist, grown, m.contacts),
                             joints=joints, walls=walls))
    return stack(out)


def run_batch(
    states: SimState, model: Model, n_steps: int, record_every: int = 100, chunk_records: int = 20,
    model_batched: bool = False, max_disp_fraction: float = 0.1,
    callback: Callable[[SimState, list], bool | None] | None = None,
) -> tuple[SimState, list[History], dict[int, str]]:
    """Run a batch (``stack``) ``n_steps`` (whole records) with the host checks of
    ``run.run`` for each member between chunks. ``callback(states, histories)`` after
    each chunk (one ``History`` per member, that chunk's); True stops the run. Returns the
    final batch, one History per member and ``failed``: {member index: the cause}."""
    if n_steps < 0 or not 1 <= record_every <= np.iinfo(np.int32).max or chunk_records < 1:
        raise ValueError(f"run_batch: need n_steps >= 0, 1 <= record_every <= 2**31 - 1, chunk_records >= 1; got "
                         f"{n_steps}, {record_every}, {chunk_records}")
    k_members = size(states)
    active = np.ones(k_members, bool)
    failed: dict[int, str] = {}
    min_radius = np.asarray(jnp.min(states.particles.radius, axis=1))
    parts: list[list[History]] = [[] for _ in range(k_members)]
    n_records = -(-n_steps // record_every)
    done = 0
    while done < n_records and active.any():
        n = min(chunk_records, n_records - done)
        start = states
        new, rec = simulate_batch_jit(start, model, jnp.asarray(active), n, np.int32(record_every), model_batched)
        h = _to_history(rec)
        bad = np.zeros(k_members, bool)
        for k in np.flatnonzero(active):
            try:
                check_stability(_member_history(h, k), float(min_radius[k]), max_disp_fraction)
            except InstabilityError as e:
                failed[int(k)], bad[k] = f"member {k}: {e}", True
        if bad.any():  # freeze them at the chunk's start; the others' chunk stands
            active &= ~bad
            new = _where(jnp.asarray(~bad), new, start)
        overflow = (np.asarray(new.nlist.overflow) | np.asarray(new.walls.overflow)) & active
        if overflow.any():
            states = grow_batch(start, new, active)
            continue
        states = new
        chunk = [_member_history(h, k) for k in range(k_members)]
        for k in range(k_members):
            if k not in failed:
                parts[k].append(chunk[k])
        done += n
        if callback is not None and callback(states, chunk):
            break
    return states, [History.concat(p) for p in parts], failed
