"""Profiles: platform and actuator motion sampled at the sample rate, and the Cartesian planner.

Cartesian planner (the path is followed exactly): every segment is the straight line
q(s) = q_k + s (q_{k+1} - q_k) in pose coordinates with the rest-to-rest minimum-jerk timing
law s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, tau = t / T. The k-th time derivative of theta
along it scales exactly as T^-k, so the shortest T meeting the velocity, acceleration and jerk
limits follows from one evaluation at T = 1:

    T = max(V1 / v_max, sqrt(A1 / a_max), cbrt(J1 / j_max))

(V1, A1, J1 the maxima at T = 1 on a dense grid, with a 0.2 % margin). A given duration is
kept as it is (and validated). Every segment and dwell is rounded up to a whole number of
sample periods, so each waypoint is a sample.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hexapod.models import Model
from hexapod.models.exceptions import InputError

from .trajectory import TimedSamples, Waypoints

SAFETY = 1.002
DENSE = 2001
MAX_SAMPLES = 2_000_000
"""Most samples of one profile (33 min at 1 kHz; about 1 GB of arrays with the validation)."""


def check_samples(n: float, duration: float, sample_rate: float) -> int:
    """``n`` samples as an int, or :class:`InputError` naming the duration and the bound before
    anything of that size is allocated."""
    if not n <= MAX_SAMPLES:  # also NaN
        raise InputError(f"the profile would take {duration:.6g} s at {sample_rate:g} Hz ({n:.4g} samples): expected at most "
                         f"{MAX_SAMPLES} samples ({MAX_SAMPLES / sample_rate:g} s at this rate); shorten the durations "
                         "and dwells or lower the sample rate")
    return int(n)


@dataclass(eq=False)
class Profile:
    """A motion sampled at a constant rate: the platform pose and the actuators."""

    t: np.ndarray
    q: np.ndarray
    """(N, 6) platform pose, SI: the pose the actuator profile produces."""
    dq: np.ndarray
    ddq: np.ndarray
    dddq: np.ndarray
    theta: np.ndarray
    """(N, 6) actuator positions, m."""
    dtheta: np.ndarray
    ddtheta: np.ndarray
    dddtheta: np.ndarray
    segment: np.ndarray
    """(N,) index of the waypoint segment of each sample (a dwell belongs to the segment it ends)."""
    planner: str
    segments: list[dict[str, Any]] = field(default_factory=list)
    deviation: dict[str, float] | None = None
    """Joint planner: the platform's largest distance from the intended straight path."""
    notes: list[str] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """s, ds/dtau, d2s/dtau2, d3s/dtau3 of 10 tau^3 - 15 tau^4 + 6 tau^5."""
    t2, t3 = tau * tau, tau**3
    return (
        10 * t3 - 15 * t3 * tau + 6 * t3 * t2,
        30 * t2 - 60 * t3 + 30 * t2 * t2,
        60 * tau - 180 * t2 + 120 * t3,
        60 - 360 * tau + 360 * t2,
    )


def shortest_duration(model: Model, q0: np.ndarray, q1: np.ndarray) -> float:
    """Shortest T of the minimum-jerk straight segment q0 -> q1 within the actuator limits."""
    delta = q1 - q0
    if not np.any(delta):
        return 0.0
    s, ds, dds, ddds = min_jerk(np.linspace(0.0, 1.0, DENSE))
    r = model.num.actuator_rates(q0 + s[:, None] * delta, ds[:, None] * delta, dds[:, None] * delta, ddds[:, None] * delta)
    lim = model.machine.limits
    with np.errstate(invalid="ignore"):
        v1, a1, j1 = (float(np.max(np.abs(r[k]))) for k in ("dtheta", "ddtheta", "dddtheta"))
    if not all(np.isfinite((v1, a1, j1))):
        return float("nan")  # a leg cannot reach somewhere along the segment (NaN): validation reports it
    return SAFETY * max(v1 / lim.velocity, np.sqrt(a1 / lim.acceleration), np.cbrt(j1 / lim.jerk))


def _whole_periods(duration: float, dt: float) -> int:
    n = np.ceil(duration / dt - 1e-9)
    return check_samples(n, duration, 1.0 / dt)


def cartesian_profile(model: Model, wp: Waypoints) -> Profile:
    dt = 1.0 / wp.sample_rate
    K = len(wp.poses)
    pieces = []  # (kind, k, n_samples, T)
    segments = []
    start = _whole_periods(wp.dwells[0], dt)
    if start:
        pieces.append(("dwell", 0, start, start * dt, wp.poses[0]))
    for k in range(K - 1):
        q0, q1 = wp.poses[k], wp.poses[k + 1]
        T = wp.durations[k] if wp.durations[k] is not None else shortest_duration(model, q0, q1)
        if not np.isfinite(T):
            T = 1.0  # unreachable somewhere: keep a nominal timing, validation names the leg
        n = max(_whole_periods(T, dt), 1) if np.any(q1 != q0) else 0
        if wp.durations[k] is not None:
            n = max(check_samples(np.rint(wp.durations[k] / dt), wp.durations[k], wp.sample_rate), 1)
        seg_start = sum(p[2] for p in pieces) * dt
        pieces.append(("move", k, n, n * dt, (q0, q1)))
        nd = _whole_periods(wp.dwells[k + 1], dt)
        if nd:
            pieces.append(("dwell", k, nd, nd * dt, q1))
        segments.append({"index": k, "start": seg_start, "move_duration": n * dt, "dwell": nd * dt,
                         "end": seg_start + (n + nd) * dt})
    n_total = check_samples(sum(p[2] for p in pieces) + 1, sum(p[3] for p in pieces), wp.sample_rate)
    q = np.empty((n_total, 6))
    dq, ddq, dddq = (np.zeros((n_total, 6)) for _ in range(3))
    seg = np.zeros(n_total, dtype=int)
    i = 0
    q[0] = wp.poses[0]
    for kind, k, n, T, data in pieces:
        idx = np.arange(i + 1, i + n + 1)
        if kind == "dwell":
            q[idx] = data
        else:
            q0, q1 = data
            delta = q1 - q0
            tau = (idx - i) / n
            s, ds, dds, ddds = min_jerk(tau)
            q[idx] = q0 + s[:, None] * delta
            dq[idx] = (ds / T)[:, None] * delta
            ddq[idx] = (dds / T**2)[:, None] * delta
            dddq[idx] = (ddds / T**3)[:, None] * delta
        seg[idx] = k
        i += n
    t = np.arange(n_total) * dt
    return _with_actuators(model, t, q, dq, ddq, dddq, seg, "cartesian", segments)


def timed_profile(model: Model, samples: TimedSamples, sample_rate: float) -> Profile:
    """A given timed platform path, resampled at the sample rate by a quintic spline (C4)."""
    from scipy.interpolate import make_interp_spline

    dt = 1.0 / sample_rate
    k = min(5, len(samples.t) - 1)
    spline = make_interp_spline(samples.t, samples.poses, k=k)
    n = check_samples(np.rint(samples.t[-1] / dt), float(samples.t[-1]), sample_rate)
    t = np.arange(n + 1) * dt
    t[-1] = min(t[-1], samples.t[-1])
    derivs = [spline(t, nu=d) if d <= k else np.zeros((len(t), 6)) for d in range(4)]
    seg = np.clip(np.searchsorted(samples.t, t, side="right") - 1, 0, len(samples.t) - 2)
    segments = [{"index": 0, "start": 0.0, "move_duration": float(t[-1]), "dwell": 0.0, "end": float(t[-1])}]
    return _with_actuators(model, t, *derivs, seg, "timed samples", segments)


def _with_actuators(model, t, q, dq, ddq, dddq, seg, planner, segments) -> Profile:
    r = model.num.actuator_rates(q, dq, ddq, dddq)
    return Profile(t=t, q=q, dq=dq, ddq=ddq, dddq=dddq, theta=r["theta"], dtheta=r["dtheta"],
                   ddtheta=r["ddtheta"], dddtheta=r["dddtheta"], segment=seg, planner=planner, segments=segments)
