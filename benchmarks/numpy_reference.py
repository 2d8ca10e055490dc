"""Plain numpy kinematics of the 6-PUS manipulator: the baselines of the benchmarks.

Written from the paper's equations independently of ``hexapod.models`` (no CasADi): IK
(Eqs. 1-4), E (Eq. 5), det(E) and the pressure angles (Eqs. 18-20). The tests use it as an
independent check of the sweep.
"""

from __future__ import annotations

import numpy as np


def layout(radius: float, psi: float) -> np.ndarray:
    """Joint k at 120 deg * (k // 2) -/+ psi / 2 (Fig. 2a), (6, 3)."""
    k = np.arange(6)
    ang = np.radians(120.0) * (k // 2) + np.where(k % 2 == 0, -psi / 2, psi / 2)
    return np.column_stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(6)])


def rotation(r, p, y) -> np.ndarray:
    """Rz(y) Ry(p) Rx(r); broadcasts over arrays of angles (..., 3, 3)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


class NumpyManipulator:
    """IK, E, det(E) and alpha_i for one design (l, psi_p, psi_b, R_p, R_b)."""

    def __init__(self, l: float, psi_p: float, psi_b: float, R_p: float, R_b: float):
        self.a = layout(R_p, psi_p)
        self.b = layout(R_b, psi_b)
        self.l = l

    def one(self, q: np.ndarray):
        """(theta (NaN if unreachable), reach margin, det(E), alpha) at one pose, a loop-friendly form."""
        R = rotation(q[3], q[4], q[5])
        A = q[:3] + self.a @ R.T
        g2 = (A[:, 0] - self.b[:, 0]) ** 2 + (A[:, 1] - self.b[:, 1]) ** 2
        margin = self.l**2 - g2
        with np.errstate(invalid="ignore"):
            theta = A[:, 2] - np.sqrt(margin)
        C = self.b.copy()
        C[:, 2] = theta
        e = (A - C) / self.l
        E = np.hstack([e, np.cross(C, e)])
        if not np.all(margin > 0):
            return theta, margin, np.nan, np.full(6, np.nan)
        det = np.linalg.det(E)
        try:
            W = np.linalg.inv(E)
        except np.linalg.LinAlgError:  # exactly singular: the reciprocal twist is at 90 deg
            return theta, margin, det, np.full(6, np.pi / 2)
        V = W[:3].T + np.cross(W[3:].T, A)
        alpha = np.arccos(np.minimum(np.abs(np.sum(V * e, axis=1)) / np.linalg.norm(V, axis=1), 1.0))
        return theta, margin, det, alpha

    def batch(self, Q: np.ndarray, with_alpha: bool = True):
        """The same for a batch (N, 6); unreachable poses give NaN."""
        R = rotation(Q[:, 3], Q[:, 4], Q[:, 5])
        A = Q[:, None, :3] + np.einsum("nij,kj->nki", R, self.a)
        g2 = (A[..., 0] - self.b[:, 0]) ** 2 + (A[..., 1] - self.b[:, 1]) ** 2
        margin = self.l**2 - g2
        with np.errstate(invalid="ignore"):
            theta = A[..., 2] - np.sqrt(margin)
        C = np.broadcast_to(self.b, A.shape).copy()
        C[..., 2] = theta
        e = (A - C) / self.l
        E = np.concatenate([e, np.cross(C, e)], axis=-1)
        ok = np.all(margin > 0, axis=1)
        E[~ok] = np.eye(6)
        det = np.where(ok, np.linalg.det(E), np.nan)
        if not with_alpha:
            return theta, margin, det, None
        singular = ok & (det == 0)
        E[singular] = np.eye(6)
        W = np.linalg.inv(E)
        V = np.swapaxes(W[:, :3], 1, 2) + np.cross(np.swapaxes(W[:, 3:], 1, 2), A)
        with np.errstate(invalid="ignore"):
            alpha = np.arccos(np.minimum(np.abs(np.sum(V * e, axis=-1)) / np.linalg.norm(V, axis=-1), 1.0))
        alpha[~ok] = np.nan
        alpha[singular] = np.pi / 2  # exactly singular: the reciprocal twist is at 90 deg
        return theta, margin, det, alpha
