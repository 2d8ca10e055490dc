"""Pareto-optimal designs (Step 3 of the paper's Section 3).

A design is Pareto-optimal when no other design is >= in all three criteria (N_p, N_c, D_e)
and > in at least one. Designs equal in all three are all kept.
"""

from __future__ import annotations

import numpy as np


def pareto_mask(criteria: np.ndarray, block: int = 2048) -> np.ndarray:
    """Boolean mask of the Pareto-optimal rows of ``criteria`` (n, k), larger is better."""
    c = np.asarray(criteria, dtype=float)
    n = c.shape[0]
    keep = np.ones(n, dtype=bool)
    for start in range(0, n, block):
        sub = c[start : start + block]  # candidates
        ge = np.all(c[None, :, :] >= sub[:, None, :], axis=2)  # other j >= candidate i everywhere
        gt = np.any(c[None, :, :] > sub[:, None, :], axis=2)
        keep[start : start + block] = ~np.any(ge & gt, axis=1)
    return keep
