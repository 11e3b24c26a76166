"""Reference implementations the engine is tested against (slow, plain numpy)."""
from __future__ import annotations

import numpy as np


def brute_force_pairs(pos, radius, skin: float, exclude=None) -> set[tuple[int, int]]:
    """Reference: every (i, j), i < j, with distance < R_i + R_j + skin, in float64 numpy,
    less the pairs of ``exclude`` ((i, j) arrays, either order).

    O(N^2) time, blocks of rows keep memory O(N): the oracle of the neighbour-list tests.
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
