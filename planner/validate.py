"""Validation of a profile against every limit, sample by sample.

Platform side (through the model at every sample's pose): reach, stroke, sigma * det(E) >=
eps_star, alpha_i <= alpha_KP, e_z >= e_z_min. Actuator side: |dtheta| <= v_max,
|ddtheta| <= a_max, |dddtheta| <= j_max.

Each contiguous run of samples that breaks one limit on one leg is one violation: ``time`` and
``sample`` of its first sample, ``value`` the worst value in the run (at ``worst_time``),
``until`` the time of its last sample. The first violation is the earliest. A value counts as
a violation when it passes its limit by more than a relative 1e-9 (ruckig drives the actuators
exactly at their limits; rounding must not turn that into a violation).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hexapod.models import Model

from .profile import Profile

RTOL = 1e-9


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of the runs of True in a 1-D mask."""
    if not mask.any():
        return []
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def validate(model: Model, p: Profile) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """(violations sorted by time, maxima of every limited quantity beside its limit)."""
    lim = model.machine.limits
    res = model.num.analysis(p.q)
    sdet = model.sigma * res["det_E"]
    checks: list[tuple[str, np.ndarray, float, str, bool]] = [
        # quantity, values (N, 6) or (N,), limit, sense, per-leg
        ("reach", res["reach_margin"], 0.0, "min", True),
    ]
    reach_ok = np.all(res["reach_margin"] > 0, axis=1)
    with np.errstate(invalid="ignore"):
        theta = np.where(reach_ok[:, None], res["theta"], np.nan)
        checks += [
            ("stroke", theta, lim.stroke_min, "min", True),
            ("stroke", theta, lim.stroke_max, "max", True),
            ("sigma_det_E", np.where(reach_ok, sdet, np.nan), lim.eps_star, "min", False),
            ("alpha", np.where(reach_ok[:, None], res["alpha"], np.nan), lim.alpha_kp, "max", True),
            ("e_z", np.where(reach_ok[:, None], res["e_z"], np.nan), lim.e_z_min, "min", True),
            ("velocity", np.abs(p.dtheta), lim.velocity, "max", True),
            ("acceleration", np.abs(p.ddtheta), lim.acceleration, "max", True),
            ("jerk", np.abs(p.dddtheta), lim.jerk, "max", True),
        ]
    violations = []
    for quantity, values, limit, sense, per_leg in checks:
        cols = values.T if per_leg else values[None, :]
        for leg, col in enumerate(cols):
            tol = RTOL * abs(limit)
            with np.errstate(invalid="ignore"):
                bad = col < limit - tol if sense == "min" else col > limit + tol
                if quantity == "reach":
                    bad = col <= limit
            for a, b in _runs(bad):
                run = col[a:b]
                w = a + int(np.nanargmin(run) if sense == "min" else np.nanargmax(run))
                violations.append({
                    "time": float(p.t[a]), "sample": int(a), "segment": int(p.segment[a]),
                    "leg": leg + 1 if per_leg else None, "quantity": quantity,
                    "value": float(col[w]), "limit": float(limit),
                    "worst_time": float(p.t[w]), "until": float(p.t[b - 1]),
                })
    violations.sort(key=lambda v: (v["sample"], v["quantity"], v["leg"] or 0))
    maxima = _maxima(p, res, sdet, reach_ok, lim)
    return violations, maxima


def _extreme(values: np.ndarray, t: np.ndarray, sense: str, limit: float) -> dict[str, Any]:
    v = np.asarray(values, dtype=float)
    with np.errstate(invalid="ignore"):
        if np.all(np.isnan(v)):
            return {"value": None, "limit": limit, "time": None, "leg": None}
        flat = np.nanargmax(v) if sense == "max" else np.nanargmin(v)
    idx = np.unravel_index(flat, v.shape)
    return {"value": float(v[idx]), "limit": limit, "time": float(t[idx[0]]),
            "leg": int(idx[1]) + 1 if v.ndim == 2 else None}


def _maxima(p: Profile, res, sdet, reach_ok, lim) -> dict[str, Any]:
    t = p.t
    with np.errstate(invalid="ignore"):
        theta = np.where(reach_ok[:, None], res["theta"], np.nan)
        return {
            "velocity": _extreme(np.abs(p.dtheta), t, "max", lim.velocity),
            "acceleration": _extreme(np.abs(p.ddtheta), t, "max", lim.acceleration),
            "jerk": _extreme(np.abs(p.dddtheta), t, "max", lim.jerk),
            "stroke_min": _extreme(theta, t, "min", lim.stroke_min),
            "stroke_max": _extreme(theta, t, "max", lim.stroke_max),
            "sigma_det_E": _extreme(np.where(reach_ok, sdet, np.nan), t, "min", lim.eps_star),
            "alpha": _extreme(np.where(reach_ok[:, None], res["alpha"], np.nan), t, "max", lim.alpha_kp),
            "e_z": _extreme(np.where(reach_ok[:, None], res["e_z"], np.nan), t, "min", lim.e_z_min),
            "reach_margin": _extreme(res["reach_margin"], t, "min", 0.0),
        }
