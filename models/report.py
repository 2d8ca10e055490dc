"""Pose analysis reports: every limit of the machine checked at a batch of poses.

:func:`analyze_poses` evaluates the compiled analysis function once on the whole batch and
returns one plain dict per pose (the JSON object of ``hexapod analyze``). Keys, fixed:

=================  =================================================================
``pose``           (x, y, z, roll, pitch, yaw), SI (m, rad)
``reachable``      every leg can reach (l_i^2 - g_i^2 > 0)
``theta``          slider positions (m); ``None`` for a leg that cannot reach
``reach_margin``   l_i^2 - g_i^2 (m^2)
``within_stroke``  every theta_i inside [stroke min, stroke max] (False if unreachable)
``E``              6x6 wrench matrix (Eq. 5), ``None`` if unreachable
``det_E``          det(E) (m^3)
``sigma_det_E``    sigma * det(E), sigma = sign(det E) at the home pose
``alpha``          pressure angles (rad, Eq. 20)
``e_z``            vertical components of the link directions
``singular``       sigma * det(E) < eps_star
``violations``     list of {quantity, leg, value, limit}; leg is 1..6 or None
``det_gradient``   d det(E)/d(dr, dphi), sliders following IK, when |det(E)| < eps_star
``singular_twists`` five twists (rows) orthogonal to the gradient, when |det(E)| < eps_star
=================  =================================================================

``violations`` are those of :func:`hexapod.models.limits.pose_violations` (stroke: limit = the
bound crossed; alpha in rad). Where a value cannot be computed (unreachable pose) it is ``None``,
and ``det_gradient`` / ``singular_twists`` are ``None`` when |det(E)| >= eps_star.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .limits import pose_violations
from .model import Model
from .singularity import singular_twists


def _list(x: np.ndarray) -> list[Any]:
    return [float(v) for v in np.asarray(x).ravel()]


def analyze_poses(model: Model, poses: np.ndarray) -> list[dict[str, Any]]:
    """One report dict per pose of ``poses`` (shape (N, 6), SI)."""
    Q = np.atleast_2d(np.asarray(poses, dtype=float))
    lim = model.machine.limits
    sigma = model.sigma
    res = model.num.analysis(Q)
    E_all = model.num.wrench(Q)["E"]
    reports = []
    for k, violations in enumerate(pose_violations(res, lim, sigma)):
        margin = res["reach_margin"][k]
        reach = margin > 0
        reachable = bool(np.all(reach))
        report: dict[str, Any] = {
            "pose": _list(Q[k]),
            "reachable": reachable,
            "theta": [float(t) if ok else None for t, ok in zip(res["theta"][k], reach)],
            "reach_margin": _list(margin),
            "within_stroke": reachable and not any(v["quantity"] == "stroke" for v in violations),
            **dict.fromkeys(("E", "det_E", "sigma_det_E", "alpha", "e_z", "singular")),  # None if unreachable
            "violations": violations,
            "det_gradient": None,
            "singular_twists": None,
        }
        if reachable:
            det = float(res["det_E"][k])
            report.update(
                E=[_list(row) for row in E_all[k]],
                det_E=det,
                sigma_det_E=sigma * det,
                alpha=_list(res["alpha"][k]),
                e_z=_list(res["e_z"][k]),
                singular=any(v["quantity"] == "sigma_det_E" for v in violations),
            )
            if abs(det) < lim.eps_star:
                grad = model.numeric("det_gradient_ik")(Q[k])["grad"]
                report["det_gradient"] = _list(grad)
                if np.linalg.norm(grad) > 0:
                    report["singular_twists"] = [_list(t) for t in singular_twists(grad)]
        reports.append(report)
    return reports
