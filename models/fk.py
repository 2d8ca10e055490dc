"""Forward kinematics that knows its assembly mode, and the search for every assembly mode.

A 6-PUS has several real poses q for one set of slider positions theta (its assembly modes).
The solver here works on the loop-closure equations of the legs,

    F_i(q, theta) = (|A_i(q) - C_i(theta_i)|^2 - l_i^2) / (2 l_i) = 0,     i = 1..6,

which are defined for every pose (the inverse kinematics of Eqs. 1-4 is NaN where a leg cannot
reach, which stops a plain Newton method far from the solution). A root of F with the slider
below its platform joint on every leg, (A_i - C_i) . u_i > 0 with u_i the rail direction, is a
root of IK(q) = theta; a root with a slider above its joint belongs to the other branch of that
leg's quadratic and is not a solution of the model's IK.

The method is damped Newton (Levenberg-Marquardt, with damping mu = |F| that vanishes at a
regular root, so convergence stays quadratic there) with an Armijo backtracking line search on
1/2 |F|^2, vectorised over a batch of start poses. The Jacobian is exact:
dF_i/dp = d_i / l_i and dF_i/d(angles) = ((R a_i) x d_i)^T W / l_i with d_i = A_i - C_i and W the
map from angle rates to the angular velocity (:func:`hexapod.models.kinematics.angular_velocity_map`).

The assembly mode of a solution is told by sigma * det(E) (docs/conventions.md §4): the nominal
mode, the one of the home pose, has sigma * det(E) > 0; crossing det(E) = 0 is the only way
from one mode to another.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .geometry import N_LEGS, Geometry
from .kinematics import rotation_matrix_np

ARMIJO = 1e-4
"""Sufficient decrease of 1/2 |F|^2 asked of a step (fraction of the linear prediction)."""
MAX_HALVINGS = 30
"""Backtracking halvings of a step before the start is given up."""


@dataclass(frozen=True)
class FKResult:
    """One solution of the forward kinematics."""

    q: np.ndarray
    """Pose (x, y, z, roll, pitch, yaw), SI, whose inverse kinematics is theta."""
    residual: float
    """max_i |theta_i(q) - theta_i|, m (the model's inverse kinematics at q)."""
    det_E: float = math.nan
    """det(E) at q, m^3."""
    sigma_det_E: float = math.nan
    """sigma * det(E), m^3: > 0 in the nominal assembly mode."""
    nominal: bool = True
    """Whether q is in the nominal assembly mode (sigma * det(E) > 0)."""
    iterations: int = 0
    """Newton iterations of the run that produced q."""
    violations: list[dict[str, Any]] = field(default_factory=list)
    """The machine limits q breaks (:func:`hexapod.models.limits.pose_violations`); filled by
    :meth:`hexapod.models.Model.assembly_modes`, empty otherwise."""

    def as_dict(self) -> dict[str, Any]:
        """Plain values (for JSON): the pose with angles in degrees."""
        return {
            "pose": {"x": float(self.q[0]), "y": float(self.q[1]), "z": float(self.q[2]),
                     "roll_deg": math.degrees(self.q[3]), "pitch_deg": math.degrees(self.q[4]),
                     "yaw_deg": math.degrees(self.q[5])},
            "residual": self.residual, "det_E": self.det_E, "sigma_det_E": self.sigma_det_E,
            "nominal": self.nominal, "iterations": self.iterations, "violations": self.violations,
        }


@dataclass(frozen=True)
class FKBatch:
    """Forward kinematics of a batch (:meth:`hexapod.models.Model.forward_kinematics_batch`)."""

    q: np.ndarray
    """(N, 6) poses."""
    residual: np.ndarray
    """(N,) max |theta(q) - theta| per row, m (inf where a leg cannot reach)."""
    det_E: np.ndarray
    """(N,) det(E), m^3."""
    sigma_det_E: np.ndarray
    """(N,) sigma * det(E), m^3."""
    nominal: np.ndarray
    """(N,) bool: sigma * det(E) > 0."""
    converged: np.ndarray
    """(N,) bool: a root with every slider below its joint and the residual within tolerance."""
    iterations: np.ndarray
    """(N,) Newton iterations."""

    @property
    def ok(self) -> np.ndarray:
        """(N,) bool: converged and nominal."""
        return self.converged & self.nominal


def rails(geometry: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """(origins, directions) of the six rails, (6, 3) each: C_i = origin_i + theta_i u_i."""
    return np.asarray(geometry.b, dtype=float), np.asarray(geometry.u, dtype=float)


def _angle_map(angles: np.ndarray) -> np.ndarray:
    """W(angles) of :func:`hexapod.models.kinematics.angular_velocity_map` for rows (n, 3) -> (n, 3, 3)."""
    p, y = angles[:, 1], angles[:, 2]
    cp, sp, cy, sy = np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    z, o = np.zeros_like(p), np.ones_like(p)
    return np.stack([np.stack([cy * cp, -sy, z], -1), np.stack([sy * cp, cy, z], -1), np.stack([-sp, z, o], -1)], -2)


def _rotation(angles: np.ndarray) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for rows (n, 3) -> (n, 3, 3), filled entry by entry."""
    cr, cp, cy = np.cos(angles).T
    sr, sp, sy = np.sin(angles).T
    R = np.empty((angles.shape[0], 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sp, cp * sr, cp * cr
    return R


def closure(q: np.ndarray, theta: np.ndarray, geometry: Geometry, jacobian: bool = True):
    """(F (n, 6), dF/dq (n, 6, 6) or None, d = A - C (n, 6, 3)) for poses q (n, 6), theta (n, 6)."""
    R = _rotation(q[:, 3:6])
    Ra = np.einsum("njk,ik->nij", R, geometry.a)
    origin, u = rails(geometry)
    d = q[:, None, 0:3] + Ra - origin[None] - theta[:, :, None] * u[None]
    l = np.asarray(geometry.l, dtype=float)
    F = (np.einsum("nij,nij->ni", d, d) - l**2) / (2 * l)
    if not jacobian:
        return F, None, d
    J = np.empty(q.shape[:1] + (N_LEGS, 6))
    J[:, :, 0:3] = d / l[:, None]
    J[:, :, 3:6] = np.einsum("nij,njk->nik", np.cross(Ra, d), _angle_map(q[:, 3:6])) / l[:, None]
    return F, J, d


def ik(q: np.ndarray, geometry: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """(theta, reach margin) of poses q (n, 6) in numpy, the expressions of
    :func:`hexapod.models.kinematics.leg_heights` (theta NaN where a leg cannot reach)."""
    R = rotation_matrix_np(q[:, 3:6])
    A = q[:, None, 0:3] + np.einsum("njk,ik->nij", R, geometry.a)
    origin, u = rails(geometry)
    l2 = np.asarray(geometry.l) ** 2
    with np.errstate(invalid="ignore"):
        if geometry.vertical_rails:
            margin = l2 - np.sum((A[:, :, :2] - origin[None, :, :2]) ** 2, axis=-1)
            return A[:, :, 2] - np.sqrt(margin), margin
        w = A - origin[None]
        s = np.einsum("nij,ij->ni", w, u)
        margin = s * s - np.einsum("nij,nij->ni", w, w) + l2
        return s - np.sqrt(margin), margin


def det_E(q: np.ndarray, theta: np.ndarray, geometry: Geometry) -> np.ndarray:
    """det(E) (n,) with rows (e_i, C_i x e_i), e_i = (A_i - C_i) / l_i (docs/conventions.md §4)."""
    _, _, d = closure(q, theta, geometry, jacobian=False)
    origin, u = rails(geometry)
    C = origin[None] + theta[:, :, None] * u[None]
    e = d / np.asarray(geometry.l)[None, :, None]
    return np.linalg.det(np.concatenate([e, np.cross(C, e)], axis=-1))


def canonical(q: np.ndarray) -> np.ndarray:
    """Poses (n, 6) with angles in the canonical ranges roll, yaw in (-pi, pi], pitch in
    [-pi/2, pi/2] (the same rotation); rows already inside are returned unchanged."""
    q = np.array(q, dtype=float)
    a = q[:, 3:6]
    inside = (np.abs(a[:, 0]) <= np.pi) & (np.abs(a[:, 1]) <= np.pi / 2) & (np.abs(a[:, 2]) <= np.pi)
    if not inside.all():
        R = rotation_matrix_np(a[~inside])
        q[~inside, 3] = np.arctan2(R[:, 2, 1], R[:, 2, 2])
        q[~inside, 4] = np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0))
        q[~inside, 5] = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return q


@dataclass(frozen=True)
class NewtonRun:
    """Outcome of :func:`solve` for a batch of starts."""

    q: np.ndarray
    """(n, 6) last iterates (canonical angles)."""
    closure: np.ndarray
    """(n,) max_i |F_i| at q, m."""
    converged: np.ndarray
    """(n,) bool: max |F| <= tol."""
    branch_ok: np.ndarray
    """(n,) bool: every slider below its platform joint, (A_i - C_i) . u_i > 0."""
    iterations: np.ndarray
    """(n,) iterations taken."""


def solve(geometry: Geometry, theta: np.ndarray, starts: np.ndarray, tol: float = 1e-13, max_iter: int = 60) -> NewtonRun:
    """Damped Newton with line search on F(q, theta) = 0 from each row of ``starts`` (n, 6).

    ``theta`` is (6,) (shared) or (n, 6). A start whose line search fails (no decrease after
    :data:`MAX_HALVINGS` halvings) stops there, unconverged.
    """
    q = np.array(starts, dtype=float).reshape(-1, 6)
    n = q.shape[0]
    th = np.broadcast_to(np.asarray(theta, dtype=float), (n, N_LEGS))
    F, J, _ = closure(q, th, geometry)
    phi = 0.5 * np.einsum("ni,ni->n", F, F)
    active = np.max(np.abs(F), axis=1) > tol
    stuck = np.zeros(n, dtype=bool)
    iterations = np.zeros(n, dtype=int)
    eye = np.eye(6)
    for _ in range(max_iter):
        idx = np.flatnonzero(active & ~stuck)
        if idx.size == 0:
            break
        Fa, Ja = F[idx], J[idx]
        g = np.einsum("nij,ni->nj", Ja, Fa)  # gradient of phi
        mu = np.sqrt(2 * phi[idx])  # |F|: vanishes at a regular root
        H = np.einsum("nij,nik->njk", Ja, Ja) + mu[:, None, None] * eye
        step = -np.linalg.solve(H, g[..., None])[..., 0]
        slope = np.einsum("ni,ni->n", g, step)
        t = np.ones(idx.size)
        todo = np.ones(idx.size, dtype=bool)
        q_new = q[idx].copy()
        F_new, J_new, phi_new = Fa.copy(), Ja.copy(), phi[idx].copy()
        for _ in range(MAX_HALVINGS):
            k = np.flatnonzero(todo)
            if k.size == 0:
                break
            trial = q[idx[k]] + t[k, None] * step[k]
            Ft, Jt, _ = closure(trial, th[idx[k]], geometry)
            pt = 0.5 * np.einsum("ni,ni->n", Ft, Ft)
            ok = np.isfinite(pt) & (pt <= phi[idx[k]] + ARMIJO * t[k] * slope[k])
            acc = k[ok]
            q_new[acc], F_new[acc], J_new[acc], phi_new[acc] = trial[ok], Ft[ok], Jt[ok], pt[ok]
            todo[acc] = False
            t[k[~ok]] *= 0.5
        stuck[idx[todo]] = True
        moved = idx[~todo]
        q[moved], F[moved], J[moved], phi[moved] = q_new[~todo], F_new[~todo], J_new[~todo], phi_new[~todo]
        iterations[moved] += 1
        active[moved] = np.max(np.abs(F[moved]), axis=1) > tol
    q = canonical(q)
    F, _, d = closure(q, th, geometry, jacobian=False)
    _, u = rails(geometry)
    res = np.max(np.abs(F), axis=1)
    branch = np.all(np.einsum("nij,ij->ni", d, u) > 0, axis=1)
    return NewtonRun(q=q, closure=res, converged=res <= tol, branch_ok=branch, iterations=iterations)


def start_poses(geometry: Geometry, theta: np.ndarray, count: int) -> np.ndarray:
    """``count`` deterministic start poses (a Halton sequence, unscrambled) over the box of
    poses the legs can close: x, y within the rail circle, z from the lowest slider to the
    highest slider plus the longest leg, every orientation (roll, yaw in [-pi, pi], pitch in
    [-pi/2, pi/2])."""
    from scipy.stats import qmc

    origin, _ = rails(geometry)
    reach = float(np.max(np.linalg.norm(origin[:, :2], axis=1)))
    lmax = float(np.max(geometry.l))
    lo = np.array([-reach, -reach, float(np.min(theta)), -np.pi, -np.pi / 2, -np.pi])
    hi = np.array([reach, reach, float(np.max(theta)) + lmax, np.pi, np.pi / 2, np.pi])
    u = qmc.Halton(d=6, scramble=False).random(count + 1)[1:]  # the first point is the box's corner
    return lo + (hi - lo) * u


def distinct(q: np.ndarray, atol: float = 1e-7) -> np.ndarray:
    """Indices of the distinct poses among rows of q (n, 6): a row is dropped when an earlier kept
    row has the same position and rotation matrix within atol (m, and per entry of R)."""
    key = np.concatenate([q[:, :3], rotation_matrix_np(q[:, 3:6]).reshape(-1, 9)], axis=1)
    keep: list[int] = []
    for k in range(key.shape[0]):
        if not keep or np.min(np.max(np.abs(key[keep] - key[k]), axis=1)) > atol:
            keep.append(k)
    return np.array(keep, dtype=int)
