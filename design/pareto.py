"""Pareto-optimal designs (Step 3 of the paper's Section 3).

A design is Pareto-optimal when no other design is >= in all three criteria (N_p, N_c, D_e)
and > in at least one. Designs equal in all three are all kept.
"""

from __future__ import annotations

import numpy as np


def pareto_mask(criteria: np.ndarray) -> np.ndarray:
    """Boolean mask of the Pareto-optimal rows of ``criteria`` (n, k), larger is better.

    Rows are visited in decreasing lexicographic order, so anything that dominates a row comes
    before it; a row is then dominated exactly when a member of the front found so far
    dominates it (domination is transitive). Cost O(n log n + n * front size).
    """
    c = np.asarray(criteria, dtype=float)
    n = c.shape[0]
    keep = np.zeros(n, dtype=bool)
    if n == 0:
        return keep
    order = np.lexsort(c.T[::-1])[::-1]  # decreasing by column 0, then 1, then 2
    front = np.empty_like(c)
    size = 0
    for i in order:
        row = c[i]
        if size:
            f = front[:size]
            if np.any(np.all(f >= row, axis=1) & np.any(f > row, axis=1)):
                continue
        front[size] = row
        size += 1
        keep[i] = True
    return keep
