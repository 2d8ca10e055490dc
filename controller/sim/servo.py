"""The CSP position servo of the six simulated drives.

:class:`DriveServo` is what a drive in cyclic synchronous position mode does with the setpoint
stream: a position/velocity servo on the encoder reading plus the force feed-forward (CiA 402
torque offset), saturated at the force limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from hexapod.models import Limits
from hexapod.models.exceptions import InputError

__all__ = ["DriveServo", "ServoGains", "finite_vector"]


def finite_vector(name: str, v, n: int = 6) -> np.ndarray:
    """v as a float array of n finite values; InputError names the first bad one."""
    a = np.asarray(v, dtype=float)
    if a.shape != (n,):
        raise InputError(f"{name}: expected {n} values, got shape {a.shape}")
    # one sum: a NaN or an infinity makes it non-finite (so may an overflow: then every element is looked at)
    if not math.isfinite(float(a.sum())) and not np.all(np.isfinite(a)):
        i = int(np.flatnonzero(~np.isfinite(a))[0])
        raise InputError(f"{name}[{i}] = {a[i]}: not finite")
    return a


class ServoSetpoint(Protocol):
    """Position and velocity setpoints (a ``Setpoint`` or the loop's ``Command``)."""

    theta: np.ndarray
    dtheta: np.ndarray


@dataclass(frozen=True)
class ServoGains:
    """Per-drive position/velocity servo: Q = Q_ff + kp (theta_sp - theta) + kd (dtheta_sp - dtheta)."""

    kp: float = 7.0e4
    """N/m (about 30 Hz on the reference machine's ~2 kg per actuator)."""
    kd: float = 5.3e2
    """N s/m (damping ratio about 0.7)."""
    period: float = 1e-3
    """The drive's own position-loop period, s. A drive closes its servo faster than it receives
    setpoints (the CSP interpolation period, the machine's drive cycle): each drive cycle is split
    into whole periods, the setpoint interpolated linearly across it. A period longer than the
    drive cycle is the drive cycle."""

    def __post_init__(self) -> None:
        for name in ("kp", "kd"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"servo {name} = {v!r}: expected a finite value >= 0")
        if not (np.isfinite(self.period) and self.period > 0):
            raise InputError(f"servo period = {self.period!r} s: expected a finite value > 0 s")

    def substeps(self, cycle: float) -> int:
        """Servo periods per drive cycle (at least one)."""
        return max(1, int(round(cycle / self.period)))


class DriveServo:
    """Six CSP drives: servo on the encoder reading, force feed-forward, saturation.

    :meth:`step` is one servo period; a drive cycle is :attr:`substeps` of them (the caller
    interpolates the setpoint: :class:`~hexapod.controller.sim.link.DirectLink`)."""

    def __init__(self, limits: Limits, cycle: float, gains: ServoGains | None = None):
        self.limits = limits
        self.gains = ServoGains() if gains is None else gains
        self.substeps = self.gains.substeps(cycle)
        """Servo periods per drive cycle (:attr:`ServoGains.period`)."""
        self.cycle = float(cycle) / self.substeps
        """The servo's own period, s."""
        self._last: np.ndarray | None = None
        self.saturations = 0

    def step(self, setpoint: ServoSetpoint, theta_measured: np.ndarray, feed_forward: np.ndarray | None = None) -> np.ndarray:
        """The force command of this servo period (always finite, within +-limits.force)."""
        theta = finite_vector("theta measured", theta_measured)
        dtheta = np.zeros(6) if self._last is None else (theta - self._last) / self.cycle
        self._last = theta
        ff = np.zeros(6) if feed_forward is None else finite_vector("feed forward", feed_forward)
        g = self.gains
        Q = ff + g.kp * (setpoint.theta - theta) + g.kd * (setpoint.dtheta - dtheta)
        limit = self.limits.force
        if np.any(np.abs(Q) > limit):
            self.saturations += 1
        return np.clip(Q, -limit, limit)
