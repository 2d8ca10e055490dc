"""The simulated drive's axis closes its servo in its own period, not in the drive cycle.

A drive with a 2 ms CSP cycle and a 1 ms servo must apply, period by period, the forces a drive
with a 1 ms cycle applies when fed the linear interpolation of the same setpoints; and both
must be the servo law evaluated by hand on a point mass.
"""

from __future__ import annotations

import numpy as np
import pytest

from hexapod.controller.sim import ServoGains
from hexapod.hil.servo import Axis

MASS = 2.0  # kg: one slider and its share of the platform


def _mass_step(x: float, v: float, force: float, dt: float) -> tuple[float, float]:
    """A point mass under a constant force for dt (exact)."""
    a = force / MASS
    return x + v * dt + 0.5 * a * dt * dt, v + a * dt


def _drive(axis: Axis, targets: list[float]) -> list[float]:
    """The axis's forces, one per servo period, on the point mass (one target per drive cycle)."""
    x, v = axis.encoder, 0.0
    axis.start_at_rest()
    forces = []
    for target in targets:
        axis.sample(x)
        axis.latch(target, 0.0)
        f = axis.servo(True, False, None)
        forces.append(f)
        x, v = _mass_step(x, v, f, axis.servo_dt)
        for j in range(2, axis.substeps + 1):
            f = axis.substep(j, x)
            forces.append(f)
            x, v = _mass_step(x, v, f, axis.servo_dt)
    return forces


def test_two_ms_cycle_is_a_one_ms_servo_on_interpolated_setpoints():
    gains = ServoGains(period=1e-3)
    slow = Axis(2e-3, gains, 1e6, 0.1)
    fast = Axis(1e-3, gains, 1e6, 0.1)
    assert (slow.substeps, fast.substeps) == (2, 1) and slow.servo_dt == pytest.approx(1e-3)
    t2 = np.arange(1, 41) * 2e-3
    coarse = (0.1 + 0.01 * np.sin(2 * np.pi * 5 * t2)).tolist()
    fine = []
    prev = 0.1
    for c in coarse:  # the 1 ms drive gets the midpoints too
        fine += [0.5 * (prev + c), c]
        prev = c
    f_slow, f_fast = _drive(slow, coarse), _drive(fast, fine)
    assert len(f_slow) == len(f_fast) == 80
    # the velocity setpoint differs: the 1 ms drive sees each half of the step, the 2 ms drive the
    # whole step over 2 ms, the same slope; so the forces agree to rounding
    np.testing.assert_allclose(f_slow, f_fast, rtol=0, atol=1e-9)


def test_forces_are_the_servo_law_by_hand():
    g = ServoGains(kp=7.0e4, kd=5.3e2, period=1e-3)
    axis = Axis(2e-3, g, 1e6, 0.0)
    targets = [0.001, 0.003, 0.004]
    forces = _drive(axis, targets)
    # by hand: period j of cycle k aims at prev + (target - prev) * j / 2 with the cycle's slope
    x, v, prev, reading = 0.0, 0.0, 0.0, 0.0
    expected = []
    for target in targets:
        slope = (target - prev) / 2e-3
        for j in (1, 2):
            v_enc = (x - reading) / 1e-3
            reading = x
            f = g.kp * (prev + (target - prev) * j / 2 - x) + g.kd * (slope - v_enc)
            expected.append(f)
            x, v = _mass_step(x, v, f, 1e-3)
        prev = target
    np.testing.assert_allclose(forces, expected, rtol=1e-12, atol=1e-9)
