"""Two baselines of the design sweep, by the definitions and nothing else.

- :func:`criteria_vectorised`: every pose of the grid evaluated with vectorised numpy.
- :func:`criteria_literal`: the paper's Step 2, one pose at a time.

Both return, per ε, (N_p, N_c, D_e): N_p = positions (x, y, z) with at least one feasible
orientation, N_c = feasible poses / N_p, D_e = mean |det(E)| over the feasible poses.
"""

from __future__ import annotations

import numpy as np

from .numpy_reference import NumpyManipulator


def pose_grid(x, y, z, roll, pitch, yaw) -> np.ndarray:
    """(n_positions, n_orientations, 6), positions x-major then y then z."""
    P = np.array(np.meshgrid(x, y, z, indexing="ij")).reshape(3, -1).T
    O = np.array(np.meshgrid(roll, pitch, yaw, indexing="ij")).reshape(3, -1).T
    Q = np.empty((len(P), len(O), 6))
    Q[..., :3] = P[:, None, :]
    Q[..., 3:] = O[None, :, :]
    return Q


def _criteria(feasible: np.ndarray, abs_det: np.ndarray) -> tuple[int, float, float]:
    n_p = int(np.count_nonzero(np.any(feasible, axis=1)))
    n = int(np.count_nonzero(feasible))
    if n_p == 0:
        return 0, 0.0, 0.0
    return n_p, n / n_p, float(np.sum(abs_det[feasible]) / n)


def criteria_vectorised(design: tuple[float, float, float, float, float], axes, stroke, eps, alpha_max=None):
    """Per ε, (N_p, N_c, D_e) of design (l, psi_p, psi_b, R_p, R_b) on the grid ``axes`` (x..yaw)."""
    m = NumpyManipulator(*design)
    Q = pose_grid(*axes)
    shape = Q.shape[:2]
    theta, margin, det, alpha = m.batch(Q.reshape(-1, 6), with_alpha=alpha_max is not None)
    with np.errstate(invalid="ignore"):
        base = np.all(margin > 0, axis=1) & np.all((theta >= stroke[0]) & (theta <= stroke[1]), axis=1)
        if alpha_max is not None:
            base &= np.all(alpha <= alpha_max, axis=1)
        abs_det = np.abs(det)
        return [_criteria((base & (abs_det >= e)).reshape(shape), abs_det.reshape(shape)) for e in eps]


def criteria_literal(design, axes, stroke, eps, alpha_max=None):
    """The paper's Step 2 for one design, one pose at a time (slow on purpose)."""
    m = NumpyManipulator(*design)
    Q = pose_grid(*axes)
    out = []
    for e in eps:
        n_p, n_c, d_e = 0, 0, 0.0
        for position in Q:
            found = False
            for q in position:
                theta, margin, det, alpha = m.one(q)
                if not np.all(margin > 0):
                    continue
                if not np.all((theta >= stroke[0]) & (theta <= stroke[1])):
                    continue
                if abs(det) < e:
                    continue
                if alpha_max is not None and not np.all(alpha <= alpha_max):
                    continue
                n_c += 1
                d_e += abs(det)
                found = True
            n_p += found
        out.append((0, 0.0, 0.0) if n_p == 0 else (n_p, n_c / n_p, d_e / n_c))
    return out
