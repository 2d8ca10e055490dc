"""Kinematics: platform joints A_i(q), inverse kinematics (Eqs. 1-4), forward kinematics.

Pose q = (x, y, z, roll, pitch, yaw); R = Rz(yaw) Ry(pitch) Rx(roll) about fixed axes;
A_i = p + R a_i. Inverse kinematics with the slider below its platform joint:

    g_i^2   = (x_Ai - x_Bi)^2 + (y_Ai - y_Bi)^2          (Eqs. 1-2)
    h_i     = sqrt(l_i^2 - g_i^2)                         (Eq. 3)
    theta_i = z_Ai - h_i                                   (Eq. 4)

The reach margin l_i^2 - g_i^2 is > 0 exactly when leg i can reach. The builders here take
CasADi SX expressions and return SX expressions. On a general geometry (rails along u_i from
b_i) each leg is the quadratic |A_i - b_i - theta_i u_i| = l_i, the slider behind its joint
along u_i (:func:`leg_heights`); :mod:`hexapod.models.model` wraps them into
``casadi.Function`` objects.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .geometry import N_LEGS, Geometry, SymbolicGeometry


def rotation_matrix(angles: ca.SX) -> ca.SX:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for angles = (roll, pitch, yaw), SX 3x3."""
    r, p, y = angles[0], angles[1], angles[2]
    cr, sr, cp, sp, cy, sy = ca.cos(r), ca.sin(r), ca.cos(p), ca.sin(p), ca.cos(y), ca.sin(y)
    return ca.vertcat(
        ca.horzcat(cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        ca.horzcat(sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        ca.horzcat(-sp, cp * sr, cp * cr),
    )


def _matrices(*rows: tuple[np.ndarray, ...]) -> np.ndarray:
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def rotation_matrix_np(angles: np.ndarray) -> np.ndarray:
    """Plain numpy R = Rz(yaw) Ry(pitch) Rx(roll): angles (3,) -> (3, 3), or rows (n, 3) -> (n, 3, 3)
    (each row's R has the same bits alone or in a batch)."""
    a = np.asarray(angles, dtype=float)
    (cr, cp, cy), (sr, sp, sy) = ([f(a[..., k]) for k in range(3)] for f in (np.cos, np.sin))
    o, z = np.ones_like(cr), np.zeros_like(cr)
    Rx, Ry = _matrices((o, z, z), (z, cr, -sr), (z, sr, cr)), _matrices((cp, z, sp), (z, o, z), (-sp, z, cp))
    return _matrices((cy, -sy, z), (sy, cy, z), (z, z, o)) @ Ry @ Rx


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad, in [0, pi]) between orientations (roll, pitch, yaw), (3,) or rows (n, 3):
    atan2(|vee(M - M^T)| / 2, (trace(M) - 1) / 2) with M = Ra^T Rb, accurate to rounding at every
    angle (the arccos of the trace alone loses half the digits near 0 and near pi)."""
    Ra, Rb = rotation_matrix_np(a), rotation_matrix_np(b)
    M = np.swapaxes(Ra, -1, -2) @ Rb
    vee = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], axis=-1)
    return np.arctan2(np.linalg.norm(vee, axis=-1) / 2.0, (np.trace(M, axis1=-2, axis2=-1) - 1.0) / 2.0)


def angular_velocity_map(angles: ca.SX) -> ca.SX:
    """W(angles) with omega = W * d(roll, pitch, yaw)/dt, omega in the base frame.

    omega = yaw_dot z + pitch_dot Rz y + roll_dot Rz Ry x (fixed-axis X-Y-Z convention).
    """
    p, y = angles[1], angles[2]
    return ca.vertcat(
        ca.horzcat(ca.cos(y) * ca.cos(p), -ca.sin(y), 0),
        ca.horzcat(ca.sin(y) * ca.cos(p), ca.cos(y), 0),
        ca.horzcat(-ca.sin(p), 0, 1),
    )


def platform_points(q: ca.SX, geometry: Geometry | SymbolicGeometry, R: ca.SX | None = None) -> list[ca.SX]:
    """A_i = p + R a_i for the six legs: a list of six SX 3-vectors (base frame).

    ``R`` may be given (e.g. as a symbol) instead of being built from q's angles.
    """
    if R is None:
        R = rotation_matrix(q[3:6])
    p = q[0:3]
    a = geometry.a
    rows = [ca.DM(a[i]) if isinstance(a, np.ndarray) else a[i, :].T for i in range(N_LEGS)]
    return [p + ca.mtimes(R, rows[i]) for i in range(N_LEGS)]


def leg_heights(A: list[ca.SX], geometry: Geometry | SymbolicGeometry) -> tuple[list[ca.SX], list[ca.SX]]:
    """(theta_i, reach margin l_i^2 - g_i^2) for joint positions A (Eqs. 1-4).

    theta_i is NaN where the margin is negative (the leg cannot reach).
    """
    theta, margin = [], []
    if not geometry.vertical_rails:
        # |A - b - theta u| = l: theta^2 - 2 theta (u.w) + |w|^2 - l^2 = 0 with w = A - b; the
        # smaller root, (A - C).u = sqrt(margin) > 0, puts the slider behind its joint along u
        for i in range(N_LEGS):
            w = A[i] - ca.DM(geometry.b[i])
            s = ca.dot(ca.DM(geometry.u[i]), w)
            m = s * s - ca.dot(w, w) + geometry.l[i] ** 2
            margin.append(m)
            theta.append(s - ca.sqrt(m))
        return theta, margin
    for i in range(N_LEGS):
        dx = A[i][0] - geometry.b[i, 0]
        dy = A[i][1] - geometry.b[i, 1]
        m = geometry.l[i] ** 2 - (dx * dx + dy * dy)
        margin.append(m)
        theta.append(A[i][2] - ca.sqrt(m))
    return theta, margin


def slider_points(theta: list[ca.SX], geometry: Geometry | SymbolicGeometry) -> list[ca.SX]:
    """C_i = (x_Bi, y_Bi, theta_i) on vertical rails, else b_i + theta_i u_i."""
    if not geometry.vertical_rails:
        return [ca.DM(geometry.b[i]) + theta[i] * ca.DM(geometry.u[i]) for i in range(N_LEGS)]
    return [ca.vertcat(geometry.b[i, 0], geometry.b[i, 1], theta[i]) for i in range(N_LEGS)]


def transmission(rows: list[list[ca.SX]], geometry: Geometry | SymbolicGeometry) -> list[ca.SX]:
    """e_i . u_i per leg (G = diag of it, E xi = G dtheta): e_zi on vertical rails."""
    if not geometry.vertical_rails:
        return [sum(r[k] * float(geometry.u[i][k]) for k in range(3)) for i, r in enumerate(rows)]
    return [r[2] for r in rows]
