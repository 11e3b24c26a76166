"""``Sample``: a bonded sample as numpy arrays (what genesis makes and sample files hold).

The lowest module of the run's data: ``jaxdem.io`` reads and writes it, ``jaxdem.genesis``
makes it and turns it into a state (``genesis.to_state``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Sample:
    """A bonded sample, numpy arrays in SI units.

    pos (N, 3) m; radius (N,) m; box_lo, box_hi (3,) m wall positions after genesis;
    bond_i, bond_j (B,) int32 bonded pairs (i < j); bond_score (B,) standard-normal
    scores of the bond strengths; seed; report: porosity, coordination number, bonds,
    floaters, steps, ...
    """

    pos: np.ndarray
    radius: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    bond_i: np.ndarray
    bond_j: np.ndarray
    bond_score: np.ndarray
    seed: int
    report: dict = field(default_factory=dict)

    @property
    def n_particles(self) -> int:
        return int(self.pos.shape[0])

    @property
    def n_bonds(self) -> int:
        return int(self.bond_i.shape[0])
