"""Fixed-capacity neighbour list (jax-md style): cell-list build, skin, overflow flag.

A list holds every pair (i, j), i < j, with centre distance < R_i + R_j + skin, in
P slots sorted by the pair key ``(i + j) * N + i`` (``pair_key``; valid slots first). Shapes are static,
so ``build``/``update`` run inside ``jit``; sizes are chosen on the host by
``allocate`` and enlarged by ``grow``.

Overflow is never silent: ``build`` always counts every candidate pair and sets the
sticky ``overflow`` flag when the pairs exceed P, when a particle has more
candidates (the particles of its own and 13 forward neighbour cells) than the
candidate capacity, or when the radii have grown so that a cell is narrower than the
largest cutoff. The valid slots are then a subset of the true pairs. ``contact_slots``
sets it too when more slots touch than its C slots hold. The engine checks the flag
on the host between jitted chunks, calls ``grow`` and reruns the chunk from its saved
start.

Touching slots (YADE's "real" interactions among the potential ones): most candidate
pairs of a bonded sample are apart (8,000-particle cube under load: none of the 7,382
unbonded candidates touch; the bonded pairs have their own slots), so each step picks
the touching slots, in slot order, into C <= P slots (``contact_slots``) and the contact
law runs on those only. The contact history stays in the P slots.

Cells: a fixed grid (origin, cell size >= the largest cutoff) set on the host.
Particles outside it (drifting out, box growing) are clamped into the edge cells.
This stays correct because clamping is monotone and 1-Lipschitz on cell indices: two
particles closer than a cell size have indices differing by at most one on each
axis before clamping, hence also after. It only crowds the edge cells, which the
candidate-capacity check catches.

Build (no O(N^2) anything): particles are sorted by cell; each one tests at most
``candidate_capacity`` partners, read from 5 contiguous runs of the sorted order;
the hits are packed into bit words and compacted into the P slots by binary
searches, then sorted by key.

Per-pair history (shear forces, bond state: any pytree with leading axis P) follows
the pairs across rebuilds by key (``remap_history``).

Excluded pairs (LAMMPS's "special bonds"): pairs named in ``exclude`` are never put in
the list, however close. The engine excludes its bonded pairs, whose contact law runs in
the bond's own slot for the whole run (``jaxdem.step.Bonds``), so each pair is evaluated
once and the list holds only the unbonded candidates.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem._pytree import pytree_dataclass, static_field

# Relative margin of the cell size over the largest cutoff, so that rounding in the
# cell index (about eps * index, below 1e-4 in float32 up to 1000 cells a side)
# never separates two particles closer than the cutoff by two cells.
_CELL_MARGIN = 1e-3
# Bound on the number of cells per particle (dilute samples in a large box).
_CELLS_PER_PARTICLE = 8


@pytree_dataclass
class NeighbourList:
    """Candidate pairs of N spheres in P fixed slots.

    Fields (shape, SI units):
      i, j:            (P,) int32   pair indices, i < j (0 in padded slots)
      valid:           (P,) bool    slot holds a pair; valid slots come first
      n_pairs:         () int32     pairs found at the last build (may exceed P)
      overflow:        () bool      sticky: some build lost pairs (pairs > P, candidates
                                    over capacity, or a cell narrower than the cutoff)
      ref_pos:         (N, 3) m     positions at the last build
      ref_radius:      (N,) m       radii at the last build
      skin:            () m         distance added to R_i + R_j
      origin:          (3,) m       lower corner of the cell grid
      cell_size:       (3,) m       cell edge lengths
      peak_pairs:      () int32     most pairs any build has found since allocation
      peak_candidates: () int32     most candidates any build found for one particle
      peak_contacts:   () int32     most slots any step found touching (``contact_slots``)
      exclude:         (N, X) int32 partners of each particle that never enter the list
                                    (both directions; -1 pads; X = 0: none), see
                                    ``exclusion_table``
      grid_dims:          static (nx, ny, nz) cells
      candidate_capacity: static int, candidate slots per particle (the particles in
                          its own and 13 forward neighbour cells; plays the part of a
                          cell capacity without padding every cell)
      contact_capacity:   static int C <= P, slots of ``contact_slots``: the step evaluates
                          the contact law on the (at most C) touching slots only; C = P: on
                          every slot, without the selection
    Slots are ordered by ``pair_keys``; P is ``capacity``.
    """

    i: jnp.ndarray
    j: jnp.ndarray
    valid: jnp.ndarray
    n_pairs: jnp.ndarray
    overflow: jnp.ndarray
    ref_pos: jnp.ndarray
    ref_radius: jnp.ndarray
    skin: jnp.ndarray
    origin: jnp.ndarray
    cell_size: jnp.ndarray
    peak_pairs: jnp.ndarray
    peak_candidates: jnp.ndarray
    peak_contacts: jnp.ndarray
    exclude: jnp.ndarray
    grid_dims: tuple = static_field()
    candidate_capacity: int = static_field()
    contact_capacity: int = static_field()

    @property
    def capacity(self) -> int:
        """P, the number of pair slots."""
        return self.i.shape[0]

    @property
    def n_particles(self) -> int:
        return self.ref_pos.shape[0]


def pair_key(i, j, n: int):
    """int64 key of the unordered pairs (i, j), i < j, of N = ``n`` particles: ``(i + j) N + i``.

    Pairs sorted by it run along the diagonals i + j = const, so consecutive pairs share
    neither i nor j: XLA's CPU scatter-add of per-pair forces stalls on consecutive updates
    of one row (3.6x slower for the runs of equal i of an i-major order). Works on numpy
    and jax arrays; the largest key, (2N - 3) N + N - 2, is below ``pad_key(n)``.
    """
    xp = jnp if isinstance(i, jax.Array) or isinstance(j, jax.Array) else np
    i, j = xp.asarray(i).astype(xp.int64), xp.asarray(j).astype(xp.int64)
    return (i + j) * n + i


def pad_key(n: int) -> int:
    """The key of padded slots, 2 N^2, above every pair key."""
    return 2 * n * n


def pair_keys(nl: NeighbourList) -> jnp.ndarray:
    """(P,) int64 sort keys ``pair_key(i, j, N)``; padded slots get ``pad_key(N)``."""
    n = nl.n_particles
    return jnp.where(nl.valid, pair_key(nl.i, nl.j, n), jnp.int64(pad_key(n)))


def _cell_coords(pos, origin, cell_size, dims):
    """(N, 3) int32 cell indices, clamped into the grid (see module docstring)."""
    hi = jnp.asarray(dims, pos.dtype) - 1
    c = jnp.clip(jnp.floor((pos - origin) / cell_size), 0, hi)  # clip in float: no int overflow
    return jnp.clip(c.astype(jnp.int32), 0, jnp.asarray(dims, jnp.int32) - 1)


def _linear(coords, dims):
    return (coords[..., 0] * dims[1] + coords[..., 1]) * dims[2] + coords[..., 2]


def _ranges(pos, origin, cell_size, dims):
    """Cell-sorted order and, per sorted particle, the 5 index ranges it searches.

    Particles are sorted by cell, z fastest, so three cells stacked along z are one
    contiguous run. The half shell of 13 forward neighbour cells plus the own cell is
    then: the run from just after the particle to the end of cell z+1 of its own
    column, and the runs z-1..z+1 of the 4 forward columns (dx, dy) > (0, 0). Each
    unordered pair is met once. Returns (order (N,), lo (N, 5), hi (N, 5)) in sorted
    indices; n_candidates = sum(hi - lo) per particle.
    """
    n = pos.shape[0]
    nx, ny, nz = dims
    coords = _cell_coords(pos, origin, cell_size, dims)
    # One int64 key sort (cell, then index) is much faster on CPU than an argsort.
    key = jnp.sort(_linear(coords, dims).astype(jnp.int64) * n + jnp.arange(n))
    order = (key % n).astype(jnp.int32)
    c = coords[order]
    start = jnp.searchsorted(_linear(c, dims), jnp.arange(nx * ny * nz + 1, dtype=jnp.int32)).astype(jnp.int32)
    x, y, z = c[:, 0], c[:, 1], c[:, 2]
    z_lo, z_hi = jnp.maximum(z - 1, 0), jnp.minimum(z + 1, nz - 1)
    los = [jnp.arange(1, n + 1, dtype=jnp.int32)]
    his = [start[_linear(jnp.stack([x, y, z_hi], -1), dims) + 1]]
    for dx, dy in ((0, 1), (1, -1), (1, 0), (1, 1)):
        cx, cy = x + dx, y + dy
        inside = (cx < nx) & (cy >= 0) & (cy < ny)
        cx, cy = jnp.minimum(cx, nx - 1), jnp.clip(cy, 0, ny - 1)
        lo = start[_linear(jnp.stack([cx, cy, z_lo], -1), dims)]
        hi = start[_linear(jnp.stack([cx, cy, z_hi], -1), dims) + 1]
        los.append(jnp.where(inside, lo, 0))
        his.append(jnp.where(inside, hi, 0))
    return order, jnp.stack(los, -1), jnp.stack(his, -1)


def _nth_candidate(lo, hi, m):
    """Sorted index of candidate ``m`` of a particle whose runs are ``lo``, ``hi`` (..., 5).

    Returns (index, real: m is below the candidate count, count) broadcast over m.
    """
    index = jnp.zeros(jnp.broadcast_shapes(lo.shape[:-1], jnp.shape(m)), jnp.int32)
    real = jnp.zeros(index.shape, bool)
    start = jnp.zeros(lo.shape[:-1], jnp.int32)
    for q in range(lo.shape[-1]):  # the runs laid end to end
        length = hi[..., q] - lo[..., q]
        in_q = (m >= start) & (m < start + length)
        index = jnp.where(in_q, lo[..., q] + m - start, index)
        real = real | in_q
        start = start + length
    return index, real, start


def exclusion_table(n: int, i, j) -> np.ndarray:
    """(N, X) int32 table of excluded partners from pairs ``i``, ``j`` (each (E,) int, host side).

    Row k lists every particle paired with k (either way round), -1 padded; X is the most
    partners of any particle (0 when there are no pairs).
    """
    i, j = np.asarray(i, np.int64).ravel(), np.asarray(j, np.int64).ravel()
    if i.shape != j.shape:
        raise ValueError(f"exclusion_table: i and j differ in length ({i.size} and {j.size})")
    if i.size and (min(i.min(), j.min()) < 0 or max(i.max(), j.max()) >= n or np.any(i == j)):
        raise ValueError(f"exclusion_table: pairs must join two different particles of 0..{n - 1}")
    a, b = np.concatenate([i, j]), np.concatenate([j, i])
    order = np.lexsort((b, a))
    a, b = a[order], b[order]
    count = np.bincount(a, minlength=n)
    width = int(count.max()) if a.size else 0
    table = np.full((n, width), -1, np.int32)
    rank = np.arange(a.size) - np.repeat(np.cumsum(count) - count, count)
    table[a, rank] = b
    return table


def _scan_pairs(pos, radius, skin, origin, cell_size, dims, cap, exclude):
    """Up to ``cap`` candidates per particle in its half shell, tested against the cutoff.

    Returns (order (N,) cell-sorted particle indices, lo, hi (N, 5) its runs,
    close (N, cap) bool: candidate within cutoff, most () int32 largest number of
    candidates of any particle).
    """
    order, lo, hi = _ranges(pos, origin, cell_size, dims)
    m = jnp.arange(cap, dtype=jnp.int32)[None, :]
    other, real, count = _nth_candidate(lo[:, None, :], hi[:, None, :], m)
    # Coordinates as separate arrays: gathers of (N, 3) rows are slow on CPU.
    x, y, z = (pos[order, k] for k in range(3))
    rs = radius[order]
    dx, dy, dz = x[other] - x[:, None], y[other] - y[:, None], z[other] - z[:, None]
    cut = rs[:, None] + rs[other] + skin
    close = real & (dx * dx + dy * dy + dz * dz < cut * cut)
    if exclude.shape[1]:
        partners = exclude[order]  # (N, X) original indices
        close = close & ~jnp.any(order[other][:, :, None] == partners[:, None, :], axis=-1)
    return order, lo, hi, close, jnp.max(count).astype(jnp.int32)


def _pack_bits(close):
    """(N, C) bool -> (N, W) uint32 words, bit b of word w is column 32 w + b."""
    words = []
    for w in range(0, close.shape[1], 32):  # slices, not pad + reshape: that breaks fusion
        part = close[:, w : w + 32]
        bits = jnp.left_shift(jnp.uint32(1), jnp.arange(part.shape[1], dtype=jnp.uint32))
        words.append(jnp.sum(jnp.where(part, bits, jnp.uint32(0)), axis=-1, dtype=jnp.uint32))
    return jnp.stack(words, axis=-1)


def _select_bit(word, rank):
    """Position of the set bit of ``word`` (uint32) with ``rank`` set bits below it."""
    lo = jnp.zeros(word.shape, jnp.int32)
    hi = jnp.full(word.shape, 31, jnp.int32)
    for _ in range(5):
        mid = (lo + hi) // 2
        below = jnp.where(mid >= 31, jnp.uint32(0xFFFFFFFF),
                          jnp.left_shift(jnp.uint32(1), (mid + 1).astype(jnp.uint32)) - jnp.uint32(1))
        enough = jax.lax.population_count(word & below).astype(jnp.int32) > rank
        lo, hi = jnp.where(enough, lo, mid + 1), jnp.where(enough, mid, hi)
    return lo


@jax.jit
def build(nl: NeighbourList, pos: jnp.ndarray, radius: jnp.ndarray) -> NeighbourList:
    """Rebuild the list at ``pos`` (N, 3) m with ``radius`` (N,) m, same capacities.

    Every pair with distance < R_i + R_j + skin and not excluded is counted (``n_pairs``); if they fit,
    all fill the slots, otherwise P of them do and ``overflow`` is set (it stays set).
    Cost and memory are O(N * candidate_capacity).
    """
    n = pos.shape[0]
    cap_p = nl.capacity
    order, lo, hi, close, most = _scan_pairs(
        pos, radius, nl.skin, nl.origin, nl.cell_size, nl.grid_dims, nl.candidate_capacity, nl.exclude
    )
    # Compaction without a scatter or a long prefix sum: the close flags are packed
    # into bit words; slot k finds its row by a binary search on the row counts, then
    # its word and bit by popcounts.
    words = _pack_bits(close)
    per_word = jax.lax.population_count(words).astype(jnp.int32)
    per_row = jnp.sum(per_word, axis=1)
    upto = jnp.cumsum(per_row)
    n_pairs = upto[-1]
    k = jnp.arange(cap_p, dtype=jnp.int32)
    row = jnp.minimum(jnp.searchsorted(upto, k, side="right"), n - 1).astype(jnp.int32)
    rank = k - (upto[row] - per_row[row])
    word = jnp.zeros(cap_p, jnp.uint32)
    col = jnp.zeros(cap_p, jnp.int32)
    before = jnp.zeros(cap_p, jnp.int32)
    for w in range(words.shape[1]):
        count = per_word[row, w]
        here = (rank >= before) & (rank < before + count)
        word = jnp.where(here, words[row, w], word)
        col = jnp.where(here, 32 * w, col)
        rank = jnp.where(here, rank - before, rank)
        before = jnp.where(here, jnp.int32(2**30), before + count)
    col = jnp.minimum(col + _select_bit(word, rank), nl.candidate_capacity - 1)
    a, b = order[row], order[_nth_candidate(lo[row], hi[row], col)[0]]
    first, second = jnp.minimum(a, b), jnp.maximum(a, b)
    sentinel = jnp.int64(pad_key(n))
    key = jnp.where(k < n_pairs, pair_key(first, second, n), sentinel)
    key = jnp.sort(key)
    valid = key < sentinel
    i = jnp.where(valid, key % n, 0).astype(jnp.int32)
    j = jnp.where(valid, key // n - key % n, 0).astype(jnp.int32)
    cutoff = 2.0 * jnp.max(radius) + nl.skin
    too_wide = cutoff * (1.0 + 0.5 * _CELL_MARGIN) > jnp.min(nl.cell_size)
    lost = (n_pairs > cap_p) | (most > nl.candidate_capacity) | too_wide
    return nl.replace(
        i=i, j=j, valid=valid, n_pairs=n_pairs, overflow=nl.overflow | lost,
        ref_pos=pos, ref_radius=radius,
        peak_pairs=jnp.maximum(nl.peak_pairs, n_pairs),
        peak_candidates=jnp.maximum(nl.peak_candidates, most),
    )


@jax.jit
def needs_rebuild(nl: NeighbourList, pos: jnp.ndarray, radius: jnp.ndarray | None = None) -> jnp.ndarray:
    """() bool: some particle moved (plus grew, if ``radius`` is given) more than skin / 2.

    Below that, every pair that touches is still in the list: a pair can close by at
    most the sum of both particles' displacements and radius growths.
    """
    move = jnp.sqrt(jnp.sum((pos - nl.ref_pos) ** 2, axis=-1))
    if radius is not None:
        move = move + jnp.maximum(radius - nl.ref_radius, 0.0)
    return jnp.max(move) > 0.5 * nl.skin


def vector_multiple(n: int) -> int:
    """``n`` rounded up to a multiple of 8, for the capacities of per-step compacted arrays
    (touching slots, wall candidates): XLA's CPU code computes a tail shorter than its
    vector width with scalar instructions that round differently (measured: 5 or 9 touching
    slots against 8 or 16 differ in the last bit), so every entry gets the same arithmetic
    whatever the capacity."""
    return -(-int(n) // 8) * 8


# Slots within this relative margin of touching are picked too: the pick and the law compute
# the distance in different fusions, so a pair touching by a rounding error is never missed
# (a picked pair that does not touch gets zero force from the law).
_TOUCH_MARGIN_EPS = 64


@jax.jit
def touching_now(nl: NeighbourList, pos, radius) -> jnp.ndarray:
    """(P,) bool: the valid slots whose spheres touch (with ``contact_slots``' margin)."""
    d = pos[nl.j] - pos[nl.i]
    reach = (radius[nl.i] + radius[nl.j]) * (1.0 + _TOUCH_MARGIN_EPS * jnp.finfo(pos.dtype).eps)
    return nl.valid & (jnp.sum(d * d, axis=-1) < reach * reach)


def compact(flags: jnp.ndarray, size: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Indices of the set ``flags`` (M,) bool, ascending, in ``size`` entries, then M, M + 1,
    ... (out of range); and their count () int32 (may exceed ``size``: the rest are cut).

    As in ``build``: the flags packed into 32-bit words, a prefix count over the M / 32
    words, a binary search per entry and a popcount search in its word (1.6x faster on CPU
    than a prefix count over the M flags and a search; ``jnp.nonzero`` is 3x slower).
    """
    m = flags.shape[0]
    n_words = max(-(-m // 32), 1)
    words = _pack_bits(jnp.pad(flags, (0, 32 * n_words - m)).reshape(n_words, 32))[:, 0]
    per_word = jax.lax.population_count(words).astype(jnp.int32)
    upto = jnp.cumsum(per_word)
    count = upto[-1]
    k = jnp.arange(size, dtype=jnp.int32)
    w = jnp.minimum(jnp.searchsorted(upto, k, side="right", method="scan_unrolled"), n_words - 1).astype(jnp.int32)
    index = 32 * w + _select_bit(words[w], k - (upto[w] - per_word[w]))
    return jnp.where(k < count, index, m + k), count


def contact_slots(nl: NeighbourList, pos: jnp.ndarray, radius: jnp.ndarray):
    """The slots whose spheres touch: (slots (C,) int32, picked (C,) bool, nl). Jit-able.

    ``slots`` holds, in slot order, every valid slot with |x_j - x_i| < (R_i + R_j)(1 + m)
    (m = 64 eps of the dtype, a rounding margin), then P, P + 1, ... (out of range: gathers
    clip, scatters with ``mode="drop"`` skip them); ``picked`` marks the real entries. More
    than C = ``contact_capacity`` touching slots set ``nl.overflow`` (the rest are not
    picked: the host must grow the list and redo the chunk); ``nl.peak_contacts`` records
    the most seen. Cost O(P): a distance test, a bit count and C binary searches.
    """
    slots, count = compact(touching_now(nl, pos, radius), nl.contact_capacity)
    picked = jnp.arange(nl.contact_capacity) < count
    nl = nl.replace(overflow=nl.overflow | (count > nl.contact_capacity),
                    peak_contacts=jnp.maximum(nl.peak_contacts, count))
    return slots, picked, nl


@jax.jit
def remap_history(old_nl: NeighbourList, new_nl: NeighbourList, history):
    """Carry per-pair history from ``old_nl``'s slots to ``new_nl``'s, matched by pair key.

    ``history`` is any pytree whose leaves have leading axis ``old_nl.capacity``. A pair
    in both lists keeps its values, a new pair gets zeros, a vanished pair is dropped.
    The two lists may have different capacities (after ``grow``). Jit-able.
    """
    if old_nl.n_particles != new_nl.n_particles:
        raise ValueError(
            f"remap_history: lists are for {old_nl.n_particles} and {new_nl.n_particles} particles"
        )
    p_old = old_nl.capacity
    for leaf in jax.tree_util.tree_leaves(history):
        if jnp.ndim(leaf) == 0 or jnp.shape(leaf)[0] != p_old:
            raise ValueError(
                f"remap_history: history leaf of shape {jnp.shape(leaf)} lacks leading axis P = {p_old}"
            )
    return history_by_key(pair_keys(old_nl), history, pair_keys(new_nl), new_nl.valid)


def history_by_key(keys, history, want, want_valid):
    """Per-pair history looked up by pair key: for each of ``want`` (Q,) int64 keys (where
    ``want_valid`` (Q,) bool), the row of ``history`` (leaves with leading axis K) whose key
    in ``keys`` (K,) int64, sorted ascending, matches; zeros where none does. Jit-able.
    """
    k = keys.shape[0]
    if k == 0:
        return jax.tree_util.tree_map(
            lambda leaf: jnp.zeros((want.shape[0],) + jnp.shape(leaf)[1:], jnp.asarray(leaf).dtype), history)
    at = jnp.minimum(jnp.searchsorted(keys, want), k - 1)
    found = want_valid & (keys[at] == want)

    def carry(leaf):
        leaf = jnp.asarray(leaf)
        mask = found.reshape((-1,) + (1,) * (leaf.ndim - 1))
        return jnp.where(mask, leaf[at], jnp.zeros((), leaf.dtype))

    return jax.tree_util.tree_map(carry, history)


@jax.jit
def update(nl: NeighbourList, pos: jnp.ndarray, radius: jnp.ndarray, history):
    """Rebuild if ``needs_rebuild`` (radius growth included) and remap ``history``.

    Returns (nl, history). Under ``lax.cond``: only the displacement check runs when no
    rebuild is needed (under ``vmap`` both branches run). Check ``nl.overflow`` on the
    host afterwards.
    """

    def rebuild(_):
        new = build(nl, pos, radius)
        return new, remap_history(nl, new, history)

    return jax.lax.cond(needs_rebuild(nl, pos, radius), rebuild, lambda _: (nl, history), None)


# ---------------------------------------------------------------- host side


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


def _grid(lo, hi, cutoff, n):
    """Cells of edge >= cutoff (with margin) covering [lo, hi], at most ~8 per particle."""
    extent = np.maximum(hi - lo, 0.0)
    edge = cutoff * (1.0 + _CELL_MARGIN)
    dims = np.maximum(np.floor(extent / edge), 1).astype(np.int64)
    limit = max(_CELLS_PER_PARTICLE * n, 27)
    while np.prod(dims) > limit:
        shrink = (np.prod(dims) / limit) ** (1.0 / 3.0)
        dims = np.maximum(np.floor(dims / max(shrink, 1.01)), 1).astype(np.int64)
    cell = np.maximum(extent / dims, edge)
    return tuple(int(d) for d in dims), cell


@functools.partial(jax.jit, static_argnames=("dims",))
def _most_candidates(pos, origin, cell, dims):
    _, lo, hi = _ranges(pos, origin, cell, dims)
    return jnp.max(jnp.sum(hi - lo, axis=1))


@functools.partial(jax.jit, static_argnames=("dims", "cap"))
def _count_pairs(pos, radius, skin, origin, cell, dims, cap, exclude):
    return jnp.sum(_scan_pairs(pos, radius, skin, origin, cell, dims, cap, exclude)[3], dtype=jnp.int32)


class _Sizer:
    """Host-side counts for one configuration in the list's dtype."""

    def __init__(self, pos, radius, skin, origin, cell, dims, exclude):
        dt = pos.dtype
        self.args = (jnp.asarray(pos), jnp.asarray(radius, dt), jnp.asarray(skin, dt))
        self.grid = (jnp.asarray(origin, dt), jnp.asarray(cell, dt))
        self.dims = dims
        self.exclude = jnp.asarray(exclude, jnp.int32)

    def most_candidates(self) -> int:
        return int(_most_candidates(self.args[0], *self.grid, self.dims))

    def pairs(self, cap: int) -> int:
        return int(_count_pairs(*self.args, *self.grid, self.dims, cap, self.exclude))


def _new_list(pos, radius, skin, origin, cell, dims, cand_cap, pair_cap, exclude, contact_cap,
              factor=1.5) -> NeighbourList:
    dt = pos.dtype
    template = NeighbourList(
        i=jnp.zeros(pair_cap, jnp.int32), j=jnp.zeros(pair_cap, jnp.int32),
        valid=jnp.zeros(pair_cap, bool), n_pairs=jnp.int32(0), overflow=jnp.array(False),
        ref_pos=jnp.asarray(pos), ref_radius=jnp.asarray(radius, dt), skin=jnp.asarray(skin, dt),
        origin=jnp.asarray(origin, dt), cell_size=jnp.asarray(cell, dt),
        peak_pairs=jnp.int32(0), peak_candidates=jnp.int32(0), peak_contacts=jnp.int32(0),
        exclude=jnp.asarray(exclude, jnp.int32), grid_dims=dims, candidate_capacity=int(cand_cap),
        contact_capacity=pair_cap,
    )
    nl = build(template, jnp.asarray(pos), jnp.asarray(radius, dt))
    if contact_cap is None:  # room for the pairs touching now, and for an eighth of the slots
        touching = int(jnp.sum(touching_now(nl, jnp.asarray(pos), jnp.asarray(radius, dt))))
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
    return _new_list(pos, radius, skin, lo, cell, dims, c_cap, p_cap, table, contact_capacity, capacity_factor)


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
    return _new_list(pos, radius, skin, origin, cell, dims, c_cap, p_cap, nl.exclude, p_cap if full else t_cap)


def brute_force_pairs(pos, radius, skin: float, exclude=None) -> set[tuple[int, int]]:
    """Reference: every (i, j), i < j, with distance < R_i + R_j + skin, in float64 numpy,
    less the pairs of ``exclude`` ((i, j) arrays, either order).

    O(N^2) time, blocks of rows keep memory O(N); for tests.
    """
    pos = np.asarray(pos, np.float64)
    radius = np.asarray(radius, np.float64)
    out: set[tuple[int, int]] = set()
    block = 256
    for start in range(0, len(pos), block):
        stop = min(start + block, len(pos))
        d2 = np.sum((pos[start:stop, None, :] - pos[None, :, :]) ** 2, axis=-1)
        cut = radius[start:stop, None] + radius[None, :] + skin
        rows = np.arange(start, stop)[:, None]
        ii, jj = np.nonzero((d2 < cut * cut) & (np.arange(len(pos))[None, :] > rows))
        out.update(zip((ii + start).tolist(), jj.tolist()))
    if exclude is not None:
        a, b = (np.asarray(x).ravel().tolist() for x in exclude)
        out -= {(min(p, q), max(p, q)) for p, q in zip(a, b)}
    return out
