"""The direct link: the six drives' servo, the plant and the encoders in this process.

>>> link = DirectLink(plant, DriveServo(machine.limits, machine.drive_cycle, scenario.servo), Q0)

Per cycle: ``read`` takes the encoder reading (quantised, noisy) and the plant's pose;
``write(cmd)`` runs each drive's position loop over the cycle in the servo's own periods
(:attr:`ServoGains.period`): the setpoint and velocity setpoint interpolated linearly from the
last cycle's to this one's, the force feed-forward held, the encoder read each period, the force
saturated, the plant integrated over each period. The loop logs the mean servo force of the
cycle.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..runtime import Reading
from .plant import Plant
from .servo import DriveServo, ServoSetpoint

__all__ = ["DirectLink"]


class FeedForward(ServoSetpoint, Protocol):
    """A setpoint with its force feed-forward (the loop's ``Command``)."""

    Q_ff: np.ndarray


class _Interpolated:
    __slots__ = ("theta", "dtheta")

    def __init__(self, theta: np.ndarray, dtheta: np.ndarray):
        self.theta, self.dtheta = theta, dtheta


class DirectLink:
    """Servo, plant and encoders in process (see the module docstring)."""

    def __init__(self, plant: Plant, servo: DriveServo, Q_applied: np.ndarray):
        self.plant = plant
        self.servo = servo
        self.Q_applied = Q_applied
        """The forces the plant applied over the last cycle (before the first: ``Q_applied``)."""
        self._theta = np.zeros(6)
        self._q: np.ndarray | None = None
        self._saturated = 0
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        """The last cycle's setpoint (theta, dtheta): where this cycle's interpolation starts."""

    def start(self) -> None:
        pass

    def read(self, k: int, t: float) -> Reading:
        theta = self.plant.measure()
        self._theta = theta
        self._q = self.plant.q
        return Reading(theta, self.Q_applied, theta)

    def write(self, cmd: FeedForward) -> np.ndarray:
        n, servo = self.servo.substeps, self.servo
        end = (np.asarray(cmd.theta, dtype=float), np.asarray(cmd.dtheta, dtype=float))
        start = end if self._previous is None else self._previous
        self._previous = end
        before = servo.saturations
        Q_sum, applied, theta = np.zeros(6), np.zeros(6), self._theta
        for j in range(1, n + 1):
            f = j / n
            sp = cmd if n == 1 else _Interpolated(start[0] + f * (end[0] - start[0]), start[1] + f * (end[1] - start[1]))
            Q = servo.step(sp, theta, cmd.Q_ff)
            Q_sum += Q
            applied += self.plant.step(Q, servo.cycle).Q_applied
            if j < n:
                theta = self.plant.measure()
        self.Q_applied = applied / n
        self._saturated += servo.saturations > before
        return Q_sum / n

    def pose(self) -> np.ndarray | None:
        return self._q

    def finish(self) -> None:
        pass

    @property
    def saturations(self) -> int:
        """Drive cycles in which a drive's servo force was clipped at the force limit (the servo
        clips before the plant sees the force, so the plant's own count stays 0)."""
        return int(self._saturated)
