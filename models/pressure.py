"""Pressure angles (Eqs. 18-21).

With every actuator but i stalled, the platform can only move along the twist Omega_i
reciprocal to the five other wrenches (Eq. 18): Omega_i = E^-1 ê_i, column i of E^-1. The
velocity of joint A_i on that twist is V_Ai = v + omega x A_i (Eq. 19); the leg pushes the
platform along e_i, so the pressure angle is

    alpha_i = arccos(|V_Ai . e_i| / |V_Ai|)                      (Eq. 20)

and the machine must keep alpha_i <= alpha_KP (Eq. 21). Eq. 20 does not change when Omega_i
is scaled, so it is evaluated on column i of adj(E) = det(E) E^-1: no division by det(E),
alpha_i -> 90 deg as det(E) -> 0 (the paper's "pressure angle of the linearly dependent
sub-chain is pi/2"). Since E Omega_i = ê_i, V_Ai . e_i = 1 and cos alpha_i = 1 / |V_Ai|;
optimizers use the smooth form |V_Ai|^2 cos^2(alpha_KP) - 1 <= 0 (docs/conventions.md §5).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from .geometry import N_LEGS

_TINY = 1e-300


def reciprocal_velocities(adj: list[list[ca.SX]], A: Sequence[ca.SX]) -> list[ca.SX]:
    """det(E) * V_Ai for each leg: velocity of A_i on column i of adj(E)."""
    out = []
    for i in range(N_LEGS):
        v = ca.vertcat(adj[0][i], adj[1][i], adj[2][i])
        w = ca.vertcat(adj[3][i], adj[4][i], adj[5][i])
        out.append(v + ca.cross(w, A[i]))
    return out


def pressure_angles(rows: list[list[ca.SX]], adj: list[list[ca.SX]], A: Sequence[ca.SX]) -> list[ca.SX]:
    """alpha_i (rad) of Eq. 20 for the six legs."""
    alpha = []
    for i, V in enumerate(reciprocal_velocities(adj, A)):
        e = ca.vertcat(*rows[i][:3])
        cos_a = ca.fabs(ca.dot(V, e)) / ca.fmax(ca.norm_2(V), _TINY)
        alpha.append(ca.acos(ca.fmin(cos_a, 1.0)))
    return alpha


def pressure_excess(
    det: ca.SX, adj: list[list[ca.SX]], A: Sequence[ca.SX], alpha_kp: float
) -> list[ca.SX]:
    """Smooth form of Eq. 21: |V_Ai|^2 cos^2(alpha_KP) - 1 (<= 0 when alpha_i <= alpha_KP).

    V_Ai here is the velocity on column i of E^-1 (= adj / det), so V_Ai . e_i = 1.
    """
    c2 = float(ca.cos(alpha_kp)) ** 2
    return [ca.sumsqr(V) * c2 / (det * det) - 1 for V in reciprocal_velocities(adj, A)]
