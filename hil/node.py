"""One simulated CiA 402 linear-actuator drive: a canopen node with the drive's behaviour.

A canopen :class:`~canopen.LocalNode` with the object dictionary of any EDS/DCF (default
``cia402_drive.eds``; its SDO server answers the master's configuration, and an object the file
lacks does not exist: abort 0x06020000) plus what a drive needs and ``LocalNode`` lacks: the
CiA 402 state machine (:mod:`.cia402`) driven by the controlword from SDO or RPDO; the modes its
0x6502 lists: cyclic synchronous position (8) and interpolated position (7) on its
:class:`~.servo.Axis`, homing on the current position (6); the watchdogs (RPDO deadline 0x1400:05
or the vendor 0x2103: EMCY 0x8250, SYNC supervision from 0x1006: EMCY 0x8100, master heartbeat
0x1016: EMCY 0x8130, following error 0x6065/0x6066: EMCY 0x8611), each fault an EMCY with 0x1001
and 0x603F and the quick-stop ramp (linear on 0x6085; jerk-limited with the vendor 0x2102); TPDO1
and TPDO2 on every SYNC, packed as the drive's own mapping objects say. What the dictionary lacks
the drive does without. docs/hil.md, "Simulated drive and plant", describes the cycle.

The injected faults that act inside a drive (``drive-fault``, ``spike``, ``stale``) are asked of
the simulator's injector here; the line faults act on the bus (:mod:`.faultbus`).
"""

from __future__ import annotations

import collections
import math
import operator
import struct
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import canopen
from canopen.nmt import NmtSlave
from canopen.objectdictionary import ODVariable

from .cia402 import StateMachine
from .description import has
from .protocol import (CW_OPERATION_MODE, DI_NEGATIVE_LIMIT, DI_POSITIVE_LIMIT, ERROR_REGISTER, HEARTBEAT_BASE, MODE_BIT, MODE_CSP, MODE_HOMING, MODE_IP, OD,
                       SW_FOLLOWING_ERROR, SW_FOLLOWS_COMMAND, SW_HOMING_ATTAINED, SW_HOMING_ERROR, SW_INTERNAL_LIMIT,
                       SW_TARGET_REACHED, SW_WARNING, DriveState, EmcyCode, NmtState, Scaling)
from .servo import Axis

if TYPE_CHECKING:
    from .drive import DriveSimulator

__all__ = ["SimulatedDrive"]

_ENABLED = DriveState.OPERATION_ENABLED
_QUICK_STOP = DriveState.QUICK_STOP_ACTIVE
_FAULT_REACTION = DriveState.FAULT_REACTION_ACTIVE
# the objects of the cyclic path, looked up once (an enum member's lookup costs more than the rest of the line)
_CW, _SW, _POS, _VEL, _TORQUE, _SAMPLE = (OD.CONTROLWORD, OD.STATUSWORD, OD.POSITION_ACTUAL, OD.VELOCITY_ACTUAL,
                                          OD.TORQUE_ACTUAL, OD.SAMPLE_SYNC)


class _SimulatedNmt(NmtSlave):
    """NMT slave whose heartbeat is produced on simulated time by the simulator (not by a
    python-can periodic task), and which re-boots on a reset command (boot-up, PRE-OPERATIONAL)."""

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._heartbeat_time_ms = heartbeat_time_ms

    def stop_heartbeat(self) -> None:
        self._heartbeat_time_ms = 0

    def on_command(self, can_id: int, data: bytearray, timestamp: float) -> None:
        super().on_command(can_id, data, timestamp)
        if self._state == NmtState.BOOT_UP:  # reset node / reset communication: boot again
            self.network.send_message(HEARTBEAT_BASE + self.id, [NmtState.BOOT_UP])
            self._state = NmtState.PRE_OPERATIONAL


class _DriveNode(canopen.LocalNode):
    """canopen's LocalNode with :class:`_SimulatedNmt` in place of its NmtSlave."""

    def __init__(self, node_id: int, od: Any):
        super().__init__(node_id, od)
        # LocalNode registers its NmtSlave's 0x1017 hook, which starts a wall-clock periodic
        # task; the simulated drive paces its heartbeat itself, so that hook is replaced.
        self._write_callbacks.remove(self.nmt.on_write)
        self.nmt = _SimulatedNmt(self.id, self)
        self.add_write_callback(self.nmt.on_write)

    def value(self, index: int, sub: int = 0) -> Any:
        """An object's value, decoded with its type in the dictionary."""
        obj = self.object_dictionary[index]
        if not isinstance(obj, ODVariable):
            obj = obj[sub]
        return obj.decode_raw(self.get_data(index, sub))


class _Pdo:
    """A PDO layout read from the mapping object of the drive's own dictionary."""

    def __init__(self, node: _DriveNode, comm: int, mapping: int):
        cob = node.value(comm, 1)
        self.enabled = not cob & (1 << 31)
        self.cob_id = cob & 0x7FF
        self.indices: tuple[int, ...] = ()
        """The mapped objects' indices, in order (the cyclic path packs from these)."""
        fmt = "<"
        for sub in range(1, node.value(mapping, 0) + 1):
            entry = node.value(mapping, sub)
            index, subindex = entry >> 16, (entry >> 8) & 0xFF
            obj = node.object_dictionary[index]
            if not isinstance(obj, ODVariable):
                obj = obj[subindex]
            fmt += obj.STRUCT_TYPES[obj.data_type].format.lstrip("<")
            self.indices += (index,)
        self.struct = struct.Struct(fmt)
        self.getter: Any = None
        """``operator.itemgetter`` of the indices from the drive's live values (set by the drive)."""


class _IpBuffer:
    """The input buffer of interpolated position (0x60C4): ``size`` records (0x60C4:02), a FIFO
    (0x60C4:03 = 0: a record that finds it full is dropped, an overflow) or a ring (1: the newest
    overwrites the oldest). Interpolation starts taking records, one per SYNC, once the buffer has
    been full; from then on an empty buffer at a SYNC is an underflow."""

    def __init__(self, size: int, ring: bool):
        self.size = max(1, size)
        self.ring = ring
        self.records: collections.deque[float] = collections.deque()
        self.enabled = True
        """Access enabled (0x60C4:06 = 1; 0 clears the buffer and disables it)."""
        self.started = False
        self.overflows = 0
        self.underflows = 0

    def clear(self, enable: bool) -> None:
        self.records.clear()
        self.started = False
        self.enabled = enable

    def push(self, record: float) -> bool:
        """Store a record; False: the FIFO was full (or access disabled) and the record is lost."""
        if not self.enabled:
            return False
        if len(self.records) >= self.size:
            if not self.ring:
                self.overflows += 1
                return False
            self.records.popleft()
        self.records.append(record)
        if len(self.records) >= self.size:
            self.started = True
        return True

    def pop(self) -> float | None:
        """This SYNC's record: None while filling, or when empty after the start (an underflow)."""
        if not self.started:
            return None
        if not self.records:
            self.underflows += 1
            return None
        return self.records.popleft()


@dataclass
class _SwitchHoming:
    """A homing on a limit switch under way (SI): the method, its direction (-1: toward the
    negative switch), the speeds 0x6099:1/2 and the acceleration 0x609A, the phase (search, brake,
    leave, stop), the motion's target and velocity."""

    method: int
    direction: float
    fast: float
    slow: float
    accel: float
    target: float
    phase: str = "search"
    v: float = 0.0


@dataclass
class _Config:
    """What the drive reads from its dictionary when it goes OPERATIONAL (SI)."""

    scaling: Scaling
    fe_window: float
    fe_timeout: float
    heartbeat_ms: int
    consumer_node: int
    consumer_ms: int
    setpoint_timeout: int | None
    """Drive cycles without an RPDO that are tolerated (None: no deadline monitoring)."""
    sync_timeout: int | None
    """Drive cycles without a SYNC that are tolerated while enabled (None: no SYNC supervision)."""


class SimulatedDrive:
    """One CiA 402 drive: object dictionary, state machine glue, CSP cycle, reports."""

    LEAD_PM = 10_000_000_000
    """The simulated actuator's feed per revolution of its screw, pm (10 mm): the factor group
    0x6092 scales the position unit from it."""
    DEFAULT_SCALE_PM = 100_000
    """The position unit of a drive with neither the factor group nor a vendor scale, pm."""
    SYNC_TIMEOUT_PERIODS = 20
    """SYNC supervision: communication cycle periods 0x1006 without a SYNC before the drive faults
    (twice the default RPDO deadline: a silent master is the deadline's to report first)."""
    ENABLE_TIME = 0.005
    """Default time the power stage takes from enable operation to OPERATION ENABLED, s (no longer
    than the master's poll interval, so that its first statusword read finds it enabled)."""
    HOMING_METHODS = (17, 18, 35, 37)
    """Homing methods the simulated drive runs: 17/18 on the negative/positive limit switch (no
    index pulse), 35/37 on the current position (0x6064 := 0x607C)."""

    LIVE = (OD.STATUSWORD, OD.MODES_DISPLAY, OD.POSITION_ACTUAL, OD.VELOCITY_ACTUAL, OD.TORQUE_ACTUAL, OD.ERROR_CODE,
            OD.ERROR_REGISTER, OD.SAMPLE_SYNC)

    def __init__(self, node_id: int, leg: int, od: Any, sim: DriveSimulator, axis: Axis):
        self.node_id = node_id
        self.leg = leg
        self.sim = sim
        self.axis = axis
        self.node = _DriveNode(node_id, od)
        self.sm = StateMachine()
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.config: _Config | None = None
        self.rpdo: _Pdo | None = None
        self.tpdos: list[_Pdo] = []
        self.live: dict[int, int] = {i: 0 for i in self.LIVE}
        self.pending: bytes | None = None
        """The RPDO received since the last cycle."""
        self.internal_limit = False
        self.following_error = False
        self._fe_cycles = 0
        self.master_heartbeat: float | None = None
        self.last_reports: dict[int, bytes] = {}
        self._missing = 0
        self._cw_noop: tuple[int, DriveState] | None = None
        """(controlword, state) whose repetition is known to change nothing."""
        self._rpdo_pos = (-1, -1, -1)
        self.heartbeat_every = 0
        """Drive cycles between heartbeats (0: none)."""
        self.ignore_resets = 0
        """NMT resets this drive does not hear yet (a drive that boots late)."""
        self.enable_time = self.ENABLE_TIME
        """Time from the enable operation command to OPERATION ENABLED, s (wall clock: set-up)."""
        self._enabling_at: float | None = None
        od_ = self.node.object_dictionary
        supported = self.node.value(OD.SUPPORTED_MODES) if has(od_, OD.SUPPORTED_MODES) else MODE_BIT[MODE_CSP]
        self.modes = frozenset(mode for mode, bit in MODE_BIT.items() if supported & bit)
        """The modes of operation the drive accepts (its 0x6502)."""
        self.origin = 0.0
        """The encoder reading (m) that the drive reports as position 0: 0 for an absolute encoder;
        an incremental one starts at its power-on reading, homing moves it."""
        self.homed = False
        self._homing_error = False
        self._homing: _SwitchHoming | None = None
        """The homing on a limit switch under way (None: none)."""
        self.limit_switches: tuple[float | None, float | None] = (None, None)
        """Where the negative and the positive limit switch become active, as actuator positions
        (m; the plant's true slider position): active at and below the first, at and above the
        second (None: no such switch). Set by the drive model (:class:`~.drive.DriveSimulator`)."""
        self.travel: tuple[float, float] = (-math.inf, math.inf)
        """The mechanical travel (m): homing that reaches an end without finding its switch is a
        homing error (statusword bit 13)."""
        self.max_homing_speed: float | None = None
        """The drive model's own cap on the homing speeds 0x6099, m/s (None: none; a drive that
        moves slower than its profile says times the master's homing out)."""
        self.ip_buffer: _IpBuffer | None = None
        """Interpolated position's input buffer, where the dictionary has 0x60C4 (None: a record
        is applied at the SYNC after it came, as in CSP)."""
        self._underflow = False
        self.sync_window = 0.0
        """The synchronous window 0x1007 (s; 0: none): RPDOs received later after SYNC are discarded."""
        self.sync_stamp = -math.inf
        """Receive time of the last SYNC."""
        self.outside_window = 0
        """RPDOs discarded because they came after the synchronous window."""
        self.true_position = axis.encoder
        """The slider's true position at the last sample (m): the switches act on it."""
        self._sync_missing = 0

    def make_incremental(self) -> None:
        """The encoder counts from where the drive powered up (0x6064 = 0 there) until homing."""
        self.origin = self.axis.encoder

    def scale(self) -> float:
        """m per position unit: the vendor scale 0x2100, the factor group (0x6092 with the screw's
        lead), or the drive's fixed unit."""
        od, v = self.node.object_dictionary, self.node.value
        if OD.POSITION_SCALE in od:
            return v(OD.POSITION_SCALE) * 1e-12
        if has(od, OD.FEED_CONSTANT, 1) and has(od, OD.FEED_CONSTANT, 2):
            return self.LEAD_PM * v(OD.FEED_CONSTANT, 2) / v(OD.FEED_CONSTANT, 1) * 1e-12
        return self.DEFAULT_SCALE_PM * 1e-12

    def digital_inputs(self) -> int:
        """0x60FD: the limit switches at the slider's true position (bit 0 negative, bit 1 positive)."""
        neg, pos = self.limit_switches
        x = self.true_position
        return (DI_NEGATIVE_LIMIT if neg is not None and x <= neg else 0) | (DI_POSITIVE_LIMIT if pos is not None and x >= pos else 0)

    def _get(self, index: int, sub: int | None = None, default: Any = None) -> Any:
        """An object's value, or ``default`` when the drive's dictionary lacks it."""
        if not has(self.node.object_dictionary, index, sub):
            return default
        return self.node.value(index, sub or 0)

    # -- dictionary hooks ----------------------------------------------------------------------
    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        if index == OD.DIGITAL_INPUTS:
            return self.digital_inputs()
        if index in self.live:
            if index == OD.STATUSWORD:
                return self.statusword()
            if index == OD.POSITION_ACTUAL and self.config is None:  # before the first cycle: the encoder now
                return int(round((self.axis.encoder - self.origin) / self.scale()))
            return self.live[index]
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == OD.CONTROLWORD:
            cw = od.decode_raw(bytes(data))
            start = cw & CW_OPERATION_MODE and not self.live.get(_CW, 0) & CW_OPERATION_MODE
            self.live[_CW] = cw
            self.controlword(cw, self.sim.t)
            if start and self.live[OD.MODES_DISPLAY] == MODE_HOMING and self.sm.state == _ENABLED:
                self._home()
        elif index == OD.IP_DATA_CONFIGURATION and subindex == 6 and self.ip_buffer is not None:
            self.ip_buffer.clear(enable=bool(od.decode_raw(bytes(data))))  # 0: clear, access disabled; 1: enabled
        elif index == OD.MODES_OF_OPERATION:
            mode = od.decode_raw(bytes(data))
            self.live[OD.MODES_DISPLAY] = mode if mode in self.modes else self.live[OD.MODES_DISPLAY]

    def _home(self) -> None:
        """Start homing (controlword bit 4 rising in mode 6): on the current position (methods 35,
        37: the position here becomes 0x607C at once), or on a limit switch (17, 18: a motion run
        by :meth:`setup_cycle` on the drive's own clock)."""
        method = self._get(OD.HOMING_METHOD, default=0)
        self.homed, self._homing_error, self._homing = False, False, None
        if method not in self.HOMING_METHODS:
            self._homing_error = True
            self.sim.record(self.sim.t, "homing", self.node_id, f"method {method}: not offered by this drive (homing error)")
            return
        if method in (35, 37):
            self.origin = self.axis.encoder - self._get(OD.HOME_OFFSET, default=0) * self.scale()
            self.homed = True
            self.sim.record(self.sim.t, "homing", self.node_id, f"method {method}: position {self._get(OD.HOME_OFFSET, default=0)} counts here")
            return
        scale = self.scale()
        fast, slow = (self._get(OD.HOMING_SPEEDS, sub, default=0) * scale for sub in (1, 2))
        accel = self._get(OD.HOMING_ACCELERATION, default=0) * scale
        if self.max_homing_speed is not None:
            fast, slow = min(fast, self.max_homing_speed), min(slow, self.max_homing_speed)
        if fast <= 0 or slow <= 0 or accel <= 0:  # a drive cannot search at no speed
            self._homing_error = True
            self.sim.record(self.sim.t, "homing", self.node_id, f"method {method}: homing speeds 0x6099 or acceleration 0x609A are 0 (homing error)")
            return
        direction = -1.0 if method == 17 else 1.0
        self._homing = _SwitchHoming(method, direction, fast, slow, accel, self.axis.target)
        if self.digital_inputs() & (DI_NEGATIVE_LIMIT if direction < 0 else DI_POSITIVE_LIMIT):
            self._homing.phase = "leave"  # already on the switch: move off it at the slow speed
        self.sim.record(self.sim.t, "homing", self.node_id, f"method {method}: searching the {'negative' if direction < 0 else 'positive'} "
                        f"limit switch at {fast * 1e3:g} mm/s")

    @property
    def homing_active(self) -> bool:
        """A homing motion is under way (the drive moves on its own clock during set-up)."""
        return self._homing is not None

    def setup_cycle(self, encoder: float, true_position: float, load: float | None) -> float:
        """One drive cycle before NMT start (the drive's own clock while it homes): sample, the
        homing motion's target, the servo (or the brake); returns the force over the cycle's first
        servo period."""
        axis, sm = self.axis, self.sm
        before = self.true_position
        axis.sample(encoder)
        self.true_position = true_position
        homing = self._homing
        if homing is not None and sm.state == _ENABLED:
            self._homing_step(homing, before, load)
        else:
            if homing is not None:  # left OPERATION ENABLED (a quick stop, a disable): homing interrupted
                self._homing = None
                self.sim.record(self.sim.t, "homing", self.node_id, f"interrupted in {sm.state.name}")
            axis.hold()
        return axis.servo(sm.torque_on, False, load)

    SETTLED = (1e-6, 1e-3)
    """Homing's target reached: the slider within this distance of the target (m) and slower than
    this (m/s)."""

    def _settled(self) -> bool:
        axis = self.axis
        tol, speed = self.SETTLED
        return (abs(axis.target - axis.encoder) <= tol and not axis.first
                and abs(axis.encoder - axis.prev_encoder) <= speed * axis.dt)

    def _homing_step(self, h: _SwitchHoming, before: float, load: float | None) -> None:
        """One cycle of homing on a limit switch: search at the fast speed until the switch is
        active, brake, leave it at the slow speed; the position where it goes inactive again (its
        edge, captured between two samples as a touch-probe input latches it) becomes 0x607C."""
        axis, dt = self.axis, self.axis.dt
        mask = DI_NEGATIVE_LIMIT if h.direction < 0 else DI_POSITIVE_LIMIT
        on = bool(self.digital_inputs() & mask)
        if h.phase == "search":
            goal = h.direction * h.fast
            if on:
                h.phase = "brake"
        elif h.phase == "brake":
            goal = 0.0
            if h.v == 0.0:
                h.phase = "leave"
        elif h.phase == "leave":
            goal = -h.direction * h.slow
            if not on:
                edge = self.limit_switches[0 if h.direction < 0 else 1]
                x0, x1 = before, self.true_position
                frac = 0.0 if x1 == x0 else min(1.0, max(0.0, (edge - x0) / (x1 - x0)))
                captured = axis.prev_encoder + frac * (axis.encoder - axis.prev_encoder)
                offset = self._get(OD.HOME_OFFSET, default=0)
                self.origin = captured - offset * self.scale()
                h.phase = "stop"
                self.sim.record(self.sim.t, "homing", self.node_id, f"method {h.method}: switch edge found, position {offset} counts there")
        else:  # stop
            goal = 0.0
        dv = h.accel * dt
        v_new = goal if abs(goal - h.v) <= dv else h.v + math.copysign(dv, goal - h.v)
        h.target += 0.5 * (h.v + v_new) * dt
        h.v = v_new
        lo, hi = self.travel
        if not lo <= h.target <= hi:  # the end of the travel without the switch
            h.target = min(max(h.target, lo), hi)
            self._homing, self._homing_error = None, True
            self.sim.record(self.sim.t, "homing", self.node_id, f"method {h.method}: reached the end of travel at "
                            f"{h.target:.4f} m without the switch (homing error)")
        elif h.phase == "stop" and h.v == 0.0 and self._settled():
            self._homing, self.homed = None, True
        axis.prev_target_v = (axis.target - axis.prev_target) / dt
        axis.prev_target, axis.target = axis.target, h.target
        axis.ff = 0.0 if load is None else load

    def load_configuration(self) -> None:
        """Read the configuration the master wrote (or the EDS defaults); what the dictionary lacks
        the drive does without (no deadline monitoring, no software limits, ...)."""
        get, od = self._get, self.node.object_dictionary
        scale = self.scale()
        consumer = get(OD.CONSUMER_HEARTBEAT, 1, 0)
        rated = get(OD.RATED_FORCE, default=100_000) * 1e-3
        cycle_us = int(round(self.sim.cycle * 1e6))
        if OD.SETPOINT_TIMEOUT in od:
            setpoint_timeout = self.node.value(OD.SETPOINT_TIMEOUT)  # the vendor object, in cycles
        else:
            ms = get(OD.RPDO1_COMMUNICATION, 5, 0)  # the RPDO event timer: deadline monitoring, ms
            setpoint_timeout = ms * 1000 // cycle_us if ms > 0 else None
        sync_us = get(OD.CYCLE_PERIOD, default=0)
        window = get(OD.FOLLOWING_ERROR_WINDOW)
        self.config = _Config(
            scaling=Scaling(scale, rated),
            fe_window=math.inf if window is None else window * scale, fe_timeout=get(OD.FOLLOWING_ERROR_TIMEOUT, default=10) * 1e-3,
            heartbeat_ms=get(OD.PRODUCER_HEARTBEAT, default=0), consumer_node=(consumer >> 16) & 0x7F,
            consumer_ms=consumer & 0xFFFF, setpoint_timeout=setpoint_timeout,
            sync_timeout=self.SYNC_TIMEOUT_PERIODS * sync_us // cycle_us if sync_us > 0 else None)
        origin = self.origin
        self.axis.configure(get(OD.SOFTWARE_LIMIT, 1, -2**31) * scale + origin, get(OD.SOFTWARE_LIMIT, 2, 2**31 - 1) * scale + origin,
                            get(OD.QUICK_STOP_DECELERATION, default=100_000_000) * scale, get(OD.QUICK_STOP_JERK))
        peak = get(OD.MAX_TORQUE)
        if peak is not None:  # the drive's own force limit, when the master wrote one below the actuator's
            self.axis.force_limit = min(self.axis.force_limit, peak * rated / 1000.0)
        self.rpdo = _Pdo(self.node, OD.RPDO1_COMMUNICATION, OD.RPDO1_MAPPING)
        self.tpdos = [_Pdo(self.node, comm, mapping) for comm, mapping in
                      ((OD.TPDO1_COMMUNICATION, OD.TPDO1_MAPPING), (OD.TPDO2_COMMUNICATION, OD.TPDO2_MAPPING))
                      if comm in od and mapping in od]
        self._enabled_tpdos = [pdo for pdo in self.tpdos if pdo.enabled]
        idx = self.rpdo.indices
        target = OD.TARGET_POSITION if OD.TARGET_POSITION in idx else OD.IP_DATA
        self._rpdo_pos = tuple(idx.index(i) if i in idx else -1 for i in (OD.CONTROLWORD, target, OD.TORQUE_OFFSET))
        for pdo in self.tpdos:
            # every mapped object is a live value: read them in one call (else one get each)
            pdo.getter = (operator.itemgetter(*pdo.indices) if len(pdo.indices) > 1
                          and all(i in self.live for i in pdo.indices) else None)
        self.sync_window = get(OD.SYNC_WINDOW, default=0) * 1e-6
        if has(od, OD.IP_DATA_CONFIGURATION, 2):
            size = min(get(OD.IP_DATA_CONFIGURATION, 2, 1), get(OD.IP_DATA_CONFIGURATION, 1, 1))
            old = self.ip_buffer
            self.ip_buffer = _IpBuffer(size, get(OD.IP_DATA_CONFIGURATION, 3, 0) == 1)
            if old is not None:
                self.ip_buffer.enabled = old.enabled
        hb = self.config.heartbeat_ms
        self.heartbeat_every = max(1, int(round(hb * 1e-3 / self.sim.cycle))) if hb > 0 else 0

    # -- state machine -------------------------------------------------------------------------
    def statusword(self) -> int:
        if self._enabling_at is not None and time.monotonic() >= self._enabling_at:
            self._enabling_at = None
            self.sm.state = DriveState.OPERATION_ENABLED
            self._start_target()
            self.sim.record(self.sim.t, "drive_state", self.node_id,
                            f"SWITCHED_ON -> OPERATION_ENABLED ({self.enable_time * 1e3:g} ms after controlword 0x000F)")
        extra = ((SW_FOLLOWING_ERROR if self.following_error else 0) | (SW_INTERNAL_LIMIT if self.internal_limit else 0)
                 | (SW_WARNING if self._underflow else 0))
        sw = self.sm.statusword(extra)
        mode = self.live[OD.MODES_DISPLAY]
        if mode == MODE_CSP:
            return sw
        sw &= ~(SW_FOLLOWS_COMMAND | SW_FOLLOWING_ERROR)  # bits 12 and 13 mean what the mode says
        if mode == MODE_HOMING:
            sw |= (SW_HOMING_ATTAINED | SW_TARGET_REACHED) if self.homed else 0
            sw |= SW_HOMING_ERROR if self._homing_error else 0
        elif mode == MODE_IP and self.sm.state == _ENABLED and self.live.get(_CW, 0) & CW_OPERATION_MODE:
            sw |= SW_FOLLOWS_COMMAND  # IP mode active
        return sw

    def _start_target(self) -> None:
        """Entering OPERATION ENABLED: the target is the target object the master left (0x607A, or
        0x60C1:1 in interpolated position) as a standard drive keeps it; homing holds where it is."""
        mode = self.live[OD.MODES_DISPLAY]
        if mode == MODE_HOMING:
            self.axis.start_at_rest()
            return
        index, sub = (OD.IP_DATA, 1) if mode == MODE_IP else (OD.TARGET_POSITION, None)
        counts = self._get(index, sub, default=None)
        self.axis.start_at_rest(None if counts is None else counts * self.scale() + self.origin)

    def controlword(self, cw: int, t: float) -> None:
        self._cw_noop = None
        before, after = self.sm.controlword(cw)
        if before == after:
            self._cw_noop = (cw, after)
            return
        if after == DriveState.OPERATION_ENABLED and before != DriveState.QUICK_STOP_ACTIVE:
            if self.live[OD.MODES_DISPLAY] not in (MODE_CSP, MODE_IP, MODE_HOMING):  # no mode set: refuse to enable
                self.sm.state = before
                return
            if self.enable_time > 0 and self._enabling_at is None:  # the power stage takes its time
                self.sm.state = before
                self._enabling_at = time.monotonic() + self.enable_time
                return
            self._start_target()
        # the same controlword again in the state it led to changes nothing (every command's
        # target state is a fixed point of that command; a fault reset acts on a rising edge
        # only): the cyclic path skips it
        self._cw_noop = (cw, after)
        if before == DriveState.FAULT and after == DriveState.SWITCH_ON_DISABLED:
            self.live[OD.ERROR_CODE] = 0
            self.live[OD.ERROR_REGISTER] = 0
            self.sim.emcy(self, EmcyCode.ERROR_RESET, t)
        if after == DriveState.QUICK_STOP_ACTIVE:
            self.axis.start_ramp()
        self.sim.record(t, "drive_state", self.node_id, f"{before.name} -> {after.name} (controlword 0x{cw:04X})")

    def fault(self, code: int, t: float, why: str) -> None:
        before = self.sm.fault()
        self.live[OD.ERROR_CODE] = int(code)
        self.live[OD.ERROR_REGISTER] = ERROR_REGISTER.get(code, 0x81)
        self.sim.emcy(self, code, t)
        if self.sm.state == DriveState.FAULT_REACTION_ACTIVE:
            self.axis.start_ramp()
        self.sim.record(t, "drive_fault", self.node_id, f"{why}: EMCY 0x{code:04X}, {before.name} -> {self.sm.state.name}")
        self.sm.clear_fault_condition()  # the causes simulated here do not persist

    # -- one drive cycle -------------------------------------------------------------------------
    def cycle(self, k: int, t: float, sync: bool, counter: int, encoder: float, load: float | None) -> list[tuple[int, bytes]]:
        """One drive cycle at time t (the SYNC's): latch, supervise, ramp, sample, servo. Returns
        the frames to transmit (TPDOs if the SYNC was heard; EMCYs are sent by the simulator)."""
        axis, sm = self.axis, self.sm
        axis.sample(encoder)
        operational = self.node.nmt.state == "OPERATIONAL"
        if operational and self.pending is not None:
            self._latch(t)
        elif operational and sm.state == _ENABLED:
            # no setpoint this cycle (the setpoint time out is judged by _supervise)
            self._missing += 1
            if (self.ip_buffer is not None and self.live[OD.MODES_DISPLAY] == MODE_IP
                    and self.live.get(_CW, 0) & CW_OPERATION_MODE):
                self._buffered(t, None, axis.ff)  # the buffer's next record, if it holds one
            else:
                axis.extrapolate()
        else:
            axis.hold()
        self._supervise(k, t)
        timeout = self.config.sync_timeout
        if timeout is not None and operational:
            self._sync_missing = 0 if sync else self._sync_missing + 1
            if self._sync_missing > timeout and sm.state == _ENABLED:
                self._sync_missing = 0
                self.fault(EmcyCode.SYNC_LOST, t, f"no SYNC for {timeout + 1} cycles (SYNC supervision, 0x1006)")
        state = sm.state
        if (state == _QUICK_STOP or state == _FAULT_REACTION) and not axis.ramp_done and axis.ramp_step():
            self.sim.record(t, "quick_stop_at_rest", self.node_id, f"at {axis.target:.6f} m in {sm.state.name}")
            sm.fault_reaction_done()
        if sm.state == _ENABLED:
            self._check_following_error(t)
        self._sample(counter)
        frames = self._report(k) if sync and operational else []
        state = sm.state
        axis.servo(state == _ENABLED or state == _QUICK_STOP or state == _FAULT_REACTION,  # sm.torque_on
                   state == _QUICK_STOP and axis.ramp_done, load)
        return frames

    def late_report(self, k: int, counter: int) -> list[tuple[int, bytes]]:
        """The TPDOs of cycle k's sample again, for a SYNC (``counter``) heard after the drive ran
        cycle k on its own clock; none unless OPERATIONAL."""
        if self.node.nmt.state != "OPERATIONAL":
            return []
        self.live[_SAMPLE] = counter
        return self._report(k)

    def _latch(self, t: float) -> None:
        """Apply the RPDO received since the last cycle (at this SYNC; a drive that missed the
        SYNC applies it on its own clock, which keeps the cycle)."""
        data, self.pending = self.pending, None
        axis = self.axis
        pdo = self.rpdo
        if len(data) < pdo.struct.size:
            cw, target, ff = self.live.get(_CW, 0), axis.target, axis.ff
        else:
            values = pdo.struct.unpack_from(data)
            i_cw, i_target, i_ff = self._rpdo_pos
            sc = self.config.scaling
            cw = values[i_cw] if i_cw >= 0 else 0
            target = sc.position(values[i_target]) + self.origin if i_target >= 0 else axis.target
            ff = sc.force(values[i_ff]) if i_ff >= 0 else axis.ff
            self.live[_CW] = cw
        self._missing = 0
        if self._cw_noop != (cw, self.sm.state):
            self.controlword(cw, t)
        if self.sm.state == _ENABLED:
            if self.live[OD.MODES_DISPLAY] == MODE_IP:
                if not cw & CW_OPERATION_MODE:
                    axis.hold()  # interpolated position with the interpolation not enabled (bit 4): hold
                    return
                if self.ip_buffer is not None:
                    self._buffered(t, target, ff)
                    return
            self.internal_limit = axis.latch(target, ff)

    def _buffered(self, t: float, record: float | None, ff: float) -> None:
        """Interpolated position through the input buffer: store this SYNC's record (None: no RPDO
        came), take the next one; a FIFO overflow drops the record (EMCY 0x8110), an empty buffer
        is an underflow (warning bit 7 while it lasts; the target goes on as without a setpoint)."""
        buf, axis = self.ip_buffer, self.axis
        if record is not None and not buf.push(record):
            if buf.enabled:  # a warning, not a fault: the drive goes on with the records it holds
                self.sim.emcy(self, EmcyCode.OBJECTS_LOST, t)
                self.sim.record(t, "ip_buffer", self.node_id, f"overflow: {buf.size} records held, one dropped (EMCY 0x8110)")
        if not buf.started:
            axis.hold()  # filling
            return
        target = buf.pop()
        if target is None:
            if not self._underflow:
                self.sim.record(t, "ip_buffer", self.node_id, "underflow: no interpolation record at this SYNC (warning)")
            self._underflow = True
            axis.extrapolate()
            return
        self._underflow = False
        self.internal_limit = axis.latch(target, ff)

    def _supervise(self, k: int, t: float) -> None:
        """The drive's own watchdogs: setpoint time out, the injected drive fault, the master's
        heartbeat."""
        cfg = self.config
        if cfg.setpoint_timeout is not None and self._missing > cfg.setpoint_timeout:
            self._missing = 0
            self.fault(EmcyCode.RPDO_TIMEOUT, t, f"no setpoint (RPDO) for {cfg.setpoint_timeout + 1} cycles")
        inj = self.sim.injector
        if inj is not None:
            code = inj.drive_fault(self.node_id, k)
            if code is not None:
                self.fault(code, t, "injected drive fault")
        if (self.master_heartbeat is not None and cfg.consumer_ms > 0
                and t - self.master_heartbeat > cfg.consumer_ms * 1e-3 + 1e-9):
            self.master_heartbeat = None  # report once; re-armed by the next heartbeat
            self.fault(EmcyCode.HEARTBEAT, t, f"master heartbeat (node {cfg.consumer_node}) not heard for {cfg.consumer_ms} ms")

    def _check_following_error(self, t: float) -> None:
        cfg, axis = self.config, self.axis
        error = abs(axis.target - axis.encoder)
        above = error > cfg.fe_window
        self._fe_cycles = self._fe_cycles + 1 if above else 0
        self.following_error = above
        if above and self._fe_cycles * axis.dt >= cfg.fe_timeout - 1e-12:
            self.fault(EmcyCode.FOLLOWING_ERROR, t,
                       f"following error {error * 1e3:.3f} mm > window {cfg.fe_window * 1e3:.3f} mm")

    def _sample(self, counter: int) -> None:
        """The live values of this SYNC's sample: position, velocity, force, SYNC counter."""
        axis, sc, live = self.axis, self.config.scaling, self.live
        live[_POS] = sc.counts(axis.encoder - self.origin)
        live[_VEL] = 0 if axis.first else sc.counts((axis.encoder - axis.prev_encoder) / axis.dt)
        live[_TORQUE] = sc.force_units(axis.applied)
        live[_SAMPLE] = counter

    def _report(self, k: int) -> list[tuple[int, bytes]]:
        """The TPDOs of this SYNC (a ``stale`` fault repeats the last ones, a ``spike`` offsets
        the reported position)."""
        frames: list[tuple[int, bytes]] = []
        live, inj = self.live, self.sim.injector
        stale = inj is not None and inj.stale(self.node_id, k) and self.last_reports
        spike = inj.spike(self.node_id, k) if inj is not None else 0
        live[_SW] = self.statusword()
        for pdo in self._enabled_tpdos:
            if stale:
                data = self.last_reports.get(pdo.cob_id)
                if data is None:
                    continue
            else:
                get = pdo.getter
                values = list(get(live)) if get is not None else [live.get(index, 0) for index in pdo.indices]
                if spike:
                    for i, index in enumerate(pdo.indices):
                        if index == _POS:
                            values[i] = max(-2**31, min(2**31 - 1, values[i] + spike))
                data = pdo.struct.pack(*values)
                self.last_reports[pdo.cob_id] = data
            frames.append((pdo.cob_id, data))
        return frames
