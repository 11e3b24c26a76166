"""The ``NeighbourList`` pytree: candidate pairs in P fixed slots, with their capacities and
the counts that size them (``jaxdem.neighbours.sizing``).
"""
from __future__ import annotations

import jax.numpy as jnp

from jaxdem._pytree import pytree_dataclass, static_field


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
