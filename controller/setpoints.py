"""ruckig's online setpoint stream at the drive cycle.

docs/conventions.md §7: the NMPC gives actuator setpoints (theta, dtheta, ddtheta) for the next interval;
between NMPC updates, :class:`SetpointGenerator` turns them into a jerk-limited stream at the
drive cycle (ruckig online, one ``update`` per cycle); the drives' servo
(:class:`hexapod.controller.sim.DriveServo` in simulation) follows it.

Two kinds of target. An untimed one (``set_target(theta)``: a rest-to-rest move, the HIL's pose
loop) is ruckig's online, time-synchronised profile of the six actuators. A timed one
(``minimum_duration``: the NMPC's target state, due at the end of its interval) is one profile per
actuator, computed once and sampled each cycle, so that each actuator arrives when it is due:
synchronising six profiles whose targets carry velocities and accelerations often finds no
common duration near the due one (an actuator's blocked interval) and stretches all six to ten
times it (docs/controller.md, "Tracking at speed"). An actuator that cannot arrive exactly when
due takes its time-optimal profile (counted in :attr:`SetpointGenerator.off_time` when it is more
than a drive cycle off) and, having arrived, carries on at its target velocity and acceleration.
A timed target may come with a *restart* state (the NMPC's plan at the present moment): an
actuator that cannot arrive when due from where the stream is starts its profile from a state
moved toward that one, by the least of :data:`RESTART_FRACTIONS` that lets it arrive when due
(counted in :attr:`SetpointGenerator.restarted`). After a push on the platform the plan
starts at the pushed pose, the stream at the setpoints the servo holds; the plan's target is
often out of the stream's jerk-limited reach, and an actuator arriving late makes the stream
leave the plan, each plan then correcting harder (docs/controller.md, "Disturbances"). The
restart brings the stream back to the plan, at the cost of one step in that actuator's setpoint,
at most the servo's following error (the largest in :attr:`SetpointGenerator.largest_restart_step`).
Moving only as far as needed keeps an error of the estimate out of the setpoints: with one drive's
feedback two cycles late, full restarts fed the lag into the stream and the loop diverged.

Ruckig ignores position limits, so targets are clipped into the stroke (less an optional margin
at each end) before ruckig sees them, and so is the stream; from rest-to-rest moves between
positions inside the stroke it stays inside.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError, Trajectory

from hexapod.models import Limits
from hexapod.models.exceptions import InputError

from .sim.servo import finite_vector as _vector


RESTART_FRACTIONS = (0.125, 0.25, 0.5, 1.0)
"""How far an actuator that cannot reach its timed target from the stream's state is moved toward
the restart state, tried in this order: the least that lets it arrive when due (module docstring)."""


@dataclass(frozen=True)
class Setpoint:
    """One drive-cycle setpoint of the six actuators."""

    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray
    finished: bool
    """The target has been reached."""


STOP_ACCELERATION = 0.75
"""The controlled stop's deceleration, a fraction of the acceleration limit: the drives' servo
overshoots a jerk-limited ramp's acceleration (by 18 % at full speed on the reference machine),
and the mechanism, not only the setpoints, must stay inside the limit."""
STOP_JERK = 0.5
"""The controlled stop's jerk, a fraction of the jerk limit: the servo's overshoot of the ramp's
acceleration grows with the jerk of its corners."""


class SetpointGenerator:
    """Jerk-limited setpoints at the drive cycle toward the latest target (module docstring)."""

    def __init__(self, limits: Limits, cycle: float, theta0: np.ndarray, margin: float = 0.0):
        if not (np.isfinite(cycle) and cycle > 0):
            raise InputError(f"cycle = {cycle!r} s: expected > 0 s")
        if not (math.isfinite(margin) and 0.0 <= margin < 0.5 * (limits.stroke_max - limits.stroke_min)):
            raise InputError(f"margin = {margin!r} m: expected >= 0 m and less than half the stroke")
        self.limits = limits
        self.cycle = float(cycle)
        self.lo, self.hi = limits.stroke_min + margin, limits.stroke_max - margin
        """The setpoints stay inside [lo, hi]: the stroke less ``margin`` at each end (room for the
        servo's overshoot)."""
        self._otg = Ruckig(6, self.cycle)
        self._inp = InputParameter(6)
        self._out = OutputParameter(6)
        self._one = Ruckig(1)
        self._one_inp = InputParameter(1)
        for inp, n in ((self._inp, 6), (self._one_inp, 1)):
            inp.max_velocity = [limits.velocity] * n
            inp.max_acceleration = [limits.acceleration] * n
            inp.max_jerk = [limits.jerk] * n
        self._timed: list[Trajectory] | None = None
        """A timed target's profile of each actuator (None: the online generator runs)."""
        self._elapsed = 0.0
        self._ends = np.zeros((3, 6))
        """(theta, dtheta, ddtheta) of the timed target: where each actuator carries on from."""
        self.clipped = 0
        """Number of targets that had to be clipped into the stroke."""
        self.refused = 0
        """Actuator target states ruckig refused with their acceleration (taken without it)."""
        self.off_time = 0
        self.restarted = 0
        """Actuator profiles of timed targets started from the given restart state (module docstring)."""
        self.largest_restart_step = 0.0
        """Largest step, m, that a restart made in an actuator's setpoint."""
        """Actuator targets of timed targets reached more than a drive cycle before or after they
        were due (no profile ended when due; the time-optimal one was taken)."""
        self.reset(theta0)

    def reset(self, theta: np.ndarray) -> None:
        """Start at rest at ``theta`` (with that as the target)."""
        theta = _vector("theta0", theta)
        self._timed = None
        self._inp.current_position = list(theta)
        self._inp.current_velocity = [0.0] * 6
        self._inp.current_acceleration = [0.0] * 6
        self._inp.target_position = list(theta)
        self._inp.target_velocity = [0.0] * 6
        self._inp.target_acceleration = [0.0] * 6

    def set_target(self, theta: np.ndarray, dtheta: np.ndarray | None = None, ddtheta: np.ndarray | None = None,
                   minimum_duration: float | None = None,
                   restart: Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray] | None] | None = None) -> None:
        """The next target state; positions are clipped into the stroke, speeds and accelerations
        into their limits, and an acceleration that would carry the speed past its limit after
        the target (under the jerk limit) is reduced to one that does not.

        ``minimum_duration`` (s): a timed target, due that long from now (module docstring);
        None: an untimed one, reached as fast as the limits allow, all actuators together.
        ``restart``: with a timed target, a function giving (theta, dtheta, ddtheta) or None, where
        an actuator that cannot arrive when due from the stream's state starts instead (module
        docstring); called only when an actuator needs it.
        """
        theta = _vector("target theta", theta)
        dtheta = np.zeros(6) if dtheta is None else _vector("target dtheta", dtheta)
        ddtheta = np.zeros(6) if ddtheta is None else _vector("target ddtheta", ddtheta)
        lim = self.limits
        clipped = np.clip(theta, self.lo, self.hi)
        outside = clipped != theta
        if outside.any():
            self.clipped += 1
            dtheta = np.where(outside, 0.0, dtheta)
            ddtheta = np.where(outside, 0.0, ddtheta)
        dtheta = np.clip(dtheta, -lim.velocity, lim.velocity)
        ddtheta = np.clip(ddtheta, -lim.acceleration, lim.acceleration)
        # brought to zero under the jerk limit, an acceleration a adds a^2 / (2 j) to the speed
        room = np.sqrt(2.0 * lim.jerk * np.maximum(lim.velocity - np.abs(dtheta), 0.0)) * (1.0 - 1e-6)
        toward = np.sign(ddtheta) == np.sign(dtheta)
        ddtheta = np.where(toward, np.clip(ddtheta, -room, room), ddtheta)
        inp = self._inp
        inp.control_interface = ControlInterface.Position
        inp.target_position = clipped.tolist()
        inp.target_velocity = dtheta.tolist()
        inp.target_acceleration = ddtheta.tolist()
        inp.minimum_duration = None
        if minimum_duration is None:
            self._timed = None
            return
        if not (math.isfinite(minimum_duration) and minimum_duration > 0):
            raise InputError(f"minimum_duration = {minimum_duration!r} s: expected > 0 s")
        p, v, a = inp.current_position, inp.current_velocity, inp.current_acceleration
        self._timed = []
        state = None
        for i in range(6):
            traj = self._profile(p[i], v[i], a[i], clipped[i], dtheta[i], ddtheta[i], minimum_duration,
                                 count=restart is None)
            if restart is not None and abs(traj.duration - minimum_duration) > self.cycle and state is None:
                state = restart()
                if state is None:
                    restart = None
            if restart is not None and abs(traj.duration - minimum_duration) > self.cycle:
                p1 = min(max(float(state[0][i]), self.lo), self.hi)
                v1 = min(max(float(state[1][i]), -lim.velocity), lim.velocity)
                a1 = min(max(float(state[2][i]), -lim.acceleration), lim.acceleration)
                for f in RESTART_FRACTIONS:
                    p0, v0, a0 = p[i] + f * (p1 - p[i]), v[i] + f * (v1 - v[i]), a[i] + f * (a1 - a[i])
                    traj = self._profile(p0, v0, a0, clipped[i], dtheta[i], ddtheta[i], minimum_duration,
                                         count=f == RESTART_FRACTIONS[-1])
                    if abs(traj.duration - minimum_duration) <= self.cycle:
                        break
                self.restarted += 1
                self.largest_restart_step = max(self.largest_restart_step, abs(p0 - p[i]))
            self._timed.append(traj)
        self._ends = np.array([clipped, dtheta, [t.at_time(t.duration)[2][0] for t in self._timed]])
        self._elapsed = 0.0

    def _profile(self, p: float, v: float, a: float, p_t: float, v_t: float, a_t: float, due: float,
                 count: bool = True) -> Trajectory:
        """One actuator's profile to (p_t, v_t, a_t) ending at ``due`` from now, or its time-optimal
        one when no profile ends then (counted in ``off_time`` when ``count``)."""
        inp = self._one_inp
        inp.current_position, inp.current_velocity, inp.current_acceleration = [p], [v], [a]
        inp.target_position, inp.target_velocity, inp.target_acceleration = [p_t], [v_t], [a_t]
        inp.minimum_duration = due
        traj = Trajectory(1)
        try:
            self._one.calculate(inp, traj)
        except RuckigError:   # a target state whose speed leaves the limit after it
            self.refused += 1
            inp.target_acceleration = [0.0]
            self._one.calculate(inp, traj)
        if traj.duration > due * (1.0 + 1e-9):
            inp.minimum_duration = None
            self._one.calculate(inp, traj)
            if count and abs(traj.duration - due) > self.cycle:
                self.off_time += 1
        return traj

    def stop(self) -> None:
        """Controlled stop: come to rest as fast as the jerk limit and :data:`STOP_ACCELERATION`
        of the acceleration limit allow, where that leads."""
        self._timed = None
        self._inp.max_acceleration = [STOP_ACCELERATION * self.limits.acceleration] * 6
        self._inp.max_jerk = [STOP_JERK * self.limits.jerk] * 6
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.minimum_duration = None
        self._inp.target_velocity = [0.0] * 6
        self._inp.target_acceleration = [0.0] * 6

    def step(self) -> Setpoint:
        """One drive cycle of the stream."""
        if self._timed is not None:
            return self._timed_step()
        result = self._otg.update(self._inp, self._out)
        if result not in (Result.Working, Result.Finished):
            raise RuntimeError(f"ruckig online update failed: {result}")
        # ruckig may round a position at the stroke end one ulp outside it
        theta = np.clip(np.array(self._out.new_position), self.lo, self.hi)
        sp = Setpoint(theta, np.array(self._out.new_velocity),
                      np.array(self._out.new_acceleration), result == Result.Finished)
        self._out.pass_to_input(self._inp)
        return sp

    def _timed_step(self) -> Setpoint:
        self._elapsed += self.cycle
        t = self._elapsed
        state = np.empty((3, 6))
        finished = True
        for i, traj in enumerate(self._timed):
            d = traj.duration
            if t <= d:
                p, v, a = traj.at_time(t)
                state[:, i] = p[0], v[0], a[0]
                finished = False
            else:   # arrived: carry on at the target's velocity and acceleration
                tau = t - d
                p_t, v_t, a_t = self._ends[:, i]
                state[:, i] = p_t + tau * (v_t + 0.5 * tau * a_t), v_t + tau * a_t, a_t
        lim = self.limits
        # at a stroke end the stream stops there: no velocity or acceleration carrying it on
        at_end = ((state[0] >= self.hi) & (state[1] > 0)) | ((state[0] <= self.lo) & (state[1] < 0))
        state[0] = np.clip(state[0], self.lo, self.hi)
        state[1] = np.clip(np.where(at_end, 0.0, state[1]), -lim.velocity, lim.velocity)
        state[2] = np.where(at_end, 0.0, state[2])
        inp = self._inp
        inp.current_position, inp.current_velocity, inp.current_acceleration = (r.tolist() for r in state)
        return Setpoint(state[0], state[1], state[2], finished)
