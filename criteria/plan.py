"""The database's loading plan (docs/model.md §9), written once for the synthetic databases
(``criteria.synthetic``) and the simulated campaign (``jaxdem.campaign``).

For a confinement sigma_3 and the block's biaxial strength sigma_b at that sigma_3,
sigma_2 starts at sigma_3 and rises in steps of ``step`` x sigma_c while it stays below
sigma_b; the biaxial test itself (sigma_2 = sigma_1) is added to these. numpy only: the
engine's campaign imports it without jax's criteria.
"""
from __future__ import annotations

import numpy as np

__all__ = ["SIGMA3_FRACTIONS", "SIGMA2_STEP", "sigma2_values"]

SIGMA3_FRACTIONS = (0.0, 0.2, 0.4, 0.6)  # sigma_3 / sigma_c
SIGMA2_STEP = 0.2                        # sigma_2 step / sigma_c


def sigma2_values(sigma_3: float, sigma_b: float, sigma_c: float, step: float = SIGMA2_STEP) -> np.ndarray:
    """sigma_2 = sigma_3 + k step sigma_c, k = 0, 1, ..., for every value below sigma_b (any one
    stress unit). Empty when sigma_b <= sigma_3."""
    if not (step > 0 and sigma_c > 0):
        raise ValueError(f"loading plan: step ({step}) and sigma_c ({sigma_c}) must be > 0")
    k = np.arange(0, max(int(np.ceil((sigma_b - sigma_3) / (step * sigma_c))), 0) + 1)
    s2 = sigma_3 + k * step * sigma_c
    return s2[s2 < sigma_b]
