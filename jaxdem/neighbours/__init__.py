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
pairs of a bonded sample under load are apart (the bonded pairs have their own slots),
so each step picks the touching slots, in slot order, into C <= P slots
(``contact_slots``) and the contact law runs on those only. The contact history stays
in the P slots.

Modules: ``nlist`` (the ``NeighbourList`` pytree), ``cells`` (the cell grid: a fixed grid
set on the host, particles outside it clamped into the edge cells), ``builder`` (the list
build, ``needs_rebuild``, ``update``), ``compaction`` (bit-word compaction, ``compact``,
the touching slots ``contact_slots``), ``keys`` (pair keys, history carried by key, the
exclusion table) and ``sizing`` (host side: ``allocate``, ``grow``, ``vector_multiple``).
This package exports their public names: ``neighbours.update(...)``.

Per-pair history (shear forces, bond state: any pytree with leading axis P) follows
the pairs across rebuilds by key (``remap_history``).

Excluded pairs (LAMMPS's "special bonds"): pairs named in ``exclude`` are never put in
the list, however close. The engine excludes its bonded pairs, whose contact law runs in
the bond's own slot for the whole run (``jaxdem.state.Bonds``), so each pair is evaluated
once and the list holds only the unbonded candidates.
"""
from jaxdem.neighbours.builder import build, needs_rebuild, update
from jaxdem.neighbours.compaction import compact, contact_slots, touching_now
from jaxdem.neighbours.keys import exclusion_table, history_by_key, pad_key, pair_key, pair_keys, remap_history
from jaxdem.neighbours.nlist import NeighbourList
from jaxdem.neighbours.sizing import allocate, grow, resize, vector_multiple

__all__ = [
    "NeighbourList", "allocate", "build", "compact", "contact_slots", "exclusion_table", "grow",
    "history_by_key", "needs_rebuild", "pad_key", "pair_key", "pair_keys", "remap_history",
    "touching_now", "update", "vector_multiple",
]
