"""The direct link: the six drives' servo, the plant and the encoders in this process.

>>> link = DirectLink(plant, DriveServo(machine.limits, machine.drive_cycle, scenario.servo), Q0)

Per cycle: ``read`` takes the encoder reading (quantised, noisy) and the plant's pose;
``write(cmd)`` closes each drive's position loop on that reading (setpoint, velocity setpoint,
force feed-forward; saturated) and integrates the plant over the cycle with those forces. The
loop logs the servo's force command.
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


class DirectLink:
    """Servo, plant and encoders in process (see the module docstring)."""

    def __init__(self, plant: Plant, servo: DriveServo, Q_applied: np.ndarray):
        self.plant = plant
        self.servo = servo
        self.Q_applied = Q_applied
        """The forces the plant applied over the last cycle (before the first: ``Q_applied``)."""
        self._theta = np.zeros(6)
        self._q: np.ndarray | None = None

    def start(self) -> None:
        pass

    def read(self, k: int, t: float) -> Reading:
        theta = self.plant.measure()
        self._theta = theta
        self._q = self.plant.q
        return Reading(theta, self.Q_applied, theta)

    def write(self, cmd: FeedForward) -> np.ndarray:
        Q = self.servo.step(cmd, self._theta, cmd.Q_ff)
        self.Q_applied = self.plant.step(Q).Q_applied
        return Q

    def pose(self) -> np.ndarray | None:
        return self._q

    def finish(self) -> None:
        pass

    @property
    def saturations(self) -> int:
        """Plant steps in which a drive force saturated."""
        return int(self.plant.saturation_steps)
