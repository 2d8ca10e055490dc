"""Dynamical decoupling (Eqs. 13-16).

With E_c the wrench matrix with moments about the platform's centre of mass and
M = diag(m, m, m, J_base) (J_base = R J R^T, the inertia in base axes), the kinetic energy is
T = 1/2 |D dtheta/dt|^2 + 1/2 m_s |dtheta/dt|^2 with

    D = M^(1/2) E_c^-1 G                                         (Eq. 14)

The actuators are dynamically decoupled exactly when the columns of D are orthogonal. The
coupling index is the root mean square of the cosines between the 30 ordered pairs of columns:
0 for a decoupled mechanism, 1 when all columns are parallel. The paper's Eq. 15 mechanism
(G = I) has det(E) = 8 sqrt(Jx Jy Jz / m^3) (Eq. 16) and D^T D diagonal.
"""

from __future__ import annotations

import casadi as ca

from .screws import det_and_adjugate


def decoupling_matrix(rows_c: list[list[ca.SX]], G: ca.SX, m: ca.SX, J_sqrt_base: ca.SX) -> ca.SX:
    """D = M^(1/2) E_c^-1 G with M^(1/2) = blkdiag(sqrt(m) I3, J_sqrt_base)."""
    det, adj = det_and_adjugate(rows_c)
    inv = ca.vertcat(*[ca.horzcat(*r) for r in adj]) / det
    M_sqrt = ca.diagcat(ca.sqrt(m) * ca.SX.eye(3), J_sqrt_base)
    return ca.mtimes(ca.mtimes(M_sqrt, inv), G)


def coupling_index(D: ca.SX) -> ca.SX:
    """RMS cosine between distinct columns of D (0 = decoupled)."""
    N = ca.mtimes(D.T, D)
    n = N.shape[0]
    total = 0
    for i in range(n):
        for j in range(n):
            if i != j:
                total = total + N[i, j] ** 2 / (N[i, i] * N[j, j])
    return ca.sqrt(total / (n * (n - 1)))
