"""Homing on limit switches (CiA 402 methods 17/18) of incremental encoders, and the master's homing
of the six legs together.

The independent truth is the simulated plant's own slider positions (``Plant.theta``, the true
actuator coordinates the switches act on) and the switch positions the test gives the drive model;
the bounds are computed by hand from the homing speeds and the drive cycle.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from hexapod.controller.sim import Plant
from hexapod.hil import HilSettings
from hexapod.hil.exceptions import ConfigurationError
from hexapod.hil.master import homing_timeout
from hexapod.hil.profiles import load_profiles
from hexapod.models import load_machine
from hexapod.models.exceptions import InputError
from tests.test_hil_drives import _setup as drive_setup

FAST, SLOW, ACCEL = 0.25, 0.02, 10.0  # m/s, m/s, m/s^2 of the test profile
SWITCH = 0.005  # m: the negative limit switch's edge of the drive model


def _profiles(tmp_path, method=17, extra="") -> str:
    path = tmp_path / "profiles.toml"
    path.write_text('[[profile]]\nname = "switch-homing"\nvendor_id = 0\nproduct_code = 0x403\nscaling = "factor-group"\n'
                    f'lead = "10 mm"\nencoder = "incremental"\nhoming_method = {method}\n'
                    f'homing_switch_speed = "{FAST * 1e3:g} mm/s"\nhoming_zero_speed = "{SLOW * 1e3:g} mm/s"\n'
                    f'homing_acceleration = "{ACCEL:g} m/s^2"\n{extra}', encoding="utf-8")
    return str(path)


def _setup(settings, plant, *, switches=(SWITCH, None), max_homing_speed=None):
    def cap(sim):
        for d in sim.drives:
            d.max_homing_speed = max_homing_speed

    return drive_setup(settings, plant=plant, incremental=True, switches=switches, prepare=cap)


def test_homing_on_the_negative_limit_switch_establishes_theta0_at_the_switch(tmp_path):
    machine = load_machine()
    plant = Plant(machine)
    start = plant.theta
    assert np.all(start > SWITCH + 0.05)  # the premise: the sliders start well above the switch
    settings = HilSettings(drive_profiles=_profiles(tmp_path), home_positions=(SWITCH,) * 6)
    theta0, master, sim = _setup(settings, plant)
    assert master.homed == {nid: 17 for nid in settings.node_ids}
    truth = plant.theta
    cycle = machine.drive_cycle
    # the edge is passed at the slow speed: a sampled edge is within one cycle of travel at it
    assert np.abs(theta0 - truth).max() <= SLOW * cycle
    # the sliders came to rest just past the edge (leaving the switch upward): the edge is seen
    # within a cycle of travel, the target leads the slider by at most one more (the servo's lag),
    # braking from the slow speed takes SLOW^2 / (2 ACCEL) = 20 um
    assert np.all(truth >= SWITCH) and np.all(truth <= SWITCH + 2 * SLOW * cycle + SLOW ** 2 / (2 * ACCEL))
    # the six legs moved together to the same end: the platform is level and centred, lower than it was
    q = plant.q
    assert np.abs(q[:2]).max() < 1e-4 and np.abs(q[3:]).max() < 1e-3
    assert q[2] < machine.home[2] - 0.05


def test_a_drive_slower_than_its_profile_times_the_homing_out(tmp_path):
    machine = load_machine()
    settings = HilSettings(drive_profiles=_profiles(tmp_path), home_positions=(SWITCH,) * 6)
    profile = load_profiles(settings.drive_profiles)[0]
    stroke = machine.limits.stroke_max - machine.limits.stroke_min
    # by hand: 1.5 (0.3 / 0.25 + 2 * 0.25 / 10 + 0.25^2 / 20 / 0.02 + 2 * 0.02 / 10) + 0.5 = 2.615 s
    assert homing_timeout(profile, stroke) == pytest.approx(1.5 * (1.2 + 0.05 + 0.15625 + 0.004) + 0.5, rel=1e-12)
    plant = Plant(machine)
    started = time.monotonic()
    with pytest.raises(ConfigurationError, match=r"node 1: homing method 17 not attained in 2.6\d* s .*quick-stopped"):
        _setup(settings, plant, max_homing_speed=0.01)  # 0.1 m to the switch at 10 mm/s: 10 s
    assert time.monotonic() - started >= homing_timeout(profile, stroke)
    assert np.all(plant.theta > SWITCH)  # stopped on the way


def test_a_switch_that_is_never_found_is_a_homing_error(tmp_path):
    machine = load_machine()
    plant = Plant(machine)
    settings = HilSettings(drive_profiles=_profiles(tmp_path), home_positions=(SWITCH,) * 6)
    with pytest.raises(ConfigurationError, match=r"node \d: homing method 17: homing error \(statusword 0x[0-9A-F]{4}\)"):
        _setup(settings, plant, switches=(None, None))
    # the search ended at the mechanical travel's end (the stroke's), not beyond it
    assert plant.theta.min() >= machine.limits.stroke_min - 1e-3


def test_homing_that_moves_needs_its_speeds_in_the_profile(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[profile]]\nname = "x"\nvendor_id = 1\nproduct_code = 2\nscaling = "factor-group"\nlead = "10 mm"\n'
                   'encoder = "incremental"\nhoming_method = 17\n', encoding="utf-8")
    with pytest.raises(InputError, match=r"bad.toml: profile\[0\].homing_switch_speed: missing; homing_method = 17"):
        load_profiles(bad)
