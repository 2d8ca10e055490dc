"""Identification of the per-leg geometry from measured poses (calibration).

Each measurement is a pose q_k (e.g. from a laser tracker) with the six slider readings
theta_k. Leg i closes when |A_i(q_k) - b_i - theta_ki u_i| = l_i, so its residual

    r_ki = |A_i(q_k) - b_i - theta_ki u_i| - l_i      (m)

depends only on that leg's nine parameters: the rail origin b_i (3, base frame), the rail
direction u_i (2: a step in the plane normal to u_i, then normalised), the platform joint a_i
(3, platform frame) and the rod length l_i (1). The legs are therefore six independent
least-squares problems, solved by Gauss-Newton with the exact Jacobian

    dr/db = -n^T,  dr/du . t = -theta n . t,  dr/da = n^T R,  dr/dl = -1,   n = unit(A - C),

and a step from the singular value decomposition of the column-scaled Jacobian: directions
whose singular value is below :data:`RANK_RTOL` times the largest are not identified by the
poses, get no step, and are reported (for example equal rotations in every pose leave a_i - b_i
identified but not a_i and b_i apart). Standard deviations come from s^2 (J^T J)^+ with s^2
the residual variance after the fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .fk import _rotation
from .geometry import N_LEGS, Geometry

PARAMETERS = ("rail_origin_x", "rail_origin_y", "rail_origin_z", "rail_direction_t1", "rail_direction_t2",
              "platform_joint_x", "platform_joint_y", "platform_joint_z", "l")
"""The nine parameters of one leg, in Jacobian column order (m; the rail-direction steps in rad)."""
RANK_RTOL = 1e-4
"""Relative singular value (of the column-scaled Jacobian) below which a direction counts as not identified:
measured by a factor 10^4 worse than the best direction (with one orientation in every pose the three
directions mixing platform joint and rail origin sit near 1e-5, the noise of the measured angles;
with +-3 deg of tilt the weakest identified one near 7e-4)."""


def tangent_basis(u: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal vectors normal to the unit vector u (the rail-direction parameters)."""
    k = int(np.argmin(np.abs(u)))
    t1 = np.cross(u, np.eye(3)[k])
    t1 /= np.linalg.norm(t1)
    return np.stack([t1, np.cross(u, t1)])


def leg_residuals(geometry: Geometry, theta: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """(n, 6) closure residuals |A_i - b_i - theta_i u_i| - l_i, m."""
    R = _rotation(poses[:, 3:6])
    A = poses[:, None, 0:3] + np.einsum("njk,ik->nij", R, geometry.a)
    d = A - geometry.b[None] - theta[:, :, None] * geometry.u[None]
    return np.linalg.norm(d, axis=-1) - geometry.l[None]


def _leg_jacobian(R, A, b, u, l, theta) -> tuple[np.ndarray, np.ndarray]:
    d = A - b - theta[:, None] * u
    dist = np.linalg.norm(d, axis=1)
    n = d / dist[:, None]
    J = np.empty((len(theta), 9))
    J[:, 0:3] = -n
    J[:, 3:5] = -theta[:, None] * (n @ tangent_basis(u).T)
    J[:, 5:8] = np.einsum("nj,njk->nk", n, R)
    J[:, 8] = -1.0
    return dist - l, J


@dataclass(frozen=True)
class Identification:
    """Outcome of :func:`identify`."""

    geometry: Geometry
    """The identified geometry (the start's centre of mass kept)."""
    residual_before: np.ndarray
    """(n, 6) closure residuals with the start geometry, m."""
    residual_after: np.ndarray
    """(n, 6) closure residuals with the identified geometry, m."""
    change: np.ndarray
    """(6, 9) identified minus start parameters (:data:`PARAMETERS`; rail-direction changes as
    the rotation of u_i, rad, resolved along the start's tangent basis)."""
    std: np.ndarray
    """(6, 9) standard deviations of the parameters (NaN where not identified)."""
    rank: np.ndarray
    """(6,) rank of each leg's identification Jacobian (9: every parameter identified)."""
    unidentified: list[dict] = field(default_factory=list)
    """Per direction not identified: {leg (1..6), combination {parameter: weight}}."""
    iterations: int = 0

    @property
    def rms_before(self) -> float:
        return float(np.sqrt(np.mean(self.residual_before**2)))

    @property
    def rms_after(self) -> float:
        return float(np.sqrt(np.mean(self.residual_after**2)))



def _leg_svd(R, poses, a, b, u, l, theta):
    """(residual, column scales, U, s, Vt, kept) of one leg's Jacobian at its parameters: the SVD
    of the column-scaled Jacobian and the singular values above RANK_RTOL of the largest."""
    r, J = _leg_jacobian(R, poses[:, 0:3] + R @ a, b, u, l, theta)
    scale = np.linalg.norm(J, axis=0)
    scale[scale == 0] = 1.0
    U, s, Vt = np.linalg.svd(J / scale, full_matrices=False)
    return r, scale, U, s, Vt, s > RANK_RTOL * s[0]

def identify(geometry: Geometry, theta: np.ndarray, poses: np.ndarray, max_iter: int = 30, tol: float = 1e-13) -> Identification:
    """Least-squares per-leg geometry from measurements theta (n, 6) and poses (n, 6), from ``geometry``."""
    theta, poses = np.asarray(theta, dtype=float), np.asarray(poses, dtype=float)
    R = _rotation(poses[:, 3:6])
    b, u, a, l = (np.array(x, dtype=float) for x in (geometry.b, geometry.u, geometry.a, geometry.l))
    b0, u0, a0, l0 = b.copy(), u.copy(), a.copy(), l.copy()
    std = np.full((N_LEGS, 9), np.nan)
    rank = np.zeros(N_LEGS, dtype=int)
    unidentified: list[dict] = []
    iterations = 0
    n_obs = theta.shape[0]
    for i in range(N_LEGS):
        for it in range(max_iter):
            r, scale, U, s, Vt, keep = _leg_svd(R, poses, a[i], b[i], u[i], l[i], theta[:, i])
            step = -(Vt[keep].T @ ((U[:, keep].T @ r) / s[keep])) / scale
            b[i] += step[0:3]
            t = tangent_basis(u[i])
            u[i] = u[i] + step[3] * t[0] + step[4] * t[1]
            u[i] /= np.linalg.norm(u[i])
            a[i] += step[5:8]
            l[i] += step[8]
            iterations = max(iterations, it + 1)
            if np.max(np.abs(step)) < tol:
                break
        r, scale, _, s, Vt, keep = _leg_svd(R, poses, a[i], b[i], u[i], l[i], theta[:, i])
        rank[i] = int(np.sum(keep))
        dof = max(n_obs - rank[i], 1)
        s2 = float(r @ r) / dof
        cov = (Vt[keep].T / s[keep] ** 2) @ Vt[keep] / np.outer(scale, scale) * s2
        identified = np.ones(9, dtype=bool)
        for v in Vt[~keep]:
            weights = v / scale
            weights /= np.max(np.abs(weights))
            combo = {PARAMETERS[k]: round(float(w), 3) for k, w in enumerate(weights) if abs(w) > 0.05}
            unidentified.append({"leg": i + 1, "combination": combo})
            identified &= np.abs(weights) <= 0.05
        std[i] = np.where(identified, np.sqrt(np.maximum(np.diag(cov), 0.0)), np.nan)
    change = np.zeros((N_LEGS, 9))
    change[:, 0:3] = b - b0
    for i in range(N_LEGS):
        t = tangent_basis(u0[i])
        change[i, 3:5] = [math.atan2(float(u[i] @ t[k]), float(u[i] @ u0[i])) for k in (0, 1)]
    change[:, 5:8] = a - a0
    change[:, 8] = l - l0
    identified_geometry = Geometry(a=a, b=b, l=l, com=geometry.com, u=u)
    return Identification(
        geometry=identified_geometry, residual_before=leg_residuals(geometry, theta, poses),
        residual_after=leg_residuals(identified_geometry, theta, poses), change=change, std=std, rank=rank,
        unidentified=unidentified, iterations=iterations,
    )


def machine_toml(name: str, source_text: str, geometry: Geometry) -> str:
    """The text of a machine file: ``source_text`` (the start machine's file) with its
    ``[geometry.legs]`` replaced by the identified legs, appended after the [geometry] table."""
    import tomllib

    doc = tomllib.loads(source_text)
    doc.get("geometry", {}).pop("legs", None)
    doc["name"] = name
    rows = lambda M: "[\n" + "".join(f"    [{', '.join(repr(float(v)) for v in r)}],\n" for r in M) + "]"  # noqa: E731
    legs = (
        "[geometry.legs]  # identified by hexapod calibrate\n"
        f"rail_origin = {rows(geometry.b)}    # m, base frame\n"
        f"rail_direction = {rows(geometry.u)}    # unit vectors, base frame\n"
        f"platform_joint = {rows(geometry.a)}    # m, platform frame\n"
        f"l = [{', '.join(repr(float(v)) for v in geometry.l)}]    # m\n"
    )
    return _dump(doc, legs)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return repr(v)


def _dump(doc: dict, legs: str) -> str:
    """TOML text of a machine document (plain values and one level of tables), with ``legs``
    after the [geometry] table."""
    lines = [f"{k} = {_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for name, table in doc.items():
        if not isinstance(table, dict):
            continue
        lines += ["", f"[{name}]"] + [f"{k} = {_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
        if name == "geometry":
            lines += ["", legs.rstrip("\n")]
    return "\n".join(lines) + "\n"
