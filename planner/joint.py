"""Joint-space planner: time-synchronised, jerk-limited actuator profiles by ruckig.

Point to point, the six actuators move from rest to rest on one ruckig trajectory (all arrive
together, each within its own limits). Through several waypoints the path is cut into
segments (ruckig's free edition has no offline intermediate waypoints) and chained with
consistent via velocities: at a waypoint without dwell, an actuator that keeps its direction
passes with the mean of the two neighbouring segments' average velocities (at most 90 % of its
limit), otherwise at rest. Ruckig ignores position limits, so the stroke is enforced here: a
segment whose position extrema leave the stroke is recomputed with the via velocities at its
ends set to zero (a rest-to-rest jerk-limited move between two positions inside the stroke
stays inside it).

Joint profiles do not follow the Cartesian straight line: the platform pose of every sample
is recovered by forward kinematics (batch Newton from the straight-line pose at the same
progress) and its largest distance from the intended path is reported.
"""

from __future__ import annotations

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from hexapod.models import Model
from hexapod.models.exceptions import ForwardKinematicsError

from .profile import Profile, check_samples
from .trajectory import Waypoints

VIA_FRACTION = 0.9


def _ruckig(lim, p0, v0, p1, v1, min_duration: float | None = None) -> Trajectory:
    inp = InputParameter(6)
    inp.current_position, inp.current_velocity, inp.current_acceleration = list(p0), list(v0), [0.0] * 6
    inp.target_position, inp.target_velocity, inp.target_acceleration = list(p1), list(v1), [0.0] * 6
    inp.max_velocity = [lim.velocity] * 6
    inp.max_acceleration = [lim.acceleration] * 6
    inp.max_jerk = [lim.jerk] * 6
    if min_duration is not None:
        inp.minimum_duration = min_duration
    traj = Trajectory(6)
    result = Ruckig(6).calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise RuntimeError(f"ruckig could not compute the segment: {result}")
    return traj


def batch_fk(model: Model, theta: np.ndarray, guess: np.ndarray, tol: float = 1e-11, max_iter: int = 25) -> np.ndarray:
    """Poses with IK(q) = theta for every row, by Newton's method from ``guess`` (all rows at once)."""
    q = guess.copy()
    for _ in range(max_iter):
        r = model.num.ik(q)["theta"] - theta
        err = np.max(np.abs(r), axis=1)
        if np.all(err < tol):
            return q
        J = model.num.jacobian_theta(q)["J_theta"]
        step = np.linalg.solve(J, r[..., None])[..., 0]
        if not np.all(np.isfinite(step)):
            k = int(np.flatnonzero(~np.all(np.isfinite(step), axis=1))[0])
            raise ForwardKinematicsError(f"forward kinematics failed at sample {k}: the pose left the reachable set")
        q -= step
    k = int(np.argmax(err))
    raise ForwardKinematicsError(f"forward kinematics did not converge at sample {k} (residual {err[k]:.3g} m)")


def joint_profile(model: Model, wp: Waypoints) -> Profile:
    lim = model.machine.limits
    dt = 1.0 / wp.sample_rate
    ik = model.num.ik(wp.poses)
    if not np.all(ik["reach_margin"] > 0):
        k, i = np.argwhere(ik["reach_margin"] <= 0)[0]
        raise ForwardKinematicsError(f"waypoint {k}: leg {i + 1} cannot reach it; a joint-space profile needs reachable waypoints")
    th = ik["theta"]
    K = len(th)
    notes: list[str] = []
    # rest-to-rest durations, then via velocities
    rest = [_ruckig(lim, th[k], np.zeros(6), th[k + 1], np.zeros(6)).duration for k in range(K - 1)]
    via = np.zeros((K, 6))
    for k in range(1, K - 1):
        if wp.dwells[k] > 0:
            continue
        va = (th[k] - th[k - 1]) / max(rest[k - 1], 1e-12)
        vb = (th[k + 1] - th[k]) / max(rest[k], 1e-12)
        same = (np.sign(va) == np.sign(vb)) & (va != 0) & (vb != 0)
        via[k] = np.where(same, np.clip(0.5 * (va + vb), -VIA_FRACTION * lim.velocity, VIA_FRACTION * lim.velocity), 0.0)
    trajs = []
    for k in range(K - 1):
        minimum = wp.durations[k]
        traj = _ruckig(lim, th[k], via[k], th[k + 1], via[k + 1], minimum)
        lo, hi = np.array([e.min for e in traj.position_extrema]), np.array([e.max for e in traj.position_extrema])
        if np.any(lo < lim.stroke_min) or np.any(hi > lim.stroke_max):
            via[k] = via[k + 1] = 0.0
            notes.append(f"segment {k}: via velocities set to zero to keep the stroke")
            traj = _ruckig(lim, th[k], via[k], th[k + 1], via[k + 1], minimum)
        # a whole number of sample periods, so that every waypoint is a sample
        n = max(check_samples(np.ceil(traj.duration / dt - 1e-9), traj.duration, wp.sample_rate), 1)
        if abs(n * dt - traj.duration) > 1e-12:
            traj = _ruckig(lim, th[k], via[k], th[k + 1], via[k + 1], n * dt)
        if minimum is not None and traj.duration > minimum + dt:
            notes.append(f"segment {k}: the given duration {minimum:g} s is too short for the drive limits; it takes {traj.duration:.4g} s")
        trajs.append((traj, n))

    rows: list[tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray]] = [(th[0], np.zeros(6), np.zeros(6), 0, wp.poses[0])]
    segments = []

    total = sum(n for _, n in trajs) + sum(np.ceil(d / dt - 1e-9) for d in wp.dwells) + 1
    check_samples(total, sum(t.duration for t, _ in trajs) + sum(wp.dwells), wp.sample_rate)

    def rest(k: int, theta: np.ndarray, pose: np.ndarray, duration: float) -> int:
        n = int(np.ceil(duration / dt - 1e-9))
        rows.extend((theta, np.zeros(6), np.zeros(6), k, pose) for _ in range(n))
        return n

    rest(0, th[0], wp.poses[0], wp.dwells[0])
    for k, (traj, n) in enumerate(trajs):
        start = (len(rows) - 1) * dt
        q0, q1 = wp.poses[k], wp.poses[k + 1]
        for j in range(1, n + 1):
            p, v, a = traj.at_time(min(j * dt, traj.duration))
            rows.append((np.array(p), np.array(v), np.array(a), k, q0 + (j / n) * (q1 - q0)))
        nd = rest(k, th[k + 1], q1, wp.dwells[k + 1])
        segments.append({"index": k, "start": start, "move_duration": n * dt, "dwell": nd * dt,
                         "end": (len(rows) - 1) * dt})
    theta, dtheta, ddtheta = (np.array([r[c] for r in rows]) for c in range(3))
    seg = [r[3] for r in rows]
    guess = np.array([r[4] for r in rows])
    t = np.arange(len(rows)) * dt
    dddtheta = np.zeros_like(ddtheta)
    dddtheta[1:] = np.diff(ddtheta, axis=0) / dt  # ruckig's jerk averaged over each sample period
    q = batch_fk(model, theta, guess)
    dq = np.gradient(q, dt, axis=0)
    ddq = np.gradient(dq, dt, axis=0)
    dddq = np.gradient(ddq, dt, axis=0)
    profile = Profile(t=t, q=q, dq=dq, ddq=ddq, dddq=dddq, theta=theta, dtheta=dtheta, ddtheta=ddtheta,
                      dddtheta=dddtheta, segment=np.array(seg), planner="joint (ruckig)", segments=segments, notes=notes)
    profile.deviation = path_deviation(model, profile, wp.poses)
    return profile


def path_deviation(model: Model, p: Profile, poses: np.ndarray) -> dict[str, float]:
    """Largest distance of the sampled pose from the straight segment of its waypoints.

    Each sample is projected on its segment in the metric diag(1, 1, 1, L, L, L), L = R_p
    (a rotation counts as the displacement of a platform joint); position error in m, angle
    error as the largest Euler-angle difference in rad at the projected point.
    """
    L = model.machine.design.R_p
    w = np.array([1, 1, 1, L, L, L], dtype=float)
    q0, q1 = poses[p.segment], poses[p.segment + 1]
    d = (q1 - q0) * w
    x = (p.q - q0) * w
    dd = np.sum(d * d, axis=1)
    s = np.clip(np.divide(np.sum(x * d, axis=1), dd, out=np.zeros_like(dd), where=dd > 0), 0.0, 1.0)
    closest = q0 + s[:, None] * (q1 - q0)
    err = p.q - closest
    pos = np.linalg.norm(err[:, :3], axis=1)
    ang = np.max(np.abs(err[:, 3:]), axis=1)
    return {"max_position_error": float(pos.max()), "max_angle_error": float(ang.max()),
            "time_of_max_position_error": float(p.t[int(pos.argmax())])}
