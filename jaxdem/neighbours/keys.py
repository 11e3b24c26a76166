"""Pair keys, per-pair history carried by key, and the table of excluded pairs.

Per-pair history (shear forces, bond state: any pytree with leading axis P) follows the
pairs across rebuilds by key (``remap_history``); the walls and ``jaxdem.scene.with_bonds``
carry theirs with ``history_by_key``.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.neighbours.nlist import NeighbourList


def pair_key(i, j, n: int):
    """int64 key of the unordered pairs (i, j), i < j, of N = ``n`` particles: ``(i + j) N + i``.

    Pairs sorted by it run along the diagonals i + j = const, so consecutive pairs share
    neither i nor j: XLA's CPU scatter-add of per-pair forces stalls on consecutive updates
    of one row (as in the runs of equal i of an i-major order). Works on numpy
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


def history_by_key(keys, history, want, want_valid, xp=jnp):
    """Per-pair history looked up by pair key: for each of ``want`` (Q,) int64 keys (where
    ``want_valid`` (Q,) bool), the row of ``history`` (leaves with leading axis K) whose key
    in ``keys`` (K,) int64, sorted ascending, matches; zeros where none does. Jit-able;
    ``xp=numpy`` does the same on the host (no compilation) and returns numpy leaves.
    """
    keys, want, want_valid = xp.asarray(keys), xp.asarray(want), xp.asarray(want_valid)
    k = keys.shape[0]
    if k == 0:
        return jax.tree_util.tree_map(
            lambda leaf: xp.zeros((want.shape[0],) + xp.shape(leaf)[1:], xp.asarray(leaf).dtype), history)
    at = xp.minimum(xp.searchsorted(keys, want), k - 1)
    found = want_valid & (keys[at] == want)

    def carry(leaf):
        leaf = xp.asarray(leaf)
        mask = found.reshape((-1,) + (1,) * (leaf.ndim - 1))
        return xp.where(mask, leaf[at], xp.zeros((), leaf.dtype))

    return jax.tree_util.tree_map(carry, history)
