"""Real time: the simulated drives keep their own clock when the master's SYNC is late, and come
back in step with the master's cycles when it catches up (the plant moves in wall-clock time,
one step per drive cycle, never a second step for a late SYNC).

Checked against the master's own count of its cycles (the SYNC counter it sends) and the wall
clock of this test, which paces the master's cycles itself: a long drive cycle (50 ms) keeps the
thread timing far from the thresholds on a loaded machine."""

from __future__ import annotations

import dataclasses
import time

import can
import numpy as np

from hexapod.controller.sim import Plant
from hexapod.hil import Cia402Master, DriveSimulator, HilSettings
from hexapod.hil.protocol import Controlword
from hexapod.models import load_machine

CYCLE = 0.05
STALL_AFTER = 5
"""The master's cycle after which it stalls for 2.6 cycles (its next SYNCs come late)."""


def test_drives_run_on_their_own_clock_through_a_late_master_and_fall_back_in_step():
    machine = dataclasses.replace(load_machine(), drive_cycle=CYCLE)
    settings = HilSettings(sdo_timeout=0.5)
    kwargs = settings.bus_kwargs()
    master_bus, drive_bus = can.Bus(**kwargs), can.Bus(**kwargs)
    sim = DriveSimulator(machine, settings, drive_bus, plant=Plant(machine))
    sim.start_thread()
    ahead, fresh, cycles = [], [], 16
    try:
        master = Cia402Master(settings, machine.limits, CYCLE, master_bus)
        with master.receiving():
            theta0 = master.setup()
        sim.stop_thread()
        master.start()
        sim.start_thread(ticking=True)
        hold = theta0.tolist()
        origin = time.perf_counter() + CYCLE
        for k in range(cycles):
            # cycle k is due at origin + k * CYCLE (late cycles start at once: the master catches up)
            due = origin + (STALL_AFTER + 2.6 if k == STALL_AFTER + 1 else k) * CYCLE
            while time.perf_counter() < due:
                time.sleep(0.001)
            master.begin_cycle(k, k % settings.sync_overflow + 1)
            master.collect(deadline=time.perf_counter() + 0.5 * CYCLE)
            fresh.append(all(master.fresh()[0]))
            ahead.append(sim.k - k)
            master.send_setpoints(int(Controlword.ENABLE_OPERATION), hold, [0.0] * 6)
        sim.stop_thread()
    finally:
        sim.stop_thread()
        master_bus.shutdown()
        drive_bus.shutdown()
    # before the stall: one drive cycle per SYNC, in step
    assert ahead[:STALL_AFTER + 1] == [0] * (STALL_AFTER + 1), ahead
    # the stall: the drives ran the cycles the master was late for on their own clock
    assert max(ahead[STALL_AFTER + 1:STALL_AFTER + 3]) >= 1, ahead
    assert sim.syncs_passed >= 1
    # once the master has caught up, in step again, and every drive's feedback fresh
    tail = STALL_AFTER + 4
    assert ahead[tail:] == [0] * (cycles - tail), ahead
    assert all(fresh[tail:]), fresh
    # the plant took one step per drive cycle of wall-clock time: its history is the drives'
    # cycles, each one cycle apart
    t = np.array(sim.history["t"])
    np.testing.assert_allclose(np.diff(t), CYCLE, rtol=0, atol=1e-12)
    assert len(t) == sim.k + 1
