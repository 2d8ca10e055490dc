"""Validation of a profile against every limit, sample by sample.

Platform side (:data:`~hexapod.models.limits.POSE_CHECKS` at every sample's pose): reach, stroke,
sigma * det(E) >= eps_star, alpha_i <= alpha_KP, e_z >= e_z_min. Actuator side: |dtheta| <= v_max,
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
from hexapod.models.limits import POSE_CHECKS, Check

from .profile import Profile

RTOL = 1e-9


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of the runs of True in a 1-D mask."""
    if not mask.any():
        return []
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


ACTUATOR_CHECKS = tuple(Check(name, name, True, lambda r, s, d=d: np.abs(r[d]), name, "max")
                        for name, d in (("velocity", "dtheta"), ("acceleration", "ddtheta"), ("jerk", "dddtheta")))
"""|dtheta| <= v_max, |ddtheta| <= a_max, |dddtheta| <= j_max, on the profile's rates."""


def validate(model: Model, p: Profile) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """(violations sorted by time, maxima of every limited quantity beside its limit)."""
    lim = model.machine.limits
    res = {**model.num.analysis(p.q), "dtheta": p.dtheta, "ddtheta": p.ddtheta, "dddtheta": p.dddtheta}
    checks = POSE_CHECKS + ACTUATOR_CHECKS
    values = {c.key: c.value(res, model.sigma) for c in checks}
    violations = []
    for c in checks:
        cols = values[c.key].T if c.per_leg else values[c.key][None, :]
        bads = c.broken(cols, lim, RTOL)
        for leg, (col, bad) in enumerate(zip(cols, bads)):
            for a, b in _runs(bad):
                run = col[a:b]
                w = a + int(np.nanargmin(run) if c.sense == "min" else np.nanargmax(run))
                violations.append({
                    "time": float(p.t[a]), "sample": int(a), "segment": int(p.segment[a]),
                    "leg": leg + 1 if c.per_leg else None, "quantity": c.quantity,
                    "value": float(col[w]), "limit": float(c.bound(lim)),
                    "worst_time": float(p.t[w]), "until": float(p.t[b - 1]),
                })
    violations.sort(key=lambda v: (v["sample"], v["quantity"], v["leg"] or 0))
    order = ACTUATOR_CHECKS + POSE_CHECKS[1:] + POSE_CHECKS[:1]
    maxima = {c.key: _extreme(values[c.key], p.t, c.sense, c.bound(lim)) for c in order}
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
