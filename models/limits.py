"""The limits of a pose, in one table that every command checks poses against.

Each :class:`Check` takes its values from the model's analysis dict (``model.num.analysis``:
theta, reach_margin, det_E, alpha, e_z; one pose or a batch) and compares them with one of the
machine's limits. Values that cannot be computed are NaN and never break a limit: theta of a leg
that cannot reach; sigma * det(E), alpha and e_z of a pose where any leg cannot reach.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .machine import Limits


@dataclass(frozen=True)
class Check:
    """``value(res, sigma)`` kept >= ``limits.<limit>`` (sense "min", strictly above if ``strict``)
    or <= it (sense "max"); limit None is 0. ``message`` words a violation (format fields leg,
    value, limit, lim = the Limits, value_deg, limit_deg)."""

    key: str  # unique name (a key of a plan report's maxima)
    quantity: str  # the name in a violation
    per_leg: bool  # values (..., 6), else one per pose
    value: Callable[[dict[str, np.ndarray], float], np.ndarray]
    limit: str | None
    sense: str
    message: str = ""
    strict: bool = False

    def bound(self, limits: Limits) -> float:
        return 0.0 if self.limit is None else getattr(limits, self.limit)

    def broken(self, values: np.ndarray, limits: Limits, rtol: float = 0.0) -> np.ndarray:
        """Where the values break the limit by more than rtol * |limit| (NaN never breaks)."""
        limit = self.bound(limits)
        with np.errstate(invalid="ignore"):
            if self.strict:
                return values <= limit
            tol = rtol * abs(limit)
            return values < limit - tol if self.sense == "min" else values > limit + tol

    def excess(self, values: np.ndarray, limits: Limits) -> np.ndarray:
        """By how much the values pass the limit (> 0: broken)."""
        return self.bound(limits) - values if self.sense == "min" else values - self.bound(limits)


def _where_reachable(key: str) -> Callable[[dict[str, np.ndarray], float], np.ndarray]:
    def value(res: dict[str, np.ndarray], sigma: float) -> np.ndarray:
        ok, v = np.all(res["reach_margin"] > 0, axis=-1), sigma * res[key] if key == "det_E" else res[key]
        return np.where(ok if v.ndim == ok.ndim else ok[..., None], v, np.nan)
    return value


_STROKE = "leg {leg} at theta = {value:.6g} m, outside the stroke [{lim.stroke_min:g}, {lim.stroke_max:g}] m"
POSE_CHECKS: tuple[Check, ...] = (
    Check("reach_margin", "reach", True, lambda r, s: r["reach_margin"], None, "min",
          "leg {leg} cannot reach (l^2 - g^2 = {value:.6g} m^2, expected > 0)", strict=True),
    *(Check(f"stroke_{b}", "stroke", True, lambda r, s: np.where(r["reach_margin"] > 0, r["theta"], np.nan),
            f"stroke_{b}", b, _STROKE) for b in ("min", "max")),
    Check("sigma_det_E", "sigma_det_E", False, _where_reachable("det_E"), "eps_star", "min",
          "sigma*det(E) = {value:.4g} m³ < eps_star = {limit:g} m³"),
    Check("alpha", "alpha", True, _where_reachable("alpha"), "alpha_kp", "max",
          "leg {leg} pressure angle alpha = {value_deg:.3f} deg > alpha_KP = {limit_deg:.3f} deg"),
    Check("e_z", "e_z", True, _where_reachable("e_z"), "e_z_min", "min", "leg {leg} e_z = {value:.4g} < e_z_min = {limit:g}"),
)
"""Every limit of a pose (reach and stroke first: they need only theta and reach_margin)."""
BY_KEY = {c.key: c for c in POSE_CHECKS}
QUANTITIES = tuple(dict.fromkeys(c.quantity for c in POSE_CHECKS))
"""The limited quantities of a pose, in report order: reach, stroke, sigma_det_E, alpha, e_z."""


def pose_violations(res: dict[str, np.ndarray], limits: Limits, sigma: float = 1.0,
                    checks: tuple[Check, ...] = POSE_CHECKS) -> list[list[dict[str, Any]]]:
    """Per pose of the batch ``res``, its violations {quantity, leg (1..6 or None), value, limit}
    in :data:`QUANTITIES` order, then by leg."""
    out: list[list[dict[str, Any]]] = [[] for _ in res["reach_margin"]]
    for c in checks:
        values = c.value(res, sigma)
        bad = c.broken(values, limits)
        for k, leg in np.argwhere(bad if c.per_leg else bad[:, None]):
            out[k].append({"quantity": c.quantity, "leg": int(leg) + 1 if c.per_leg else None,
                           "value": float(values[k, leg] if c.per_leg else values[k]), "limit": c.bound(limits)})
    for v in out:
        v.sort(key=lambda d: (QUANTITIES.index(d["quantity"]), d["leg"] or 0))
    return out


def describe(violation: dict[str, Any], limits: Limits) -> str:
    """A violation in words, e.g. "leg 2 cannot reach (l^2 - g^2 = -0.01 m^2, expected > 0)"."""
    value, limit = violation["value"], violation["limit"]
    return next(c for c in POSE_CHECKS if c.quantity == violation["quantity"]).message.format(
        leg=violation["leg"], value=value, limit=limit, lim=limits, value_deg=math.degrees(value), limit_deg=math.degrees(limit))


def first_broken(res: dict[str, np.ndarray], limits: Limits, sigma: float = 1.0) -> np.ndarray:
    """Per pose, 1 + the index in :data:`QUANTITIES` of the first broken quantity (0: none)."""
    code = np.zeros(np.shape(res["det_E"]), dtype=np.int8)
    for c in reversed(POSE_CHECKS):
        bad = c.broken(c.value(res, sigma), limits)
        code[np.any(bad, axis=-1) if c.per_leg else bad] = QUANTITIES.index(c.quantity) + 1
    return code
