"""Planning: a profile by the chosen planner, validated against every limit, and its report."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hexapod.models import Model
from hexapod.models.exceptions import InputError
from hexapod.models.limits import POSE_CHECKS, pose_violations

from .joint import joint_profile
from .profile import Profile, _with_actuators, cartesian_profile, timed_profile
from .trajectory import PLANNERS, TimedSamples, Waypoints
from .validate import validate


REACH_CHECKS = POSE_CHECKS[:3]
"""Reach and the two stroke bounds: what makes a pose one the machine cannot take at all."""


def unreachable_poses(model: Model, poses: np.ndarray) -> list[dict[str, Any]]:
    """The poses (waypoints, or timed samples) of ``poses`` (K, 6) that a leg cannot reach or
    that put an actuator outside its stroke: ``{"waypoint": k, "pose": q, "violations": [...]}``
    (violations as :func:`~hexapod.models.limits.pose_violations`). A value that cannot be
    computed (a pose too far away for floating point) counts as not reached."""
    with np.errstate(all="ignore"):
        res = model.num.ik(np.asarray(poses, dtype=float))
    res = {k: np.asarray(v, dtype=float) for k, v in res.items()}
    lost = ~np.isfinite(res["reach_margin"]) | ((res["reach_margin"] > 0) & ~np.isfinite(res["theta"]))
    res["reach_margin"] = np.where(lost, -np.inf, res["reach_margin"])
    out = []
    for k, found in enumerate(pose_violations(res, model.machine.limits, model.sigma, REACH_CHECKS)):
        if found:
            out.append({"waypoint": k, "pose": np.asarray(poses[k], dtype=float), "violations": found})
    return out


@dataclass(eq=False)
class Plan:
    profile: Profile | None
    """None when a waypoint is unreachable (:attr:`unreachable`): nothing was profiled."""
    violations: list[dict[str, Any]]
    maxima: dict[str, Any]
    unreachable: list[dict[str, Any]] = field(default_factory=list)
    """The waypoints (or samples) no profile can reach (:func:`unreachable_poses`)."""
    planner: str = ""

    @property
    def ok(self) -> bool:
        return not self.violations and not self.unreachable

    def report(self, model: Model, sample_rate: float) -> dict[str, Any]:
        p = self.profile
        return {
            "ok": self.ok,
            "planner": p.planner if p is not None else self.planner,
            "machine": model.machine.name,
            "duration": p.duration if p is not None else None,
            "sample_rate": sample_rate,
            "samples": int(len(p.t)) if p is not None else 0,
            "first_violation": self.violations[0] if self.violations else None,
            "violations": self.violations,
            "unreachable": self.unreachable,
            "maxima": self.maxima,
            "path_deviation": p.deviation if p is not None else None,
            "segments": p.segments if p is not None else [],
            "notes": p.notes if p is not None else ["not profiled: a waypoint cannot be reached (unreachable)"],
        }


def plan_waypoints(model: Model, wp: Waypoints, planner: str = "cartesian") -> Plan:
    if planner not in PLANNERS:
        raise InputError(f"planner = {planner!r}: expected one of {', '.join(PLANNERS)}")
    unreachable = unreachable_poses(model, wp.poses)
    if unreachable:
        return Plan(None, [], {}, unreachable, planner)
    if planner == "cartesian":
        profile = cartesian_profile(model, wp)
    elif planner == "joint":
        profile = joint_profile(model, wp)
    else:
        profile = optimal_profile(model, wp)
    violations, maxima = validate(model, profile)
    return Plan(profile, violations, maxima)


def plan_samples(model: Model, samples: TimedSamples, sample_rate: float) -> Plan:
    unreachable = unreachable_poses(model, samples.poses)
    if unreachable:
        return Plan(None, [], {}, unreachable, "timed samples")
    profile = timed_profile(model, samples, sample_rate)
    violations, maxima = validate(model, profile)
    return Plan(profile, violations, maxima)


def optimal_profile(model: Model, wp: Waypoints) -> Profile:
    """Minimum-time, jerk-limited platform trajectory by the OCP of :mod:`.optimal` (IPOPT)."""
    from .optimal import optimal_trajectory

    try:
        res = optimal_trajectory(model, wp.poses, wp.sample_rate)
    except ValueError as err:
        # a waypoint outside the limits: no trajectory can help; report it on the straight path
        profile = cartesian_profile(model, wp)
        profile.notes.append(f"optimal planner not run: {err}")
        return profile
    profile = _with_actuators(model, res.t, res.q, res.dq, res.ddq, res.dddq, np.asarray(res.segment, dtype=int),
                              "optimal (CasADi + IPOPT)", [])
    start = 0.0
    for k, d in enumerate(res.durations):
        profile.segments.append({"index": k, "start": start, "move_duration": d, "dwell": 0.0, "end": start + d})
        start += d
    profile.notes.append(f"IPOPT: {res.message}, {res.iterations} iterations")
    if any(d is not None for d in wp.durations) or any(wp.dwells):
        profile.notes.append("the optimal planner minimises time: waypoint durations and dwells are not used")
    if not res.success:
        profile.notes.append("IPOPT did not converge: the profile is its last iterate, validated as it is")
    return profile


def virtual_move(model: Model, current: np.ndarray, target: np.ndarray, planner: str = "cartesian", sample_rate: float = 1000.0) -> Plan:
    """Can the machine go from ``current`` to ``target`` (SI poses), and along which profile?"""
    wp = Waypoints(model.machine, sample_rate, np.array([current, target], dtype=float), (None,), (0.0, 0.0))
    return plan_waypoints(model, wp, planner)
