"""Six simulated CiA 402 drives on a python-can bus, moving the simulated plant.

>>> sim = DriveSimulator(machine, settings, bus, plant=Plant(machine))
>>> sim.start_thread()      # answers NMT and SDO while the master configures the drives
>>> sim.stop_thread()
>>> sim.pump(); sim.tick()  # lockstep: handle the frames on the bus, then one drive cycle

The simulator routes the frames it receives to its drives (:mod:`.node`), runs their cycles,
sends what they transmit, produces their heartbeats every 0x1017 ms on simulated time, steps the
plant (one for all six drives: the mechanism) with their forces and keeps the history. With an
injector its bus handle is wrapped in a :class:`~.faultbus.FaultyBus` (the line faults).

Time: one :meth:`DriveSimulator.tick` is one drive cycle. A drive that heard the cycle's SYNC
latches and reports; one that did not (frame lost) holds and stays silent; the plant advances
in either case (the drives' own clocks keep running).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
import canopen
import numpy as np

from hexapod.controller.sim import Plant, ServoGains
from hexapod.models import Machine

from .bus import frame
from .faultbus import FaultInjector, FaultyBus
from .node import SimulatedDrive
from .description import load_description
from .protocol import COB_NMT, COB_SYNC, EMCY, EMCY_BASE, HEARTBEAT_BASE, OD, RPDO1_BASE, SDO_RX_BASE, NmtState
from .servo import Axis
from .settings import HilSettings

__all__ = ["DriveSimulator", "SimulatedDrive"]

_NOBODY: frozenset[int] = frozenset()


def _on_wire(bus: can.BusABC) -> bool:
    """The bus (or every bus of a group) is the wire model, whose time stamps are HIL time."""
    from .wire import WireBus

    members = getattr(bus, "members", None)
    if members:
        return all(_on_wire(b) for b in members)
    inner = getattr(bus, "_inner", None)
    return isinstance(bus, WireBus) or (inner is not None and _on_wire(inner))


OWN_CYCLES_KEPT = 8
"""Cycles run on the drives' own clock whose reports are kept for their late SYNCs."""


class DriveSimulator:
    """The simulated drives of one machine and the plant they move, on one bus handle."""

    SWITCH_INSET = 0.005
    """Where the simulated limit switches sit by default: this far inside each end of the stroke
    (m), so that a homed pose is a valid start pose and a search braking from its speed stops before
    the mechanical end (the stroke's end)."""

    def __init__(self, machine: Machine, settings: HilSettings, bus: can.BusABC, *, plant: Plant,
                 injector: FaultInjector | None = None, gains: ServoGains | None = None,
                 eds: str | Path | Sequence[str | Path] | None = None, incremental: bool | None = None,
                 switches: tuple[float | None, float | None] | None = None):
        """``eds``: the drives' object dictionary (EDS/DCF; one for all or one per leg), default the
        settings' (:meth:`HilSettings.eds_of`); ``incremental``: encoders that count from where the
        drives powered up until homed (None: ``settings.encoders == "incremental"``);
        ``switches``: where each drive's negative and positive limit switch become active, m of
        actuator position (None for a missing one; default :attr:`SWITCH_INSET` inside each end of
        the stroke; the stroke's ends are the mechanical travel)."""
        self.plant = plant
        self.injector = injector
        gains = ServoGains() if gains is None else gains
        self.cycle = float(machine.drive_cycle)
        self.substeps = gains.substeps(self.cycle)
        """Servo periods of the drives per drive cycle (:attr:`ServoGains.period`)."""
        self.network = canopen.Network(bus)  # fed by pump(): no notifier thread of its own
        self.frame_cycle = -1
        """The drive cycle the frames on the bus belong to: k during tick k, the next one between
        ticks, -1 before NMT start (set-up, which faults never touch)."""
        self.bus: can.BusABC = bus
        """The drives' handle: canopen's SDO answers and boot-ups bypass the FaultyBus, if any."""
        self._faulty: FaultyBus | None = None
        if injector is not None:
            self.bus = self._faulty = FaultyBus(bus, injector, settings.node_ids, settings.master_node_id,
                                                lambda: self.frame_cycle)
        encoder = plant.measure()
        if incremental is None:
            incremental = settings.encoders == "incremental"
        lim = machine.limits
        if switches is None:
            switches = (float(lim.stroke_min) + self.SWITCH_INSET, float(lim.stroke_max) - self.SWITCH_INSET)
        theta = plant.theta
        # the static load's function built now, not in the drives' thread where its first call
        # (compiled on a cold cache) would hold up the SDO answers of the set-up
        plant.model.num.gravity_compensation(plant.q)
        self.drives = []
        for leg, nid in enumerate(settings.node_ids):
            axis = Axis(self.cycle, gains, float(machine.limits.force), float(encoder[leg]))
            path = settings.eds_of(leg) if eds is None else Path(eds) if isinstance(eds, (str, Path)) else Path(eds[leg])
            drive = SimulatedDrive(nid, leg, load_description(path, nid), self, axis)
            drive.limit_switches = switches
            drive.travel = (float(lim.stroke_min), float(lim.stroke_max))
            drive.true_position = float(theta[leg])
            if incremental:
                drive.make_incremental()
            self.network.add_node(drive.node)
            self.drives.append(drive)
        self._rpdo_cob = {RPDO1_BASE + d.node_id: d for d in self.drives}
        members = getattr(bus, "members", None)
        self._on_bus: dict[int, list[SimulatedDrive]] | None = None
        """Several buses (a BusGroup): per bus index, the drives on it (a broadcast received on a
        bus, its ``channel``, is heard by those only); None: one bus, every drive hears it."""
        if members is not None and len(members) > 1:
            self._on_bus = {m.index: [d for d in self.drives if d.node_id in m.nodes] for m in members}
        self.buses = 1 if self._on_bus is None else len(self._on_bus)
        self._ticked: int | None = None
        """Several buses: the SYNC counter of the last cycle ticked (a bus's SYNC of that cycle
        arriving after the tick is too late for it: its drives miss that cycle's SYNC)."""
        self._master_hb = HEARTBEAT_BASE + settings.master_node_id
        self.k = -1
        """Index of the last drive cycle (-1 before the first)."""
        self.t = 0.0
        self._sync_heard: dict[int, int] = {}
        self._sync_counter: int | None = None
        """The counter of the last SYNC received (None: a SYNC without one)."""
        self._overflow = int(settings.sync_overflow)
        self.syncs_passed = 0
        """SYNCs that came for a cycle the drives had already run on their own clock (real time: a
        master's cycle late by more than half a cycle): answered with that cycle's sample, kept
        when they ran it."""
        self._own_cycles: dict[int, dict[int, list[tuple[int, bytes]]]] = {}
        """Per SYNC counter, the TPDOs of a cycle the drives ran on their own clock."""
        self.events: list[dict[str, Any]] = []
        """What happened in the drives (ground truth): faults, state changes, quick stops."""
        self._sent: dict[int, int] = {d.node_id: 0 for d in self.drives}
        self.tx_lost: dict[int, int] = {d.node_id: 0 for d in self.drives}
        """Frames each drive could not queue (its transmit queue was full: the wire model)."""
        self.frames_received: dict[int, int] = {d.node_id: 0 for d in self.drives}
        self.history: dict[str, list[Any]] = {k: [] for k in ("t", "theta", "q", "target", "force", "state")}
        """Per drive cycle, at the sample: time, true actuator positions, pose, the drives'
        internal targets, the forces applied over the cycle (their mean over its servo periods),
        the CiA 402 states."""
        self._pending_forces: np.ndarray | None = None
        self._setup_forces = False
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.error: BaseException | None = None
        self._started = False
        self.timed = _on_wire(bus)
        """The frames' time stamps are on the bus's own clock (the wire model; real time sets it
        too): the synchronous window 0x1007 is judged by them."""

    @property
    def frames_sent(self) -> dict[int, int]:
        """Frames each drive put on the bus (lost ones not counted)."""
        return self._sent if self._faulty is None else self._faulty.sent

    # -- records ---------------------------------------------------------------------------------
    def record(self, t: float, kind: str, node: int | None, detail: str) -> None:
        self.events.append({"time": t, "kind": kind, "node": node, "detail": detail, "source": "drive"})

    def emcy(self, drive: SimulatedDrive, code: int, t: float) -> None:
        data = EMCY.pack(int(code), drive.live[OD.ERROR_REGISTER], max(0, int(round(t * 1000))) & 0xFFFFFFFF, 0)
        self._send(drive.node_id, EMCY_BASE + drive.node_id, data)

    # -- receiving ---------------------------------------------------------------------------------
    def pump(self, timeout: float = 0.0, until_sync: bool = False) -> int:
        """Handle every frame waiting on the bus (the first one waited for up to ``timeout``), or
        those up to the first SYNC; returns the number of SYNCs among them. Several buses: up to
        the SYNC of every bus (the master sends them together, one per bus), waiting for the
        others up to a tenth of the drive cycle after the first (a bus whose SYNC does not come,
        bus-off, does not hold the drives of the others back longer)."""
        syncs = 0
        msg = self.bus.recv(timeout)
        while msg is not None:
            syncs += self._handle(msg)
            if until_sync and syncs:
                if syncs >= self.buses:
                    break
                msg = self.bus.recv(0.0)
                if msg is None:  # the other buses' SYNCs: waited for up to a tenth of the cycle
                    msg = self.bus.recv(0.1 * self.cycle)
                continue
            msg = self.bus.recv(0.0)
        return syncs

    def _handle(self, msg: can.Message) -> int:
        if msg.is_error_frame or msg.is_remote_frame:
            return 0
        cob, data = msg.arbitration_id, msg.data
        lost = _NOBODY if self._faulty is None else self._faulty.lost_by
        hearers = self.drives if self._on_bus is None else self._on_bus.get(msg.channel, self.drives)
        if cob == COB_SYNC:
            counter = data[0] if len(data) else 0
            if counter == self._ticked and self._on_bus is not None:
                return 0  # a SYNC of the cycle already ticked, later than the others (a stalled sender)
            self._sync_counter = data[0] if len(data) else None
            for d in hearers:
                if d.node_id not in lost:
                    self._sync_heard[d.node_id] = counter
                    self.frames_received[d.node_id] += 1
                    d.sync_stamp = msg.timestamp
            return 1
        drive = self._rpdo_cob.get(cob)
        if drive is not None:
            self.frames_received[drive.node_id] += 1
            window = drive.sync_window
            if window and self.timed and msg.timestamp > drive.sync_stamp + window:
                drive.outside_window += 1  # CiA 301: a synchronous RPDO after the window is discarded until the next SYNC
                return 0
            drive.pending = bytes(data)
            return 0
        if cob == self._master_hb:
            for d in hearers:
                if d.node_id not in lost:
                    d.master_heartbeat = (self.k + 1) * self.cycle if self._started else self.t
                    self.frames_received[d.node_id] += 1
            return 0
        if cob == COB_NMT:
            target = data[1] if len(data) > 1 else 0
            for d in hearers:
                if target in (0, d.node_id) and d.node_id not in lost:
                    if d.ignore_resets and data and data[0] in (0x81, 0x82):  # still powering up: deaf to it
                        d.ignore_resets -= 1
                        continue
                    before = d.node.nmt.state
                    d.node.nmt.on_command(cob, data, msg.timestamp)
                    if d.node.nmt.state == "OPERATIONAL" and before != "OPERATIONAL":
                        d.load_configuration()
                        self._started = True
                        self.frame_cycle = self.k + 1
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
            self.frame_cycle = k = self.k
            self.t = t = k * self.cycle
            plant = self.plant
            encoder = plant.measure().tolist()
            theta, q = plant.theta, plant.q
            drives = self.drives
            load = None
            for d in drives:
                if d.axis.brake_at is None and not d.sm.torque_on:
                    load = plant.model.num.gravity_compensation(q)["Q"].tolist()
                    break
            send, sent = self.bus.send, self._sent
            heard = self._sync_heard
            if self._on_bus is not None:
                self._ticked = next(iter(heard.values()), None)
            forces, targets, states = [], [], []
            for d in drives:
                nid, leg = d.node_id, d.leg
                counter = heard.pop(nid, None)
                d.true_position = theta[leg]  # the switches of 0x60FD act on the true slider
                if d.config is None:
                    d.load_configuration()
                for cob, data in d.cycle(k, t, counter is not None, counter or 0, encoder[leg], None if load is None else load[leg]):
                    try:
                        send(frame(cob, data))
                    except can.CanOperationError:  # the drive's transmit queue is full: the frame is lost
                        self.tx_lost[nid] += 1
                        continue
                    sent[nid] += 1
                every = d.heartbeat_every
                if every and k % every == 0:
                    self._send(nid, HEARTBEAT_BASE + nid, bytes([NmtState.of(d.node.nmt.state)]))
                forces.append(d.axis.force)
                targets.append(d.axis.target)
                states.append(d.sm.state)
            if self._faulty is not None:
                self._faulty.end_cycle(k)
            self.frame_cycle = k + 1 if self._started else -1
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

    def setup_tick(self) -> None:
        """One drive cycle before NMT start, on the drives' own clock (a drive homing on a limit
        switch moves the plant): no SYNC, no PDOs, no history; the plant advances with the forces."""
        with self._lock:
            plant = self.plant
            encoder, theta = plant.measure().tolist(), plant.theta.tolist()
            load = plant.model.num.gravity_compensation(plant.q)["Q"].tolist()
            self._pending_forces = np.array([d.setup_cycle(encoder[d.leg], theta[d.leg], load[d.leg]) for d in self.drives])
            self._setup_forces = True
            self.advance_plant()

    @property
    def homing(self) -> bool:
        """A drive is homing on a switch (the drives' clocks run during set-up)."""
        return any(d.homing_active for d in self.drives)

    def advance_plant(self) -> None:
        """The plant's step over the last drive cycle with its forces, if not taken yet."""
        forces = self._pending_forces
        if forces is None:
            return
        self._pending_forces = None
        n = self.substeps
        if n == 1:
            self.plant.step(forces)
            self._setup_forces = False
            return
        # the drives' servo periods within the cycle: each reads its encoder and sets its force
        plant, axes, dt = self.plant, [d.axis for d in self.drives], self.cycle / n
        total = forces.copy()
        plant.step(forces, dt)
        for j in range(2, n + 1):
            encoder = plant.measure().tolist()
            forces = np.array([axis.substep(j, encoder[leg]) for leg, axis in enumerate(axes)])
            plant.step(forces, dt)
            total += forces
        mean = total / n
        for leg, axis in enumerate(axes):
            axis.applied = float(mean[leg])
        if self._setup_forces:  # a set-up cycle keeps no history
            self._setup_forces = False
            return
        self.history["force"][-1] = mean

    def _send(self, node: int, cob: int, data: bytes) -> None:
        try:
            self.bus.send(frame(cob, data))
        except can.CanOperationError:  # transmit queue full: lost
            self.tx_lost[node] += 1
            return
        self._sent[node] += 1

    def keep_own_cycle(self, counter: int) -> None:
        """A cycle run on the drives' own clock (no SYNC yet): its TPDOs kept under the SYNC
        counter it stands for (the last :data:`OWN_CYCLES_KEPT`), for the SYNC if it comes late."""
        with self._lock:
            own = self._own_cycles
            own[counter] = {d.node_id: d.late_report(self.k, counter) for d in self.drives}
            while len(own) > OWN_CYCLES_KEPT:
                own.pop(next(iter(own)))

    def report_late(self, counter: int) -> None:
        """The TPDOs of the cycle a late SYNC (``counter``) stands for, sampled when the drives ran
        it on their own clock (no new sample, no servo step); nothing if it is not kept."""
        with self._lock:
            reports = self._own_cycles.pop(counter, None)
            if reports is None:
                return
            heard, send, sent = self._sync_heard, self.bus.send, self._sent
            for d in self.drives:
                if d.node_id not in heard:
                    continue
                for cob, data in reports[d.node_id]:
                    try:
                        send(frame(cob, data))
                    except can.CanOperationError:  # the drive's transmit queue is full: the frame is lost
                        self.tx_lost[d.node_id] += 1
                        continue
                    sent[d.node_id] += 1

    def history_arrays(self) -> dict[str, np.ndarray]:
        """:attr:`history` as arrays (one row per drive cycle)."""
        return {k: np.array(v) for k, v in self.history.items()}

    def take_history(self, keep_last: bool = True) -> dict[str, np.ndarray] | None:
        """The cycles of :attr:`history` as arrays, no longer kept (a streamed run takes them as
        it goes): all but the last with ``keep_last`` (its force is the cycle's mean only once
        the plant has stepped through it, and the link reads its pose); None when there are none."""
        with self._lock:
            h = self.history
            n = len(h["t"]) - (1 if keep_last else 0)
            if n <= 0:
                return None
            out = {k: v[:n] for k, v in h.items()}
            for v in h.values():
                del v[:n]
        return {k: np.array(v) for k, v in out.items()}

    # -- a thread of its own -------------------------------------------------------------------------
    def start_thread(self, ticking: bool = False) -> None:
        """Serve the bus from a background thread: answer NMT and SDO (set-up), and with
        ``ticking`` run one drive cycle per SYNC received (real time), free-running at the drive
        cycle when SYNCs stop coming after the first one."""
        if self._thread is not None:
            raise RuntimeError("the drive simulator already runs a thread")
        if ticking:
            self.timed = True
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

    def _passed(self, counter: int, slot: int) -> bool:
        """A SYNC with ``counter`` belongs to the cycle whose counter is ``slot`` or to one before
        it (the counter runs 1..overflow, 0x1019)."""
        ahead = (counter - slot) % self._overflow
        return ahead == 0 or ahead > self._overflow // 2

    def _serve(self, ticking: bool) -> None:
        try:
            last_tick = None
            slot: int | None = None  # the SYNC counter of the cycle the drives ran last
            setup_due: float | None = None
            while not self._stop.is_set():
                if not ticking and self.homing:  # set-up: a drive homes on its own clock, at the drive cycle
                    now = time.perf_counter()
                    if setup_due is None or now - setup_due > 10 * self.cycle:
                        setup_due = now  # (re)start the clock: a late thread does not catch up in a burst
                    if now >= setup_due:
                        self.setup_tick()
                        setup_due += self.cycle
                    self.pump(max(0.0, min(setup_due - time.perf_counter(), 0.005)))
                    continue
                setup_due = None
                wait = 0.005 if last_tick is None or not ticking else max(0.0, last_tick + 1.5 * self.cycle - time.perf_counter())
                syncs = self.pump(min(wait, 0.005), until_sync=True)
                if not ticking:
                    continue
                now = time.perf_counter()
                if syncs:
                    counter = self._sync_counter
                    if slot is not None and counter is not None and self._passed(counter, slot):
                        # the SYNC of a cycle the drives already ran on their own clock (the master
                        # was late): no second plant step for it; answered with that cycle's
                        # sample, the SYNCs after the master caught up are in step
                        self.syncs_passed += 1
                        self.report_late(counter)
                        self._sync_heard.clear()
                        continue
                    self.tick(defer_plant=True)
                    last_tick, slot = now, counter
                    self._own_cycles.clear()
                elif last_tick is not None and now - last_tick >= 1.5 * self.cycle:
                    self.tick(defer_plant=True)  # SYNC lost: the drives' clocks go on
                    last_tick += self.cycle
                    slot = None if slot is None else slot % self._overflow + 1
                    if slot is not None:
                        self.keep_own_cycle(slot)
                elif self._pending_forces is not None:
                    # woken by the master's frames after this cycle's reports: now the plant
                    # moves through the cycle (the master has what it needs; the next sample
                    # comes at the next SYNC, and tick takes the step first if it is still due)
                    with self._lock:
                        self.advance_plant()
        except BaseException as err:  # reported by stop_thread
            self.error = err

