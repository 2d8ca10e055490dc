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


class DriveSimulator:
    """The simulated drives of one machine and the plant they move, on one bus handle."""

    def __init__(self, machine: Machine, settings: HilSettings, bus: can.BusABC, *, plant: Plant,
                 injector: FaultInjector | None = None, gains: ServoGains | None = None,
                 eds: str | Path | Sequence[str | Path] | None = None, incremental: bool = False):
        """``eds``: the drives' object dictionary (EDS/DCF; one for all or one per leg), default the
        settings' (:meth:`HilSettings.eds_of`); ``incremental``: encoders that count from where the
        drives powered up until homed."""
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
        self.drives = []
        for leg, nid in enumerate(settings.node_ids):
            axis = Axis(self.cycle, gains, float(machine.limits.force), float(encoder[leg]))
            path = settings.eds_of(leg) if eds is None else Path(eds) if isinstance(eds, (str, Path)) else Path(eds[leg])
            drive = SimulatedDrive(nid, leg, load_description(path, nid), self, axis)
            if incremental:
                drive.make_incremental()
            self.network.add_node(drive.node)
            self.drives.append(drive)
        self._rpdo_cob = {RPDO1_BASE + d.node_id: d for d in self.drives}
        self._master_hb = HEARTBEAT_BASE + settings.master_node_id
        self.k = -1
        """Index of the last drive cycle (-1 before the first)."""
        self.t = 0.0
        self._sync_heard: dict[int, int] = {}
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
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.error: BaseException | None = None
        self._started = False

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
        those up to the first SYNC; returns the number of SYNCs among them."""
        syncs = 0
        msg = self.bus.recv(timeout)
        while msg is not None:
            syncs += self._handle(msg)
            if until_sync and syncs:
                break
            msg = self.bus.recv(0.0)
        return syncs

    def _handle(self, msg: can.Message) -> int:
        if msg.is_error_frame or msg.is_remote_frame:
            return 0
        cob, data = msg.arbitration_id, msg.data
        lost = _NOBODY if self._faulty is None else self._faulty.lost_by
        if cob == COB_SYNC:
            counter = data[0] if len(data) else 0
            for d in self.drives:
                if d.node_id not in lost:
                    self._sync_heard[d.node_id] = counter
                    self.frames_received[d.node_id] += 1
            return 1
        drive = self._rpdo_cob.get(cob)
        if drive is not None:
            drive.pending = bytes(data)
            self.frames_received[drive.node_id] += 1
            return 0
        if cob == self._master_hb:
            for d in self.drives:
                if d.node_id not in lost:
                    d.master_heartbeat = (self.k + 1) * self.cycle if self._started else self.t
                    self.frames_received[d.node_id] += 1
            return 0
        if cob == COB_NMT:
            target = data[1] if len(data) > 1 else 0
            for d in self.drives:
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
            forces, targets, states = [], [], []
            for d in drives:
                nid, leg = d.node_id, d.leg
                counter = heard.pop(nid, None)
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

    def advance_plant(self) -> None:
        """The plant's step over the last drive cycle with its forces, if not taken yet."""
        forces = self._pending_forces
        if forces is None:
            return
        self._pending_forces = None
        n = self.substeps
        if n == 1:
            self.plant.step(forces)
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
        self.history["force"][-1] = mean

    def _send(self, node: int, cob: int, data: bytes) -> None:
        try:
            self.bus.send(frame(cob, data))
        except can.CanOperationError:  # transmit queue full: lost
            self.tx_lost[node] += 1
            return
        self._sent[node] += 1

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
        try:
            last_tick = None
            while not self._stop.is_set():
                wait = 0.005 if last_tick is None or not ticking else max(0.0, last_tick + 1.5 * self.cycle - time.perf_counter())
                syncs = self.pump(min(wait, 0.005), until_sync=True)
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

