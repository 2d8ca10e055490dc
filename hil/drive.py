"""Six simulated CiA 402 linear-actuator drives on a python-can bus, moving the simulated plant.

>>> sim = DriveSimulator(machine, settings, bus, plant=Plant(machine))
>>> sim.start_thread()      # answers NMT and SDO while the master configures the drives
>>> sim.stop_thread()
>>> sim.pump(); sim.tick()  # lockstep: handle the frames on the bus, then one drive cycle

Each drive is a canopen :class:`~canopen.LocalNode` with the object dictionary of
``hexapod_drive.eds`` (its SDO server answers the master's configuration) plus what canopen's
``LocalNode`` does not have and a drive needs:

- the CiA 402 state machine (:mod:`.cia402`), driven by the controlword from SDO or RPDO;
- cyclic synchronous position (0x6060 = 8): the RPDO received since the last SYNC is applied
  at the SYNC (target clamped to the software position limits 0x607D, bit 11 of the statusword
  while clamped); without a fresh RPDO the target is extrapolated at its last velocity and
  acceleration (no jerk), and after the setpoint time out 0x2103 (cycles) the drive faults
  (EMCY 0x8250) and stops on its quick-stop ramp;
- a position/velocity servo per drive, ``Q = Q_ff + kp (theta* - theta) + kd (dtheta* - dtheta)``
  with dtheta* the target's finite difference and dtheta the encoder's, saturated at the force
  limit, acting on the plant over the drive cycle (the plant is one for all six drives: the
  mechanism); the torque offset 0x60B2 is Q_ff;
- the following error window 0x6065 / time out 0x6066 (fault 0x8611);
- TPDO1 and TPDO2 on every SYNC (sampled at the SYNC: the encoder, quantised to counts of
  0x2100 pm, its finite-difference velocity, the force applied over the cycle that ended);
- heartbeat production every 0x1017 ms and consumption of the master's heartbeat (0x1016); a
  lost master heartbeat is a fault (EMCY 0x8130, abort connection option 0x6007 = 1);
- EMCY on every fault, with the error register 0x1001 and error code 0x603F;
- quick stop and fault reaction: a jerk-limited deceleration (ruckig, one DOF) from the target's
  current velocity and acceleration with the quick-stop deceleration 0x6085 and jerk 0x2102,
  clamped to the software limits; QUICK STOP ACTIVE then holds the position, FAULT engages the
  holding brake;
- a holding brake whenever the power stage is off: it holds the slider where it engaged (the
  static load at that pose from the plant's own model plus a stiff PD, i.e. a brake that does not
  slip below the force limit).

Time: one :meth:`DriveSimulator.tick` is one drive cycle. A drive that heard the cycle's SYNC
latches and reports; one that did not (frame lost) holds and stays silent; the plant advances
in either case (the drives' own clocks keep running).
"""

from __future__ import annotations

import math
import operator
import struct
import threading
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import can
import canopen
import numpy as np
from canopen.nmt import NmtSlave
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig

from hexapod.controller.sim import Plant, ServoGains
from hexapod.models import Machine

from .bus import frame
from .cia402 import StateMachine
from .faults import FaultInjector
from .protocol import (COB_NMT, COB_SYNC, EMCY, EMCY_BASE, ERROR_REGISTER, HEARTBEAT_BASE, MODE_CSP, RPDO1, RPDO1_BASE,
                       SDO_RX_BASE, SW_FOLLOWING_ERROR, SW_INTERNAL_LIMIT, DriveState, EmcyCode)
from .settings import HilSettings

__all__ = ["DriveSimulator", "SimulatedDrive", "eds_path"]


def eds_path() -> Path:
    """The drive's object dictionary, shipped with the package."""
    return Path(str(resources.files("hexapod.hil").joinpath("hexapod_drive.eds")))


_ENABLED = DriveState.OPERATION_ENABLED
_QUICK_STOP = DriveState.QUICK_STOP_ACTIVE
_FAULT_REACTION = DriveState.FAULT_REACTION_ACTIVE

_FORMATS = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h", (32, False): "I", (32, True): "i"}


class _SimulatedNmt(NmtSlave):
    """NMT slave whose heartbeat is produced on simulated time by :class:`DriveSimulator` (not by
    a python-can periodic task), and which re-boots on a reset command (boot-up, PRE-OPERATIONAL)."""

    def start_heartbeat(self, heartbeat_time_ms: int) -> None:
        self._heartbeat_time_ms = heartbeat_time_ms

    def stop_heartbeat(self) -> None:
        self._heartbeat_time_ms = 0

    def on_command(self, can_id: int, data: bytearray, timestamp: float) -> None:
        super().on_command(can_id, data, timestamp)
        if self._state == 0:  # reset node / reset communication: boot again
            self.network.send_message(HEARTBEAT_BASE + self.id, [0])
            self._state = 127


class _DriveNode(canopen.LocalNode):
    """canopen's LocalNode with :class:`_SimulatedNmt` in place of its NmtSlave."""

    def __init__(self, node_id: int, od: Any):
        super().__init__(node_id, od)
        # LocalNode registers its NmtSlave's 0x1017 hook, which starts a wall-clock periodic
        # task; the simulated drive paces its heartbeat itself, so that hook is replaced.
        self._write_callbacks.remove(self.nmt.on_write)
        self.nmt = _SimulatedNmt(self.id, self)
        self.add_write_callback(self.nmt.on_write)


class _Pdo:
    """A PDO layout read from the mapping object of the drive's own dictionary."""

    def __init__(self, node: _DriveNode, comm: int, mapping: int):
        raw = node.get_data(comm, 1)
        cob = struct.unpack("<I", raw)[0]
        self.enabled = not cob & (1 << 31)
        self.cob_id = cob & 0x7FF
        n = node.get_data(mapping, 0)[0]
        self.entries: list[tuple[int, int]] = []
        fmt = "<"
        for sub in range(1, n + 1):
            entry = struct.unpack("<I", node.get_data(mapping, sub))[0]
            index, subindex, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
            obj = node.object_dictionary[index]
            if not isinstance(obj, canopen.objectdictionary.ODVariable):
                obj = obj[subindex]
            signed = obj.data_type in canopen.objectdictionary.SIGNED_TYPES
            fmt += _FORMATS[(bits, signed)]
            self.entries.append((index, subindex))
        self.struct = struct.Struct(fmt)
        self.indices = tuple(index for index, _ in self.entries)
        """The mapped objects' indices, in order (the cyclic path packs from these)."""
        self.getter: Any = None
        """``operator.itemgetter`` of the indices from the drive's live values (set by the drive)."""


class _QuickStopRamp:
    """Jerk-limited deceleration of one axis to rest (ruckig, velocity control)."""

    def __init__(self, cycle: float, decel: float, jerk: float):
        self._otg = Ruckig(1, cycle)
        self._inp = InputParameter(1)
        self._out = OutputParameter(1)
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.max_velocity = [1e3]
        self._inp.max_acceleration = [decel]
        self._inp.max_jerk = [jerk]
        self._inp.target_velocity = [0.0]
        self._inp.target_acceleration = [0.0]

    def start(self, p: float, v: float, a: float) -> None:
        lim = self._inp.max_acceleration[0]
        self._inp.current_position = [p]
        self._inp.current_velocity = [v]
        self._inp.current_acceleration = [max(-lim, min(lim, a))]

    def step(self) -> tuple[float, float, bool]:
        result = self._otg.update(self._inp, self._out)
        if result not in (Result.Working, Result.Finished):
            raise RuntimeError(f"ruckig quick-stop ramp failed: {result}")
        p, v = self._out.new_position[0], self._out.new_velocity[0]
        self._out.pass_to_input(self._inp)
        return p, v, result == Result.Finished


@dataclass
class _Config:
    """What the drive reads from its dictionary when it goes OPERATIONAL (SI)."""

    scale: float
    rated_force: float
    mode: int
    fe_window: float
    fe_timeout: float
    limit_min: float
    limit_max: float
    qs_decel: float
    qs_jerk: float
    heartbeat_ms: int
    consumer_node: int
    consumer_ms: int
    sync_overflow: int
    setpoint_timeout: int


class SimulatedDrive:
    """One CiA 402 drive: object dictionary, state machine, CSP servo, reports."""

    LIVE = (0x6041, 0x6061, 0x6064, 0x606C, 0x6077, 0x603F, 0x1001, 0x2001)

    def __init__(self, node_id: int, leg: int, od: Any, sim: "DriveSimulator"):
        self.node_id = node_id
        self.leg = leg
        self.sim = sim
        self.node = _DriveNode(node_id, od)
        self.sm = StateMachine()
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.config: _Config | None = None
        self.rpdo: _Pdo | None = None
        self.tpdos: list[_Pdo] = []
        self.live: dict[int, int] = {i: 0 for i in self.LIVE}
        # cyclic state (SI)
        self.pending: bytes | None = None
        self.target = 0.0
        self.prev_target = 0.0
        self.prev_target_v = 0.0
        self.ff = 0.0
        self.encoder = math.nan
        self.prev_encoder = math.nan
        self.force = 0.0
        self.internal_limit = False
        self.following_error = False
        self._fe_cycles = 0
        self.ramp: _QuickStopRamp | None = None
        self.ramp_done = False
        self.brake_at: float | None = None
        self.brake_force = 0.0
        self.master_heartbeat: float | None = None
        self.last_reports: dict[int, bytes] = {}
        self.rpdo_missing = 0
        """Cycles in OPERATION ENABLED without a fresh RPDO."""
        self._missing = 0
        self._cw_noop: tuple[int, DriveState] | None = None
        self._rpdo_fast: tuple[int, Any] | None = None
        self._rpdo_pos = (-1, -1, -1)
        """(controlword, state) whose repetition is known to change nothing."""

    # -- dictionary hooks ----------------------------------------------------------------------
    def _on_read(self, index: int, subindex: int, od: Any) -> int | None:
        if index in self.live:
            if index == 0x6041:
                return self.statusword()
            if index == 0x6064 and self.config is None:  # before the first cycle: the encoder now
                return int(round(self.encoder / (self._u(0x2100, 0, "<I") * 1e-12)))
            return self.live[index]
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == 0x6040:
            (cw,) = struct.unpack("<H", bytes(data))
            self.controlword(cw, self.sim.t)
        elif index == 0x6060:
            mode = struct.unpack("<b", bytes(data))[0]
            self.live[0x6061] = mode if mode == MODE_CSP else self.live[0x6061]

    def _u(self, index: int, sub: int, fmt: str) -> Any:
        return struct.unpack(fmt, self.node.get_data(index, sub))[0]

    def load_configuration(self) -> None:
        """Read the configuration the master wrote (or the EDS defaults)."""
        scale = self._u(0x2100, 0, "<I") * 1e-12
        rated = self._u(0x6076, 0, "<I") * 1e-3
        consumer = self._u(0x1016, 1, "<I")
        self.config = _Config(
            scale=scale, rated_force=rated, mode=self._u(0x6060, 0, "<b"),
            fe_window=self._u(0x6065, 0, "<I") * scale, fe_timeout=self._u(0x6066, 0, "<H") * 1e-3,
            limit_min=self._u(0x607D, 1, "<i") * scale, limit_max=self._u(0x607D, 2, "<i") * scale,
            qs_decel=self._u(0x6085, 0, "<I") * scale, qs_jerk=self._u(0x2102, 0, "<f"),
            heartbeat_ms=self._u(0x1017, 0, "<H"), consumer_node=(consumer >> 16) & 0x7F, consumer_ms=consumer & 0xFFFF,
            sync_overflow=self._u(0x1019, 0, "<B"), setpoint_timeout=self._u(0x2103, 0, "<H"))
        self.rpdo = _Pdo(self.node, 0x1400, 0x1600)
        self.tpdos = [_Pdo(self.node, 0x1800, 0x1A00), _Pdo(self.node, 0x1801, 0x1A01)]
        self._enabled_tpdos = [pdo for pdo in self.tpdos if pdo.enabled]
        idx = self.rpdo.indices
        self._rpdo_pos = tuple(idx.index(i) if i in idx else -1 for i in (0x6040, 0x607A, 0x60B2))
        self._rpdo_fast = ((self.rpdo.struct.size, self.rpdo.struct.unpack) if idx == (0x6040, 0x607A, 0x60B2)
                           and self.rpdo.struct.format == RPDO1.format else None)
        for pdo in self.tpdos:
            # every mapped object is a live value: read them in one call (else one get each)
            pdo.getter = (operator.itemgetter(*pdo.indices) if len(pdo.indices) > 1
                          and all(i in self.live for i in pdo.indices) else None)
        self.ramp = _QuickStopRamp(self.sim.cycle, self.config.qs_decel, self.config.qs_jerk)
        hb = self.config.heartbeat_ms
        self.heartbeat_every = max(1, int(round(hb * 1e-3 / self.sim.cycle))) if hb > 0 else 0
        """Drive cycles between heartbeats (0: none)."""

    # -- state machine -------------------------------------------------------------------------
    def statusword(self) -> int:
        extra = (SW_FOLLOWING_ERROR if self.following_error else 0) | (SW_INTERNAL_LIMIT if self.internal_limit else 0)
        return self.sm.statusword(extra)

    def controlword(self, cw: int, t: float) -> None:
        self._cw_noop = None
        before, after = self.sm.controlword(cw)
        if before == after:
            self._cw_noop = (cw, after)
            return
        if after == DriveState.OPERATION_ENABLED and before != DriveState.QUICK_STOP_ACTIVE:
            if self.live[0x6061] != MODE_CSP:  # only CSP is implemented: refuse to enable
                self.sm.state = before
                return
            # entering OPERATION ENABLED: the target starts at the actual position, at rest
            self.target = self.prev_target = self.encoder
            self.prev_target_v = 0.0
        # the same controlword again in the state it led to changes nothing (every command's
        # target state is a fixed point of that command; a fault reset acts on a rising edge
        # only): the cyclic path skips it
        self._cw_noop = (cw, after)
        if before == DriveState.FAULT and after == DriveState.SWITCH_ON_DISABLED:
            self.live[0x603F] = 0
            self.live[0x1001] = 0
            self.sim.emcy(self, EmcyCode.ERROR_RESET, t)
        if after == DriveState.QUICK_STOP_ACTIVE:
            self._start_ramp()
        self.sim.record(t, "drive_state", self.node_id, f"{before.name} -> {after.name} (controlword 0x{cw:04X})")

    def fault(self, code: int, t: float, why: str) -> None:
        before = self.sm.fault()
        self.live[0x603F] = int(code)
        self.live[0x1001] = ERROR_REGISTER.get(code, 0x81)
        self.sim.emcy(self, code, t)
        if self.sm.state == DriveState.FAULT_REACTION_ACTIVE:
            self._start_ramp()
        self.sim.record(t, "drive_fault", self.node_id, f"{why}: EMCY 0x{code:04X}, {before.name} -> {self.sm.state.name}")
        self.sm.clear_fault_condition()  # the causes simulated here do not persist

    def _start_ramp(self) -> None:
        dt = self.sim.cycle
        v = (self.target - self.prev_target) / dt
        a = (v - self.prev_target_v) / dt
        self.ramp.start(self.target, v, a)
        self.ramp_done = False

    # -- one drive cycle -------------------------------------------------------------------------
    def cycle(self, k: int, t: float, sync: bool, counter: int, encoder: float, load: float | None) -> list[tuple[int, bytes]]:
        """One drive cycle at time t (the SYNC's): latch, react, sample, servo. Returns the frames
        to transmit (TPDOs if the SYNC was heard, EMCYs are sent by the simulator directly)."""
        cfg, sim, sm = self.config, self.sim, self.sm
        dt = sim.cycle
        operational = self.node.nmt.state == "OPERATIONAL"
        prev_encoder = self.encoder
        self.prev_encoder = prev_encoder
        self.encoder = encoder
        if operational and self.pending is not None:
            # the RPDO received since the last cycle is applied in this cycle (at its SYNC; a drive
            # that missed the SYNC applies it on its own clock, which keeps the cycle)
            data = self.pending
            self.pending = None
            fast = self._rpdo_fast
            if fast is not None and len(data) == fast[0]:
                # the layout of hil.protocol (controlword, target, torque offset): unpacked directly
                cw, counts, units = fast[1](data)
                target = counts * cfg.scale
                ff = units * cfg.rated_force / 1000.0
                self.live[0x6040] = cw
            else:
                cw, target, ff = self._decode_rpdo(data)
            self._missing = 0
            if self._cw_noop != (cw, sm.state):
                self.controlword(cw, t)
            if sm.state == _ENABLED:
                clamped = min(max(target, cfg.limit_min), cfg.limit_max)
                self.internal_limit = clamped != target
                self.prev_target_v = (self.target - self.prev_target) / dt
                self.prev_target, self.target = self.target, clamped
                self.ff = ff
        elif operational and sm.state == _ENABLED:
            # no setpoint this cycle: extrapolate the target at its last velocity and acceleration
            # (second differences held: no jerk); after 0x2103 cycles, fault (setpoint timeout)
            self.rpdo_missing += 1
            self._missing += 1
            step = self.target - self.prev_target
            accel_step = step - self.prev_target_v * dt
            self.prev_target_v = step / dt
            self.prev_target = self.target
            self.target = min(max(self.target + step + accel_step, cfg.limit_min), cfg.limit_max)
            if self._missing > cfg.setpoint_timeout:
                self._missing = 0
                self.fault(EmcyCode.RPDO_TIMEOUT, t, f"no setpoint (RPDO) for {cfg.setpoint_timeout + 1} cycles")
        else:
            self._hold_target()
        inj = sim.injector
        if inj is not None:
            code = inj.drive_fault(self.node_id, k)
            if code is not None:
                self.fault(code, t, "injected drive fault")
        if (self.master_heartbeat is not None and cfg.consumer_ms > 0
                and t - self.master_heartbeat > cfg.consumer_ms * 1e-3 + 1e-9):
            self.master_heartbeat = None  # report once; re-armed by the next heartbeat
            self.fault(EmcyCode.HEARTBEAT, t, f"master heartbeat (node {cfg.consumer_node}) not heard for {cfg.consumer_ms} ms")
        # quick stop / fault reaction ramp
        ramp_v = None
        state = sm.state
        if (state == _QUICK_STOP or state == _FAULT_REACTION) and not self.ramp_done:
            p, v, done = self.ramp.step()
            p = min(max(p, cfg.limit_min), cfg.limit_max)
            self.prev_target_v = (self.target - self.prev_target) / dt
            self.prev_target, self.target = self.target, p
            ramp_v = v
            if done:
                self.ramp_done = True
                sim.record(t, "quick_stop_at_rest", self.node_id, f"at {p:.6f} m in {sm.state.name}")
                sm.fault_reaction_done()
        # following error
        if sm.state == _ENABLED:
            above = abs(self.target - encoder) > cfg.fe_window
            self._fe_cycles = self._fe_cycles + 1 if above else 0
            self.following_error = above
            if above and self._fe_cycles * dt >= cfg.fe_timeout - 1e-12:
                self.fault(EmcyCode.FOLLOWING_ERROR, t,
                           f"following error {abs(self.target - encoder) * 1e3:.3f} mm > window {cfg.fe_window * 1e3:.3f} mm")
        # sample and report
        scale = cfg.scale
        first = prev_encoder != prev_encoder  # NaN before the first sample
        live = self.live
        live[0x6064] = int(round(encoder / scale))
        live[0x606C] = 0 if first else int(round((encoder - prev_encoder) / dt / scale))
        live[0x6077] = _force_units(self.force, cfg.rated_force)
        live[0x2001] = counter
        frames: list[tuple[int, bytes]] = []
        if sync and operational:
            stale = inj is not None and inj.stale(self.node_id, k) and self.last_reports
            spike = inj.spike(self.node_id, k) if inj is not None else 0
            live[0x6041] = self.statusword()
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
                            if index == 0x6064:
                                values[i] = max(-2**31, min(2**31 - 1, values[i] + spike))
                    data = pdo.struct.pack(*values)
                    self.last_reports[pdo.cob_id] = data
                frames.append((pdo.cob_id, data))
        # servo or brake: the force over [t, t + dt)
        v_enc = 0.0 if first else (encoder - prev_encoder) / dt
        limit = sim.force_limit
        state = sm.state
        if state == _ENABLED or state == _QUICK_STOP or state == _FAULT_REACTION:  # sm.torque_on
            self.brake_at = None
            g = sim.gains
            v_sp = ramp_v if ramp_v is not None else (self.target - self.prev_target) / dt
            if state == _QUICK_STOP and self.ramp_done:
                v_sp = 0.0
            F = self.ff + g.kp * (self.target - encoder) + g.kd * (v_sp - v_enc)
        else:
            if self.brake_at is None:
                self.brake_at = encoder
                self.brake_force = load if load is not None else 0.0
            F = self.brake_force + sim.brake_kp * (self.brake_at - encoder) - sim.brake_kd * v_enc
        self.force = min(max(F, -limit), limit)
        return frames

    def _hold_target(self) -> None:
        self.prev_target_v = (self.target - self.prev_target) / self.sim.cycle
        self.prev_target = self.target

    def _decode_rpdo(self, data: bytes) -> tuple[int, float, float]:
        pdo = self.rpdo
        if len(data) < pdo.struct.size:
            return self.live.get(0x6040, 0), self.target, self.ff
        values = pdo.struct.unpack_from(data)
        i_cw, i_target, i_ff = self._rpdo_pos
        cw = values[i_cw] if i_cw >= 0 else 0
        target = values[i_target] * self.config.scale if i_target >= 0 else self.target
        ff = values[i_ff] * self.config.rated_force / 1000.0 if i_ff >= 0 else self.ff
        self.live[0x6040] = cw
        return cw, target, ff


def _force_units(force: float, rated: float) -> int:
    u = int(round(force * 1000.0 / rated))
    return -32768 if u < -32768 else 32767 if u > 32767 else u


class DriveSimulator:
    """The simulated drives of one machine and the plant they move, on one bus handle."""


    def __init__(self, machine: Machine, settings: HilSettings, bus: can.BusABC, *, plant: Plant,
                 injector: FaultInjector | None = None, gains: ServoGains | None = None):
        self.machine = machine
        self.settings = settings
        self.bus = bus
        self.plant = plant
        self.injector = injector
        self.gains = ServoGains() if gains is None else gains
        self.brake_kp = 5.0 * self.gains.kp
        self.brake_kd = 2.0 * self.gains.kd
        self.cycle = float(machine.drive_cycle)
        self.force_limit = float(machine.limits.force)
        self.network = canopen.Network(bus)  # fed by pump(): no notifier thread of its own
        self.drives = []
        for leg, nid in enumerate(settings.node_ids):
            drive = SimulatedDrive(nid, leg, canopen.import_od(str(eds_path()), nid), self)
            self.network.add_node(drive.node)
            self.drives.append(drive)
        self._by_node = {d.node_id: d for d in self.drives}
        self._rpdo_cob = {RPDO1_BASE + d.node_id: d for d in self.drives}
        self._master_hb = HEARTBEAT_BASE + settings.master_node_id
        self.k = -1
        """Index of the last drive cycle (-1 before the first)."""
        self.t = 0.0
        self._sync_heard: dict[int, int] = {}
        self._delayed: list[tuple[int, int, int, bytes]] = []
        self.events: list[dict[str, Any]] = []
        """What happened in the drives (ground truth): faults, state changes, quick stops."""
        self.frames_sent: dict[int, int] = {d.node_id: 0 for d in self.drives}
        self.frames_received: dict[int, int] = {d.node_id: 0 for d in self.drives}
        self.history: dict[str, list[Any]] = {k: [] for k in ("t", "theta", "q", "target", "force", "state")}
        """Per drive cycle, at the sample: time, true actuator positions, pose, the drives'
        internal targets, the forces applied from then on, the CiA 402 states."""
        self._pending_forces: np.ndarray | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.error: BaseException | None = None
        self._started = False
        encoder = plant.measure()
        for d in self.drives:
            d.encoder = float(encoder[d.leg])

    # -- records ---------------------------------------------------------------------------------
    def record(self, t: float, kind: str, node: int | None, detail: str) -> None:
        self.events.append({"time": t, "kind": kind, "node": node, "detail": detail, "source": "drive"})

    def emcy(self, drive: SimulatedDrive, code: int, t: float) -> None:
        data = EMCY.pack(int(code), drive.live[0x1001], max(0, int(round(t * 1000))) & 0xFFFFFFFF, 0)
        self._transmit(drive.node_id, EMCY_BASE + drive.node_id, data)

    # -- receiving ---------------------------------------------------------------------------------
    def pump(self, timeout: float = 0.0) -> int:
        """Handle every frame waiting on the bus (the first one waited for up to ``timeout``);
        returns the number of SYNCs among them."""
        syncs = 0
        msg = self.bus.recv(timeout)
        while msg is not None:
            syncs += self._handle(msg)
            msg = self.bus.recv(0.0)
        return syncs

    def _handle(self, msg: can.Message) -> int:
        if msg.is_error_frame or msg.is_remote_frame:
            return 0
        cob, data = msg.arbitration_id, msg.data
        k = self.k + 1 if self._started else -1  # the cycle these frames are for (-1: set-up)
        inj = self.injector
        if cob == COB_SYNC:
            counter = data[0] if len(data) else 0
            for d in self.drives:
                if inj is None or not inj.lost_to(d.node_id, k):
                    self._sync_heard[d.node_id] = counter
                    self.frames_received[d.node_id] += 1
            return 1
        drive = self._rpdo_cob.get(cob)
        if drive is not None:
            if inj is None or not inj.lost_to(drive.node_id, k):
                drive.pending = bytes(data)
                self.frames_received[drive.node_id] += 1
            return 0
        if cob == self._master_hb:
            for d in self.drives:
                if inj is None or not inj.lost_to(d.node_id, k):
                    d.master_heartbeat = k * self.cycle if self._started else self.t
                    self.frames_received[d.node_id] += 1
            return 0
        if cob == COB_NMT:
            target = data[1] if len(data) > 1 else 0
            for d in self.drives:
                if target in (0, d.node_id) and (inj is None or not inj.lost_to(d.node_id, k)):
                    before = d.node.nmt.state
                    d.node.nmt.on_command(cob, data, msg.timestamp)
                    if d.node.nmt.state == "OPERATIONAL" and before != "OPERATIONAL":
                        d.load_configuration()
                        self._started = True
                        self.record(self.t, "nmt", d.node_id, f"{before} -> OPERATIONAL")
            return 0
        if SDO_RX_BASE < cob <= SDO_RX_BASE + 127:
            self.network.notify(cob, data, msg.timestamp)
        return 0

    # -- one drive cycle -----------------------------------------------------------------------------
    def tick(self, defer_plant: bool = False) -> None:
        """One drive cycle: the drives that heard its SYNC latch and report; the plant advances.
        ``defer_plant``: the plant's step over the cycle is left to :meth:`advance_plant`, which
        must run before the next tick (it does, first thing, if not called before)."""
        with self._lock:
            self.advance_plant()
            self.k += 1
            k = self.k
            self.t = t = k * self.cycle
            plant = self.plant
            encoder = plant.measure().tolist()
            theta, q = plant.theta, plant.q
            drives = self.drives
            load = None
            for d in drives:
                if d.brake_at is None and not d.sm.torque_on:
                    load = plant.model.num.gravity_compensation(q)["Q"].tolist()
                    break
            inj = self.injector
            send = self.bus.send
            sent = self.frames_sent
            heard = self._sync_heard
            forces, targets, states = [], [], []
            for d in drives:
                nid, leg = d.node_id, d.leg
                counter = heard.pop(nid, None)
                if d.config is None:
                    d.load_configuration()
                frames = d.cycle(k, t, counter is not None, counter or 0, encoder[leg], None if load is None else load[leg])
                if inj is None:
                    for cob, data in frames:
                        send(frame(cob, data))
                        sent[nid] += 1
                else:
                    for cob, data in frames:
                        self._transmit(nid, cob, data, tpdo=True)
                every = d.heartbeat_every
                if every and k % every == 0:
                    if inj is None or not inj.heartbeat_silent(nid, k):
                        self._transmit(nid, HEARTBEAT_BASE + nid, bytes([_NMT_CODE[d.node.nmt.state]]))
                forces.append(d.force)
                targets.append(d.target)
                states.append(d.sm.state)
            self._release_delayed(k)
            h = self.history
            forces_a = np.array(forces)
            h["t"].append(t)
            h["theta"].append(theta)
            h["q"].append(q)
            h["target"].append(np.array(targets))
            h["force"].append(forces_a)
            h["state"].append(np.array(states, dtype=np.int8))
            self._pending_forces = forces_a
            if not defer_plant:
                self.advance_plant()

    def advance_plant(self) -> None:
        """The plant's step over the last drive cycle with its forces, if not taken yet."""
        forces = self._pending_forces
        if forces is not None:
            self._pending_forces = None
            self.plant.step(forces)

    def _transmit(self, node: int, cob: int, data: bytes, tpdo: bool = False) -> None:
        inj, k = self.injector, self.k
        if inj is not None:
            if tpdo:
                d = inj.delay(node, k)
                if d:
                    self._delayed.append((k + d, node, cob, data))
                    return
            if inj.lost_from(node, k):
                return
        self._send(node, cob, data)

    def _send(self, node: int, cob: int, data: bytes) -> None:
        self.bus.send(frame(cob, data))
        self.frames_sent[node] += 1

    def _release_delayed(self, k: int) -> None:
        if not self._delayed:
            return
        keep = []
        for due, node, cob, data in self._delayed:
            if due <= k:
                if not self.injector.lost_from(node, k):
                    self._send(node, cob, data)
            else:
                keep.append((due, node, cob, data))
        self._delayed = keep

    def history_arrays(self) -> dict[str, np.ndarray]:
        """:attr:`history` as arrays (one row per drive cycle)."""
        return {k: np.array(v) for k, v in self.history.items()}

    # -- a thread of its own -------------------------------------------------------------------------
    def start_thread(self, ticking: bool = False) -> None:
        """Serve the bus from a background thread: answer NMT and SDO (set-up), and with
        ``ticking`` run one drive cycle per SYNC received (real time), free-running at the drive
        cycle when SYNCs stop coming after the first one."""
        if self._thread is not None:
            raise RuntimeError("the drive simulator already runs a thread")
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, args=(ticking,), name="hil-drives", daemon=True)
        self._thread.start()

    def stop_thread(self) -> None:
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=5.0)
        if self._thread.is_alive():
            raise RuntimeError("the drive simulator's thread did not stop")
        self._thread = None
        if self.error is not None:
            raise self.error

    def _serve(self, ticking: bool) -> None:
        import time

        try:
            last_tick = None
            while not self._stop.is_set():
                wait = 0.005 if last_tick is None or not ticking else max(0.0, last_tick + 1.5 * self.cycle - time.perf_counter())
                msg = self.bus.recv(min(wait, 0.005))
                syncs = 0
                while msg is not None:
                    syncs += self._handle(msg)
                    if syncs:
                        break
                    msg = self.bus.recv(0.0)
                if not ticking:
                    continue
                now = time.perf_counter()
                if syncs:
                    self.tick(defer_plant=True)
                    last_tick = now
                elif last_tick is not None and now - last_tick >= 1.5 * self.cycle:
                    self.tick(defer_plant=True)  # SYNC lost: the drives' clocks go on
                    last_tick += self.cycle
                elif self._pending_forces is not None:
                    # woken by the master's frames after this cycle's reports: now the plant
                    # moves through the cycle (the master has what it needs; the next sample
                    # comes at the next SYNC, and tick takes the step first if it is still due)
                    with self._lock:
                        self.advance_plant()
        except BaseException as err:  # reported by stop_thread
            self.error = err


_NMT_CODE = {"INITIALISING": 0x00, "STOPPED": 0x04, "OPERATIONAL": 0x05, "PRE-OPERATIONAL": 0x7F}
