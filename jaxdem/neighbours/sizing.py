"""Host-side sizing (not jitted): ``allocate`` a list for a configuration, ``grow`` one
that overflowed, and the rounding rule of per-step compacted capacities
(``vector_multiple``).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import _host as host
from jaxdem.neighbours.builder import _scan_pairs
from jaxdem.neighbours.cells import _CELL_MARGIN, _grid, _nth_candidate, _ranges
from jaxdem.neighbours.compaction import touching_now
from jaxdem.neighbours.keys import exclusion_table, pad_key, pair_key
from jaxdem.neighbours.nlist import NeighbourList


def vector_multiple(n: int) -> int:
    """``n`` rounded up to a multiple of 8, for the capacities of per-step compacted arrays
    (touching slots, wall candidates): XLA's CPU code computes a tail shorter than its
    vector width with scalar instructions that round differently (a capacity off the
    multiple changes results in the last bit), so every entry gets the same arithmetic
    whatever the capacity."""
    return -(-int(n) // 8) * 8


def _host_inputs(pos, radius, where: str):
    pos = np.asarray(pos)
    radius = np.asarray(radius)
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 1:
        raise ValueError(f"{where}: pos must have shape (N, 3) with N >= 1, got {pos.shape}")
    if radius.shape != (pos.shape[0],):
        raise ValueError(f"{where}: radius must have shape ({pos.shape[0]},), got {radius.shape}")
    if not np.all(np.isfinite(pos)):
        raise ValueError(f"{where}: pos has non-finite values")
    if not np.all(np.isfinite(radius) & (radius > 0)):
        raise ValueError(f"{where}: radius must be finite and > 0, min is {radius.min()!r}")
    return pos, radius


class _Sizer:
    """Host-side counts for one configuration in the list's dtype, in numpy (the build's
    own cell scan with ``xp=numpy``): sizing compiles nothing."""

    def __init__(self, pos, radius, skin, origin, cell, dims, exclude):
        dt = np.asarray(pos).dtype
        self.args = (np.asarray(pos), np.asarray(radius, dt), np.asarray(skin, dt))
        self.grid = (np.asarray(origin, dt), np.asarray(cell, dt))
        self.dims = dims
        self.exclude = np.asarray(exclude, np.int32)

    def most_candidates(self) -> int:
        _, lo, hi = _ranges(self.args[0], *self.grid, self.dims, np)
        return int(np.max(np.sum(hi - lo, axis=1)))

    def scan(self, cap: int):
        return _scan_pairs(*self.args, *self.grid, self.dims, cap, self.exclude, np)

    def pairs(self, cap: int) -> int:
        return int(np.sum(self.scan(cap)[3], dtype=np.int64))


def _host_build(template: NeighbourList, sizer: _Sizer) -> NeighbourList:
    """``build(template, pos, radius)`` on the host in numpy, equal to it slot for slot: the
    same cell scan, the close candidates taken in the same (row, column) order (the first
    P of them when they do not fit), sorted by pair key. A new list costs no compilation."""
    pos, radius, _ = sizer.args
    n, cap_p = pos.shape[0], template.capacity
    order, lo, hi, close, most = sizer.scan(template.candidate_capacity)
    rows, cols = np.nonzero(close)
    n_pairs = rows.size
    rows, cols = rows[:cap_p], cols[:cap_p]
    a, b = order[rows], order[_nth_candidate(lo[rows], hi[rows], cols.astype(np.int32), np)[0]]
    key = np.full(cap_p, pad_key(n), np.int64)
    key[: rows.size] = np.sort(pair_key(np.minimum(a, b), np.maximum(a, b), n))
    valid = key < pad_key(n)
    i = np.where(valid, key % n, 0).astype(np.int32)
    j = np.where(valid, key // n - key % n, 0).astype(np.int32)
    cutoff = 2.0 * float(np.max(radius)) + float(sizer.args[2])
    too_wide = cutoff * (1.0 + 0.5 * _CELL_MARGIN) > float(np.min(sizer.grid[1]))
    lost = n_pairs > cap_p or int(most) > template.candidate_capacity or too_wide
    return template.replace(
        i=jnp.asarray(i), j=jnp.asarray(j), valid=jnp.asarray(valid), n_pairs=jnp.asarray(n_pairs, jnp.int64),  # as build's (a sum)
        overflow=jnp.array(bool(template.overflow) or lost), ref_pos=jnp.asarray(pos), ref_radius=jnp.asarray(radius),
        peak_pairs=jnp.asarray(max(int(template.peak_pairs), n_pairs), jnp.int64),
        peak_candidates=jnp.int32(max(int(template.peak_candidates), int(most))),
    )


def _new_list(sizer: _Sizer, cand_cap, pair_cap, contact_cap, factor=1.5) -> NeighbourList:
    pos, radius, skin = sizer.args
    origin, cell = sizer.grid
    template = NeighbourList(
        i=host.zeros(pair_cap, np.int32), j=host.zeros(pair_cap, np.int32),
        valid=host.zeros(pair_cap, bool), n_pairs=jnp.int32(0), overflow=jnp.array(False),
        ref_pos=jnp.asarray(pos), ref_radius=jnp.asarray(radius), skin=jnp.asarray(skin),
        origin=jnp.asarray(origin), cell_size=jnp.asarray(cell),
        peak_pairs=jnp.int32(0), peak_candidates=jnp.int32(0), peak_contacts=jnp.int32(0),
        exclude=jnp.asarray(sizer.exclude), grid_dims=sizer.dims, candidate_capacity=int(cand_cap),
        contact_capacity=pair_cap,
    )
    nl = _host_build(template, sizer)
    if contact_cap is None:  # room for the pairs touching now, and for an eighth of the slots
        touching = int(np.sum(touching_now(nl, pos, radius, np)))
        contact_cap = max(math.ceil(factor * touching), pair_cap // 8, 16)
    return nl.replace(contact_capacity=min(vector_multiple(contact_cap), pair_cap))


def allocate(
    pos,
    radius,
    skin: float,
    box_lo,
    box_hi,
    capacity_factor: float = 1.5,
    *,
    max_radius: float | None = None,
    pair_capacity: int | None = None,
    candidate_capacity: int | None = None,
    contact_capacity: int | None = None,
    exclude=None,
) -> NeighbourList:
    """Size and build a list on the host (not jitted).

    Args:
      pos: (N, 3) m positions; its dtype (float64 or float32) is kept.
      radius: (N,) m radii.
      skin: m, added to R_i + R_j; rebuilds happen after a displacement of skin / 2.
      box_lo, box_hi: (3,) m corners of the region to grid (joined with the particles'
        bounding box); particles that later leave it go to the edge cells.
      capacity_factor: >= 1, margin of the pair and candidate capacities over the
        counts of this configuration.
      max_radius: m, size the cells for radii that will grow up to this (genesis).
      pair_capacity, candidate_capacity: exact capacities instead of the sized ones.
      contact_capacity: C, the touching slots a step evaluates (``contact_slots``); default
        the larger of capacity_factor x the slots touching now and P / 8 (at least 16),
        rounded up to a multiple of 8 and at most P (C = P: every slot, no selection;
        e.g. genesis, where all pairs touch).
      exclude: optional (i, j) pair index arrays (E,) never to list (the bonded pairs), or an
        ``exclusion_table`` already made.
    """
    pos, radius = _host_inputs(pos, radius, "allocate")
    if not (np.isfinite(skin) and skin >= 0):
        raise ValueError(f"allocate: skin must be finite and >= 0, got {skin!r}")
    if not capacity_factor >= 1:
        raise ValueError(f"allocate: capacity_factor must be >= 1, got {capacity_factor!r}")
    lo, hi = np.asarray(box_lo, np.float64), np.asarray(box_hi, np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo) & np.isfinite(hi) & (hi >= lo)):
        raise ValueError(f"allocate: need finite box_lo <= box_hi of shape (3,), got {lo} and {hi}")
    for name, v in (("pair_capacity", pair_capacity), ("candidate_capacity", candidate_capacity),
                    ("contact_capacity", contact_capacity)):
        if v is not None and (int(v) != v or v < 1):
            raise ValueError(f"allocate: {name} must be a positive integer, got {v!r}")
    if not jax.config.jax_enable_x64:
        raise ValueError("allocate: pair keys need int64: import jaxdem (it enables x64) first")
    if exclude is None:
        table = np.zeros((len(pos), 0), np.int32)
    elif isinstance(exclude, tuple):
        table = exclusion_table(len(pos), *exclude)
    else:
        table = np.asarray(exclude, np.int32)
        if table.ndim != 2 or table.shape[0] != len(pos):
            raise ValueError(f"allocate: exclude table must have shape ({len(pos)}, X), got {table.shape}")
    r_cut = max(float(radius.max()), float(max_radius or 0.0))
    lo = np.minimum(lo, pos.min(axis=0))
    hi = np.maximum(hi, pos.max(axis=0))
    dims, cell = _grid(lo, hi, 2.0 * r_cut + skin, len(pos))
    sizer = _Sizer(pos, radius, skin, lo, cell, dims, table)
    if candidate_capacity:
        c_cap = int(candidate_capacity)
    else:
        most = sizer.most_candidates()
        c_cap = max(math.ceil(capacity_factor * most), most + 1)
    p_cap = int(pair_capacity) if pair_capacity else max(math.ceil(capacity_factor * sizer.pairs(c_cap)), 16)
    return _new_list(sizer, c_cap, p_cap, contact_capacity, capacity_factor)


def grow(nl: NeighbourList, pos, radius, factor: float = 2.0) -> NeighbourList:
    """A larger list, built at ``pos``/``radius``, for use after ``nl.overflow`` (host side).

    Each capacity that was short (pairs, candidates per particle, touching slots: at the
    peaks recorded since allocation or at ``pos``) becomes ``factor`` times what was
    needed; a grid whose cells are narrower than the cutoff of ``radius`` is redrawn.
    If nothing was short, every capacity is multiplied by ``factor``, so repeated calls
    always make progress. Pass the list that overflowed (its peaks say by how much).
    The result has ``overflow`` False: rebuild it at the chunk's saved start with
    ``build`` and carry history from the start's list with ``remap_history``.
    """
    pos, radius = _host_inputs(pos, radius, "grow")
    if pos.shape[0] != nl.n_particles:
        raise ValueError(f"grow: pos has {pos.shape[0]} particles, the list {nl.n_particles}")
    if not factor > 1:
        raise ValueError(f"grow: factor must be > 1, got {factor!r}")
    pos = pos.astype(np.asarray(nl.ref_pos).dtype)
    skin = float(nl.skin)
    origin, cell, dims = np.asarray(nl.origin, np.float64), np.asarray(nl.cell_size, np.float64), nl.grid_dims
    c_cap, p_cap = nl.candidate_capacity, nl.capacity
    cutoff = 2.0 * float(radius.max()) + skin
    changed = False
    if cutoff * (1.0 + 0.5 * _CELL_MARGIN) > cell.min():
        hi = np.maximum(origin + cell * np.asarray(dims), pos.max(axis=0))
        origin = np.minimum(origin, pos.min(axis=0))
        dims, cell = _grid(origin, hi, cutoff, len(pos))
        changed = True
    sizer = _Sizer(pos, radius, skin, origin, cell, dims, nl.exclude)
    # Peaks from another grid do not apply to a redrawn one.
    need_c = max(0 if changed else int(nl.peak_candidates), sizer.most_candidates())
    if need_c > c_cap:
        c_cap, changed = math.ceil(factor * need_c), True
    need_p = max(int(nl.peak_pairs), sizer.pairs(c_cap))
    if need_p > p_cap:
        p_cap, changed = math.ceil(factor * need_p), True
    t_cap, full = nl.contact_capacity, nl.contact_capacity >= nl.capacity
    need_t = int(nl.peak_contacts)
    if need_t > t_cap:
        t_cap, changed = math.ceil(factor * need_t), True
    if not changed:  # the shortfall is not visible from here (e.g. a list from before it)
        p_cap, c_cap, t_cap = (math.ceil(factor * v) for v in (p_cap, c_cap, t_cap))
    # A list that evaluated every slot keeps doing so.
    return _new_list(sizer, c_cap, p_cap, p_cap if full else t_cap)


def resize(nl: NeighbourList, pos, radius, candidate_capacity: int, pair_capacity: int,
           contact_capacity: int) -> NeighbourList:
    """The list rebuilt at ``pos``/``radius`` on its own grid with the given capacities
    (each at least the list's own), host side: a batch of lists grown to the batch's
    largest capacities keeps one set of shapes (``jaxdem.batch``)."""
    pos, radius = _host_inputs(pos, radius, "resize")
    pos = pos.astype(np.asarray(nl.ref_pos).dtype)
    caps = (int(candidate_capacity), int(pair_capacity), int(contact_capacity))
    if caps[0] < nl.candidate_capacity or caps[1] < nl.capacity or caps[2] < nl.contact_capacity:
        raise ValueError(f"resize: capacities {caps} below the list's own "
                         f"{(nl.candidate_capacity, nl.capacity, nl.contact_capacity)}")
    sizer = _Sizer(pos, radius, float(nl.skin), np.asarray(nl.origin, np.float64), np.asarray(nl.cell_size, np.float64),
                   nl.grid_dims, nl.exclude)
    return _new_list(sizer, caps[0], caps[1], min(caps[2], caps[1]))
