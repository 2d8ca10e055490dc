"""The HIL protocol pieces against the documented tables: the EDS, the CiA 402 state machine,
settings and fault specs (bad input names the quantity, the index, the value and the limit)."""

from __future__ import annotations

import struct

import canopen
import pytest

from hexapod.hil import HilSettings, parse_fault
from hexapod.models.exceptions import InputError
from hexapod.hil.cia402 import StateMachine
from hexapod.hil.protocol import eds_path
from hexapod.hil.protocol import DriveState, frame_bits, state_from_statusword

# docs/hil.md, "Object dictionary": index -> (CANopen data type, access, PDO mappable)
DOCUMENTED = {
    0x1000: (0x7, "ro", False), 0x1001: (0x5, "ro", True), 0x1017: (0x6, "rw", False), 0x1019: (0x5, "rw", False),
    0x2001: (0x5, "ro", True), 0x2100: (0x7, "rw", False), 0x2102: (0x8, "rw", False), 0x2103: (0x6, "rw", False),
    0x6040: (0x6, "rw", True), 0x6041: (0x6, "ro", True), 0x6060: (0x2, "rw", True), 0x6064: (0x4, "ro", True),
    0x6065: (0x7, "rw", False), 0x6066: (0x6, "rw", False), 0x606C: (0x4, "ro", True), 0x6076: (0x7, "rw", False),
    0x6077: (0x3, "ro", True), 0x607A: (0x4, "rw", True), 0x6085: (0x7, "rw", False), 0x60B2: (0x3, "rw", True),
}


def test_eds_holds_the_documented_objects_and_pdo_defaults():
    od = canopen.import_od(str(eds_path()), 5)
    for index, (dtype, access, mappable) in DOCUMENTED.items():
        var = od[index]
        assert (var.data_type, var.access_type, var.pdo_mappable) == (dtype, access, mappable), hex(index)
    assert od[0x1000].default == 0x00020192  # CiA 402, servo drive
    # COB-IDs of the predefined connection set for node 5, and the documented default mappings
    assert od[0x1400][1].default == 0x205 and od[0x1800][1].default == 0x185 and od[0x1801][1].default == 0x285
    assert [od[0x1600][i].default for i in (1, 2, 3)] == [0x60400010, 0x607A0020, 0x60B20010]
    assert [od[0x1A00][i].default for i in (1, 2, 3)] == [0x60410010, 0x60640020, 0x20010008]
    assert [od[0x1A01][i].default for i in (1, 2, 3)] == [0x606C0020, 0x60770010, 0x20010008]
    assert od[0x607D][1].data_type == 0x4 and od[0x1016][1].data_type == 0x7


# CiA 402 transitions: (state, controlword) -> state
TRANSITIONS = [
    (DriveState.SWITCH_ON_DISABLED, 0x06, DriveState.READY_TO_SWITCH_ON),   # 2
    (DriveState.READY_TO_SWITCH_ON, 0x07, DriveState.SWITCHED_ON),          # 3
    (DriveState.SWITCHED_ON, 0x0F, DriveState.OPERATION_ENABLED),           # 4
    (DriveState.OPERATION_ENABLED, 0x07, DriveState.SWITCHED_ON),           # 5
    (DriveState.SWITCHED_ON, 0x06, DriveState.READY_TO_SWITCH_ON),          # 6
    (DriveState.READY_TO_SWITCH_ON, 0x00, DriveState.SWITCH_ON_DISABLED),   # 7
    (DriveState.OPERATION_ENABLED, 0x06, DriveState.READY_TO_SWITCH_ON),    # 8
    (DriveState.OPERATION_ENABLED, 0x00, DriveState.SWITCH_ON_DISABLED),    # 9
    (DriveState.SWITCHED_ON, 0x02, DriveState.SWITCH_ON_DISABLED),          # 10
    (DriveState.OPERATION_ENABLED, 0x02, DriveState.QUICK_STOP_ACTIVE),     # 11
    (DriveState.QUICK_STOP_ACTIVE, 0x00, DriveState.SWITCH_ON_DISABLED),    # 12
    (DriveState.QUICK_STOP_ACTIVE, 0x0F, DriveState.OPERATION_ENABLED),     # 16
    (DriveState.SWITCH_ON_DISABLED, 0x0F, DriveState.SWITCH_ON_DISABLED),   # no transition
]

# statusword state bits of CiA 402 (mask 0x6F / 0x4F), written out independently
STATUS_BITS = {DriveState.SWITCH_ON_DISABLED: 0x40, DriveState.READY_TO_SWITCH_ON: 0x21, DriveState.SWITCHED_ON: 0x23,
               DriveState.OPERATION_ENABLED: 0x27, DriveState.QUICK_STOP_ACTIVE: 0x07,
               DriveState.FAULT_REACTION_ACTIVE: 0x0F, DriveState.FAULT: 0x08}


@pytest.mark.parametrize("start, cw, end", TRANSITIONS)
def test_state_machine_follows_cia402(start, cw, end):
    sm = StateMachine()
    path = {DriveState.SWITCH_ON_DISABLED: [], DriveState.READY_TO_SWITCH_ON: [0x06], DriveState.SWITCHED_ON: [0x06, 0x07],
            DriveState.OPERATION_ENABLED: [0x06, 0x07, 0x0F], DriveState.QUICK_STOP_ACTIVE: [0x06, 0x07, 0x0F, 0x02]}[start]
    for w in path:
        sm.controlword(w)
    assert sm.state == start
    sm.controlword(cw)
    assert sm.state == end
    sw = sm.statusword()
    mask = 0x4F if end in (DriveState.SWITCH_ON_DISABLED, DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE) else 0x6F
    assert sw & mask == STATUS_BITS[end]
    assert state_from_statusword(sw) == end


def test_fault_reaction_fault_and_reset():
    sm = StateMachine()
    for w in (0x06, 0x07, 0x0F):
        sm.controlword(w)
    sm.fault()
    assert sm.state == DriveState.FAULT_REACTION_ACTIVE and sm.statusword() & 0x4F == 0x0F
    sm.controlword(0x0F)  # commands do nothing during the reaction
    assert sm.state == DriveState.FAULT_REACTION_ACTIVE
    sm.fault_reaction_done()
    assert sm.state == DriveState.FAULT and sm.statusword() & 0x4F == 0x08
    sm.controlword(0x80)  # rising edge of bit 7 while the cause persists: stays
    assert sm.state == DriveState.FAULT
    sm.clear_fault_condition()
    sm.controlword(0x80)  # no new edge
    assert sm.state == DriveState.FAULT
    sm.controlword(0x00)
    sm.controlword(0x80)  # 15
    assert sm.state == DriveState.SWITCH_ON_DISABLED


def test_frame_bits_closed_form():
    # 11-bit data frame: SOF 1, id 11, RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15, CRC del 1, ACK 2, EOF 7, IFS 3
    for n in range(9):
        nominal, worst = frame_bits(n)
        assert nominal == 1 + 11 + 1 + 1 + 1 + 4 + 8 * n + 15 + 1 + 2 + 7 + 3
        assert worst == nominal + (1 + 11 + 1 + 1 + 1 + 4 + 8 * n + 15 - 1) // 4


def test_settings_defaults_and_file_units():
    s = HilSettings.from_dict({"heartbeat_timeout": "80 ms", "count_scale": "0.05 um", "node_ids": [11, 12, 13, 14, 15, 16]})
    assert s.heartbeat_timeout == pytest.approx(0.08) and s.count_scale == pytest.approx(5e-8) and s.scale_pm == 50000
    assert s.node_ids == (11, 12, 13, 14, 15, 16)
    assert HilSettings().bus_kwargs()["channel"] != HilSettings().bus_kwargs()["channel"]  # private virtual channels


@pytest.mark.parametrize("table, message", [
    ({"node_ids": [1, 2, 3, 4, 5, 5]}, r"hil.node_ids\[5\] = 5: node id used twice \(also hil.node_ids\[4\]\)"),
    ({"node_ids": [0, 2, 3, 4, 5, 6]}, r"hil.node_ids\[0\] = 0: expected >= 1 and <= 127"),
    ({"node_ids": [1, 2, 3]}, r"hil.node_ids = \[1, 2, 3\]: expected a list of 6 whole numbers"),
    ({"count_scale": 0}, r"hil.count_scale = 0: expected >= 1e-12 m and <= 0.001 m"),
    ({"count_scale": -1e-7}, r"hil.count_scale = -1e-07: expected >= 1e-12 m"),
    ({"interface": "nosuchbus"}, r"hil.interface = 'nosuchbus': unknown python-can interface; expected one of .*virtual"),
    ({"interface": "socketcan"}, r"hil.channel: required with interface 'socketcan'"),
    ({"heartbeat_timeout": 0.005}, r"hil.heartbeat_timeout = 0.005 s: expected > heartbeat_period = 0.01 s"),
    ({"heartbeat_period": 0.0105}, r"hil.heartbeat_period = 0.0105 s: expected a whole number of milliseconds"),
    ({"max_gap": 0}, r"hil.max_gap = 0: expected >= 1 cycles and <= 100000 cycles"),
    ({"master_node_id": 3}, r"hil.master_node_id = 3: also the node id of leg 3"),
    ({"bogus": 1}, r"hil.bogus = 1: unknown key; expected one of interface, channel"),
])
def test_bad_settings_name_key_value_and_limit(table, message):
    with pytest.raises(InputError, match=message):
        HilSettings.from_dict(table)


def test_scale_too_fine_for_int32_counts(machine):
    s = HilSettings(count_scale=1e-11)
    with pytest.raises(InputError, match=r"hil.count_scale = 1e-11 m: stroke 0.3 is 3e\+10 counts, more than the int32 limit"):
        s.check_machine(machine.limits, machine.drive_cycle)


def test_fault_specs():
    f = parse_fault("loss:rate=0.05")
    assert (f.kind, f.rate, f.node) == ("loss", 0.05, None)
    f = parse_fault("spike:node=2,at=1.0,counts=50000")
    assert (f.node, f.at, f.counts) == (2, 1.0, 50000)
    f = parse_fault("drive-fault:node=5,at=2.5,code=0x4310")
    assert f.code == 0x4310
    assert parse_fault("burst:at=2.0,cycles=20").cycles == 20


@pytest.mark.parametrize("spec, message", [
    ("nonsense:at=1", r"unknown fault kind 'nonsense'; expected one of loss, burst"),
    ("loss:rate=1.5", r"^--fault 'loss:rate=1.5': rate = 1.5: expected > 0 and <= 1$"),
    ("loss", r"'loss': rate: missing"),
    ("spike:node=9,at=1,counts=5", r"node = 9: expected one of the drives' node ids 1, 2, 3, 4, 5, 6"),
    ("spike:node=2,at=1,counts=0", r"counts = 0: expected a non-zero count"),
    ("burst:at=-1,cycles=2", r"at = -1.0: expected >= 0 s"),
    ("burst:at=1,cycles=x", r"cycles = 'x': expected a whole number"),
    ("heartbeat:node=3,at=1,speed=2", r"speed = '2': unknown key; expected one of node, at$"),
    ("delay:cycles=2,cycles=3", r"key 'cycles' given twice"),
])
def test_bad_fault_specs(spec, message):
    with pytest.raises(InputError, match=message):
        parse_fault(spec)


def test_rpdo_layout_is_eight_bytes_little_endian():
    # RPDO1 as documented: controlword u16, target i32, torque offset i16
    from hexapod.hil.protocol import RPDO1, TPDO1, TPDO2

    assert RPDO1.pack(0x000F, -2, 160) == struct.pack("<H", 0x0F) + (-2).to_bytes(4, "little", signed=True) + (160).to_bytes(2, "little", signed=True)
    assert TPDO1.size == 7 and TPDO2.size == 7 and RPDO1.size == 8
