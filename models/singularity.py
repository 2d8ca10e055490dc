"""Twists inside singularity (Eqs. 6-10).

A small platform displacement (dr, dphi) about the origin O moves joint A_i by
dr + dphi x A_i (Eq. 6). The gradient of det(E) with respect to (dr, dphi) -- order
(dr_x, dr_y, dr_z, dphi_x, dphi_y, dphi_z) -- is taken by automatic differentiation, never by
hand-written partials. Two leg models:

- ``"ik"`` (sliders following IK): the physical model, the one the controller sees. After the
  displacement, C_i moves along its rail so that |A_i C_i| = l_i (Eqs. 7-8).
- ``"locked"`` (sliders locked): C_i stays where it is and e_i = (A_i - C_i) / l_i with the
  nominal l_i, as the paper's Section 4 example computes its partial derivatives.

At det(E) = 0 the gradient is a single constraint (Eq. 10), so five independent twists keep
the manipulator singular (an orthonormal basis of its null space, :func:`singular_twists`) and
the gradient itself is the "twist-gradient" $*, the fastest way out.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np

from .geometry import N_LEGS, Geometry
from .kinematics import leg_heights, slider_points
from .screws import determinant, wrench_rows

LEG_MODELS = ("ik", "locked")


def det_gradient(A: Sequence[ca.SX], geometry: Geometry, leg_model: str) -> ca.SX:
    """d det(E) / d(dr, dphi) at the current joints A (SX 6-vector)."""
    if leg_model not in LEG_MODELS:
        raise ValueError(f"leg_model = {leg_model!r}: expected one of {LEG_MODELS}")
    d = ca.SX.sym("d", 6)
    displaced = [A[i] + d[0:3] + ca.cross(d[3:6], A[i]) for i in range(N_LEGS)]
    theta, _ = leg_heights(displaced if leg_model == "ik" else list(A), geometry)
    C = slider_points(theta, geometry)
    det = determinant(wrench_rows(displaced, C, geometry.l))
    grad = ca.jacobian(det, d).T
    return ca.substitute(grad, d, ca.DM.zeros(6))


def singular_twists(gradient: np.ndarray) -> np.ndarray:
    """Five orthonormal twists (rows, order dr, dphi) along which d det(E) = 0 (Eq. 10).

    They span the null space of the gradient; with the gradient they span R^6.
    """
    g = np.asarray(gradient, dtype=float).reshape(6)
    if not np.all(np.isfinite(g)) or np.linalg.norm(g) == 0:
        raise ValueError(f"det(E) gradient {g.tolist()}: expected a finite, non-zero 6-vector")
    _, _, vt = np.linalg.svd(g[None, :])
    return vt[1:]
