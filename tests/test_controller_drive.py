"""The innermost loop: ruckig online setpoints and the CSP servo closing the loop on the plant."""

from __future__ import annotations

import numpy as np
import pytest

from hexapod.controller.sim import DriveServo, Plant
from hexapod.controller.setpoints import SetpointGenerator
from hexapod.models import Model, load_machine
from hexapod.models.exceptions import InputError
from tests import reference_numpy as rn
from tests.conftest import REF


@pytest.fixture(scope="module")
def machine():
    return load_machine()


def test_setpoints_are_jerk_limited_and_reach_the_target(machine):
    lim = machine.limits
    theta0 = rn.ik(machine.home, REF.a, REF.b, REF.l)[0]
    target = rn.ik(machine.home + [0.02, -0.01, 0.02, np.radians(3), 0, 0], REF.a, REF.b, REF.l)[0]
    gen = SetpointGenerator(lim, machine.drive_cycle, theta0)
    gen.set_target(target)
    sps = [gen.step() for _ in range(600)]
    th = np.array([s.theta for s in sps])
    v = np.array([s.dtheta for s in sps])
    a = np.array([s.ddtheta for s in sps])
    dt = machine.drive_cycle
    assert sps[-1].finished
    np.testing.assert_allclose(th[-1], target, atol=1e-12)
    assert np.max(np.abs(v)) <= lim.velocity * (1 + 1e-9)
    assert np.max(np.abs(a)) <= lim.acceleration * (1 + 1e-9)
    # finite differences of the stream itself: no step beyond the jerk limit
    assert np.max(np.abs(np.diff(a, axis=0)) / dt) <= lim.jerk * (1 + 1e-6)
    assert np.max(np.abs(np.diff(th, axis=0)) / dt) <= lim.velocity * (1 + 1e-6)


def test_targets_outside_the_stroke_are_clipped(machine):
    lim = machine.limits
    theta0 = np.full(6, 0.1106)
    gen = SetpointGenerator(lim, machine.drive_cycle, theta0)
    gen.set_target(np.array([0.5, 0.1, 0.1, 0.1, 0.1, -0.2]))
    assert gen.clipped == 1
    th = np.array([gen.step().theta for _ in range(1500)])
    assert th.max() <= lim.stroke_max and th.min() >= lim.stroke_min
    np.testing.assert_allclose(th[-1], [0.30, 0.1, 0.1, 0.1, 0.1, 0.0], atol=1e-12)


def test_stop_comes_to_rest_within_the_jerk_limit(machine):
    lim = machine.limits
    gen = SetpointGenerator(lim, machine.drive_cycle, np.full(6, 0.05))
    gen.set_target(np.full(6, 0.25))
    for _ in range(150):
        gen.step()
    gen.stop()
    sps = [gen.step() for _ in range(300)]
    a = np.array([s.ddtheta for s in sps])
    assert np.max(np.abs(np.array(sps[-1].dtheta))) < 1e-12
    assert np.max(np.abs(np.diff(a, axis=0)) / machine.drive_cycle) <= lim.jerk * (1 + 1e-6)
    assert max(s.theta.max() for s in sps) <= lim.stroke_max


@pytest.mark.parametrize("period", [1e-3, 5e-4])
def test_servo_closes_the_loop_on_the_plant(machine, period):
    """Setpoints -> CSP servo with gravity feed-forward -> plant, through the direct link (the
    servo in its own periods, the setpoint interpolated across the drive cycle): follows within
    1 mm of the setpoint at the end of each cycle, settles on the goal (numpy IK)."""
    from hexapod.controller.sim.link import DirectLink
    from hexapod.controller.sim.servo import ServoGains

    model = Model(machine)
    plant = Plant(machine)
    q_goal = machine.home + np.array([0.02, -0.01, 0.02, np.radians(3), 0, 0])
    target = rn.ik(q_goal, REF.a, REF.b, REF.l)[0]
    gen = SetpointGenerator(machine.limits, machine.drive_cycle, plant.measure())
    servo = DriveServo(machine.limits, machine.drive_cycle, ServoGains(period=period))
    assert servo.substeps == round(machine.drive_cycle / period)
    link = DirectLink(plant, servo, np.zeros(6))
    gen.set_target(target)
    errors = []
    for k in range(int(round(0.8 / machine.drive_cycle))):
        link.read(k, k * machine.drive_cycle)
        sp = gen.step()
        cmd = type("Cmd", (), {"theta": sp.theta, "dtheta": sp.dtheta,
                               "Q_ff": model.num.gravity_compensation(plant.q)["Q"]})()
        Q = link.write(cmd)
        assert np.all(np.isfinite(Q)) and np.all(np.abs(Q) <= machine.limits.force)
        errors.append(np.max(np.abs(plant.theta - sp.theta)))
    assert max(errors) < 1e-3
    assert servo.saturations == 0
    np.testing.assert_allclose(plant.q, q_goal, atol=2e-5)


def test_bad_input(machine):
    with pytest.raises(InputError, match="cycle"):
        SetpointGenerator(machine.limits, 0.0, np.zeros(6))
    gen = SetpointGenerator(machine.limits, 0.001, np.full(6, 0.1))
    with pytest.raises(InputError, match=r"target theta\[2\] = nan"):
        gen.set_target(np.array([0.1, 0.1, np.nan, 0.1, 0.1, 0.1]))
    with pytest.raises(InputError, match="expected 6 values"):
        gen.set_target(np.zeros(5))


def test_direct_link_counts_the_cycles_a_servo_force_was_clipped(machine):
    """A feed-forward past the force bound is clipped by the servo: each such drive cycle counts
    once, whatever the servo periods per cycle; a feed-forward inside the bound counts none."""
    from hexapod.controller.sim.link import DirectLink
    from hexapod.controller.sim.servo import ServoGains

    plant = Plant(machine)
    servo = DriveServo(machine.limits, machine.drive_cycle, ServoGains(period=machine.drive_cycle / 2))
    link = DirectLink(plant, servo, np.zeros(6))
    theta = plant.measure()
    F = machine.limits.force

    def cycle(ff):
        link.read(0, 0.0)
        cmd = type("Cmd", (), {"theta": theta, "dtheta": np.zeros(6), "Q_ff": ff})()
        return link.write(cmd)

    assert np.all(np.abs(cycle(np.full(6, 16.0))) <= F) and link.saturations == 0
    for _ in range(3):
        assert np.max(np.abs(cycle(np.full(6, 2.5 * F)))) <= F
    assert link.saturations == 3
