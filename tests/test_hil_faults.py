"""The line faults as a python-can bus wrapper (FaultyBus), over the virtual bus, against the
fault specs' documented meaning: which frames a drive hears or sends, and the seeded draws of
``loss`` re-derived with numpy in the documented order (per frame, then per drive in node order)."""

from __future__ import annotations

import itertools

import can
import numpy as np
import pytest

from hexapod.hil import parse_fault
from hexapod.hil.faultbus import FaultInjector, FaultyBus

NODES = (1, 2, 3, 4, 5, 6)
DT = 1e-3
_channels = itertools.count()


@pytest.fixture
def line():
    """(master handle, drives' raw handle) on a private virtual channel."""
    channel = f"test-faultbus-{next(_channels)}"
    master, drives = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    yield master, drives
    master.shutdown()
    drives.shutdown()


def _faulty(drives, specs, k, seed=0):
    inj = FaultInjector([parse_fault(s) for s in specs], DT, seed)
    return FaultyBus(drives, inj, NODES, 127, lambda: k[0]), inj


def _all(bus):
    out = []
    msg = bus.recv(0.0)
    while msg is not None:
        out.append(msg)
        msg = bus.recv(0.0)
    return out


def test_loss_draws_per_frame_then_per_drive_in_node_order(line):
    master, drives = line
    k = [5]
    bus, inj = _faulty(drives, ["loss:rate=0.5"], k, seed=7)
    rng = np.random.default_rng(7)
    expected = []
    for cycle in range(5, 25):
        k[0] = cycle
        master.send(can.Message(arbitration_id=0x080, data=[cycle], is_extended_id=False))   # SYNC: one draw per drive
        master.send(can.Message(arbitration_id=0x203, data=bytes(8), is_extended_id=False))  # RPDO of node 3: one draw
        deaf = frozenset(n for n in NODES if rng.random() < 0.5)
        rpdo_lost = rng.random() < 0.5
        got = bus.recv(0.0)
        assert got.arbitration_id == 0x080 and bus.lost_by == deaf
        expected.append((deaf, rpdo_lost))
        rest = _all(bus)
        assert [m.arbitration_id for m in rest] == ([] if rpdo_lost else [0x203])
    lost_to = sum(len(d) for d, _ in expected) + sum(r for _, r in expected)
    assert sum(inj.summary()["dropped_to_drive"].values()) == lost_to


def test_set_up_is_never_faulted_and_a_burst_takes_everything(line):
    master, drives = line
    k = [-1]
    bus, inj = _faulty(drives, ["burst:at=0.010,cycles=3"], k)
    for cycle, lost in ((-1, False), (9, False), (10, True), (12, True), (13, False)):
        k[0] = cycle
        master.send(can.Message(arbitration_id=0x080, data=[1], is_extended_id=False))
        master.send(can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=False))
        master.send(can.Message(arbitration_id=0x000, data=[0x01, 2], is_extended_id=False))  # NMT start, node 2 only
        master.send(can.Message(arbitration_id=0x000, data=[0x80, 0], is_extended_id=False))  # NMT to all
        got = _all(bus)
        assert [m.arbitration_id for m in got] == ([0x080, 0x000] if lost else [0x080, 0x201, 0x000, 0x000])
        assert bus.lost_by == (frozenset(NODES) if lost else frozenset())  # the last one: NMT to all
        bus.send(can.Message(arbitration_id=0x182, data=bytes(7), is_extended_id=False))
        assert len(_all(master)) == (0 if lost else 1)
    assert bus.sent[2] == 3 and inj.summary()["dropped_from_drive"] == {2: 2}


def test_delay_holds_tpdos_until_the_end_of_their_cycle_and_heartbeat_silence(line):
    master, drives = line
    k = [100]
    bus, inj = _faulty(drives, ["delay:cycles=2,node=3,at=0.1", "heartbeat:node=3,at=0.1"], k)
    bus.send(can.Message(arbitration_id=0x183, data=[1] * 7, is_extended_id=False))   # TPDO1 of node 3: held
    bus.send(can.Message(arbitration_id=0x283, data=[2] * 7, is_extended_id=False))   # TPDO2 of node 3: held
    bus.send(can.Message(arbitration_id=0x184, data=[3] * 7, is_extended_id=False))   # node 4: through
    bus.send(can.Message(arbitration_id=0x083, data=[4] * 8, is_extended_id=False))   # EMCY of node 3: not delayed
    bus.send(can.Message(arbitration_id=0x703, data=[5], is_extended_id=False))       # heartbeat of node 3: silent
    bus.send(can.Message(arbitration_id=0x702, data=[5], is_extended_id=False))       # node 2's: through
    bus.end_cycle(100)
    assert [m.arbitration_id for m in _all(master)] == [0x184, 0x083, 0x702]
    bus.end_cycle(101)
    assert _all(master) == []
    bus.end_cycle(102)
    assert [(m.arbitration_id, m.data[0]) for m in _all(master)] == [(0x183, 1), (0x283, 2)]
    assert bus.sent == {1: 0, 2: 1, 3: 3, 4: 1, 5: 0, 6: 0}
    assert inj.summary()["delayed"] == {3: 2}


def test_a_fault_after_the_end_of_the_run_is_refused(tmp_path, capsys):
    """exit 2, one line naming the fault, its time and the run's end; nothing written."""
    from hexapod.cli.main import main

    out = tmp_path / "hil"
    assert main(["hil", "figure8", "--duration", "0.2", "--fault", "drive-fault:node=2,at=0.2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "drive-fault:node=2,at=0.2" in err and "at = 0.2 s" in err and "(0.2 s)" in err
    assert not out.exists()
