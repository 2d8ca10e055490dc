"""ruckig's online setpoint stream at the drive cycle.

docs/conventions.md §7: the NMPC gives actuator setpoints (theta, dtheta) for the next interval;
between NMPC updates, :class:`SetpointGenerator` turns them into a jerk-limited stream at the
drive cycle (ruckig online, one ``update`` per cycle); the drives' servo
(:class:`hexapod.controller.sim.DriveServo` in simulation) follows it.

Ruckig ignores position limits, so targets are clipped into the stroke before ruckig sees
them; from rest-to-rest moves between positions inside the stroke it stays inside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig

from hexapod.models import Limits
from hexapod.models.exceptions import InputError

from .sim.servo import finite_vector as _vector


@dataclass(frozen=True)
class Setpoint:
    """One drive-cycle setpoint of the six actuators."""

    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray
    finished: bool
    """The target has been reached."""


class SetpointGenerator:
    """Jerk-limited setpoints at the drive cycle toward the latest target (ruckig online)."""

    def __init__(self, limits: Limits, cycle: float, theta0: np.ndarray):
        if not (np.isfinite(cycle) and cycle > 0):
            raise InputError(f"cycle = {cycle!r} s: expected > 0 s")
        self.limits = limits
        self.cycle = float(cycle)
        self._otg = Ruckig(6, self.cycle)
        self._inp = InputParameter(6)
        self._out = OutputParameter(6)
        self._inp.max_velocity = [limits.velocity] * 6
        self._inp.max_acceleration = [limits.acceleration] * 6
        self._inp.max_jerk = [limits.jerk] * 6
        self.clipped = 0
        """Number of targets that had to be clipped into the stroke."""
        self.reset(theta0)

    def reset(self, theta: np.ndarray) -> None:
        """Start at rest at ``theta`` (with that as the target)."""
        theta = _vector("theta0", theta)
        self._inp.current_position = list(theta)
        self._inp.current_velocity = [0.0] * 6
        self._inp.current_acceleration = [0.0] * 6
        self._inp.target_position = list(theta)
        self._inp.target_velocity = [0.0] * 6
        self._inp.target_acceleration = [0.0] * 6

    def set_target(self, theta: np.ndarray, dtheta: np.ndarray | None = None,
                   minimum_duration: float | None = None) -> None:
        """The next target state; positions are clipped into the stroke, speeds into the limit.

        ``minimum_duration`` (s): arrive no earlier than that from now (ruckig's time
        synchronisation), so a target one NMPC interval ahead is reached when it is due.
        """
        theta = _vector("target theta", theta)
        dtheta = np.zeros(6) if dtheta is None else _vector("target dtheta", dtheta)
        lim = self.limits
        clipped = np.clip(theta, lim.stroke_min, lim.stroke_max)
        outside = clipped != theta
        if outside.any():
            self.clipped += 1
            dtheta = np.where(outside, 0.0, dtheta)
        self._inp.target_position = clipped.tolist()
        self._inp.target_velocity = np.clip(dtheta, -lim.velocity, lim.velocity).tolist()
        self._inp.minimum_duration = minimum_duration

    def stop(self) -> None:
        """Controlled stop: come to rest as fast as the jerk limit allows, where that leads."""
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.minimum_duration = None
        self._inp.target_velocity = [0.0] * 6
        self._inp.target_acceleration = [0.0] * 6

    def step(self) -> Setpoint:
        """One drive cycle of the stream."""
        result = self._otg.update(self._inp, self._out)
        if result not in (Result.Working, Result.Finished):
            raise RuntimeError(f"ruckig online update failed: {result}")
        # ruckig may round a position at the stroke end one ulp outside it
        theta = np.clip(np.array(self._out.new_position), self.limits.stroke_min, self.limits.stroke_max)
        sp = Setpoint(theta, np.array(self._out.new_velocity),
                      np.array(self._out.new_acceleration), result == Result.Finished)
        self._out.pass_to_input(self._inp)
        return sp
