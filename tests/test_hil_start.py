"""Set-up: a start pose that breaks a limit enables no drive, and the CAN log holds what the
master sent in set-up (NMT reset, SDO requests), decoded here with struct per CiA 301."""

from __future__ import annotations

import struct

import can
import numpy as np
import pytest

from hexapod.controller.sim import Plant
from hexapod.hil import HilSettings, run_hil
from hexapod.hil.baseline import PoseLoop
from hexapod.hil.exceptions import ConfigurationError
from hexapod.hil.runner import start_pose_check
from hexapod.models import Model, load_machine


def _sdo_writes(path) -> list[tuple[int, int]]:
    """(node, index) of every SDO download request (client -> server, 0x600 + node) in the log."""
    out = []
    for msg in can.LogReader(str(path)):
        cob, data = msg.arbitration_id, bytes(msg.data)
        if 0x601 <= cob <= 0x67F and not msg.is_rx and data and data[0] >> 5 == 1:  # ccs 1: initiate download
            out.append((cob - 0x600, struct.unpack_from("<H", data, 1)[0]))
    return out


def _run(machine, model, q0, path):
    writer = can.Logger(str(path))
    try:
        return run_hil(machine, lambda th: PoseLoop(model, th, [(0.0, machine.home)]), HilSettings(), duration=0.02,
                       plant=Plant(machine, q0=q0), check_start=start_pose_check(model), can_writer=writer)
    finally:
        writer.stop()


def test_start_pose_past_the_pressure_angle_limit_enables_no_drive(tmp_path):
    machine = load_machine()
    model = Model(machine)
    bad = machine.home + np.array([0, 0, 0, 0, np.radians(30), 0])  # pitch 30 deg: alpha 45.7 deg > 45 deg
    res = model.num.analysis(bad[None])
    assert np.max(np.degrees(res["alpha"])) > 45.0  # the premise, from the model's own analysis
    with pytest.raises(ConfigurationError, match="pressure angle.*no drive enabled"):
        _run(machine, model, bad, tmp_path / "bad.log")
    writes = _sdo_writes(tmp_path / "bad.log")
    assert writes and not [w for w in writes if w[1] == 0x6040]  # configured, never a controlword
    frames = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(tmp_path / "bad.log"))]
    assert (0x000, b"\x82\x00") in frames  # the master's NMT reset communication is in the log


def test_a_good_start_pose_enables_every_drive_by_controlword(tmp_path):
    machine = load_machine()
    model = Model(machine)
    result = _run(machine, model, machine.home, tmp_path / "good.log")
    assert result.stop["normal_end"]
    writes = _sdo_writes(tmp_path / "good.log")
    for node in range(1, 7):
        assert [i for n, i in writes if n == node].count(0x6040) == 3  # shutdown, switch on, enable operation


def _sdo_requests(path) -> dict[int, list[tuple[str, int, int, bytes]]]:
    """Per node: the SDO requests the master sent, in order: (upload/download, index, sub, data)."""
    out: dict[int, list] = {}
    for msg in can.LogReader(str(path)):
        cob, data = msg.arbitration_id, bytes(msg.data)
        if 0x601 <= cob <= 0x67F and not msg.is_rx and data:
            ccs = data[0] >> 5
            if ccs in (1, 2):  # initiate download, initiate upload
                out.setdefault(cob - 0x600, []).append(("down" if ccs == 1 else "up", struct.unpack_from("<H", data, 1)[0],
                                                        data[3], data[4:]))
    return out


def test_set_up_order_of_a_standard_start_up(tmp_path):
    machine = load_machine()
    model = Model(machine)
    _run(machine, model, machine.home, tmp_path / "good.log")
    uploads = {}  # (node, index) -> the value the drive answered (expedited upload response)
    pending: dict[int, tuple[int, int]] = {}
    for msg in can.LogReader(str(tmp_path / "good.log")):
        cob, data = msg.arbitration_id, bytes(msg.data)
        if 0x601 <= cob <= 0x67F and not msg.is_rx and data and data[0] >> 5 == 2:
            pending[cob - 0x600] = struct.unpack_from("<H", data, 1)[0], data[3]
        elif 0x581 <= cob <= 0x5FF and msg.is_rx and data and data[0] >> 5 == 2 and cob - 0x580 in pending:
            uploads[(cob - 0x580, pending.pop(cob - 0x580))] = struct.unpack_from("<i", data, 4)[0]
    for node, reqs in _sdo_requests(tmp_path / "good.log").items():
        order = [(kind, index, sub) for kind, index, sub, _ in reqs]
        assert ("up", 0x1018, 1) in order and ("up", 0x1018, 2) in order  # identity read
        assert order.index(("down", 0x1019, 0)) < order.index(("down", 0x1006, 0))  # 0x1019 before 0x1006
        ip = {sub: data[0] for kind, index, sub, data in reqs if kind == "down" and index == 0x60C2}
        assert ip[1] * 10.0 ** struct.unpack("<b", bytes([ip[2]]))[0] == pytest.approx(machine.drive_cycle)
        # 0x607A = the 0x6064 the drive reported, written before the first controlword
        first_cw = order.index(("down", 0x6040, 0))
        target = [(i, data) for i, (kind, index, sub, data) in enumerate(reqs) if kind == "down" and index == 0x607A]
        assert target and target[0][0] < first_cw
        assert struct.unpack_from("<i", target[0][1])[0] == uploads[(node, (0x6064, 0))]


@pytest.mark.parametrize("deaf, booted", [(1, True), (5, False)])
def test_a_drive_that_boots_late_is_reset_again_alone(deaf, booted):
    from hexapod.hil import Cia402Master, DriveSimulator

    machine = load_machine()
    settings = HilSettings(sdo_timeout=0.1)
    kwargs = settings.bus_kwargs()
    master_bus, drive_bus = can.Bus(**kwargs), can.Bus(**kwargs)
    sim = DriveSimulator(machine, settings, drive_bus, plant=Plant(machine))
    sim.drives[2].ignore_resets = deaf  # node 3 misses the first resets, as a drive still powering up
    sim.start_thread()
    try:
        master = Cia402Master(settings, machine.limits, machine.drive_cycle, master_bus)
        with master.receiving():
            if booted:
                theta0 = master.setup()
                assert master.boot_retries == {3: 1} and np.all(np.isfinite(theta0))
            else:
                with pytest.raises(ConfigurationError, match=r"node 3: no boot-up message .* 3 attempts"):
                    master.setup()
                assert master.boot_retries == {3: 2}
    finally:
        sim.stop_thread()
        master_bus.shutdown()
        drive_bus.shutdown()


@pytest.mark.parametrize("enable_time, enabled", [(0.030, True), (2.0, False)])
def test_a_drive_that_takes_its_time_to_enable(enable_time, enabled):
    from hexapod.hil import Cia402Master, DriveSimulator
    from hexapod.hil.master import ENABLE_TIMEOUT
    from hexapod.hil.protocol import DriveState

    machine = load_machine()
    settings = HilSettings()
    kwargs = settings.bus_kwargs()
    master_bus, drive_bus = can.Bus(**kwargs), can.Bus(**kwargs)
    sim = DriveSimulator(machine, settings, drive_bus, plant=Plant(machine))
    sim.drives[1].enable_time = enable_time  # node 2's power stage
    sim.start_thread()
    try:
        master = Cia402Master(settings, machine.limits, machine.drive_cycle, master_bus)
        with master.receiving():
            if enabled:
                master.setup()  # returns only with every drive enabled: it waited for node 2
                assert all(d.sm.state == DriveState.OPERATION_ENABLED for d in sim.drives)
            else:
                assert enable_time > ENABLE_TIMEOUT
                with pytest.raises(ConfigurationError, match=r"node 2: controlword 0x000F left the drive in SWITCHED_ON"):
                    master.setup()
    finally:
        sim.stop_thread()
        master_bus.shutdown()
        drive_bus.shutdown()
