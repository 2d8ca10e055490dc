"""The CAN link: the master, the bus and six CiA 402 drives (simulated in this process, or real).

>>> with CanLink.open(machine, settings, plant, faults, injector, clock, frame_log) as link:
...     loop = make_loop(link.theta0)          # the drives' positions read at set-up
...     run_cycles(loop, link, clock, supervisor, recorder)

One cycle k (t = k * cycle, the time of its SYNC): ``read`` has the master send SYNC (counter
k mod 0x1019 + 1) and, every heartbeat period, its heartbeat; the drives latch the RPDOs received
since the last SYNC, sample, send TPDO1/TPDO2 and drive the plant through the cycle (lockstep:
called here; real time: their own thread, on SYNC); the master reads the TPDOs (lockstep: all
waiting; real time: until all twelve are in or the receive window closes), heartbeats and EMCYs.
The reading has the six positions when all six TPDO1s are fresh (else None) and the forces of
the fresh TPDOs with the torque actual (without one mapped: the feed-forward last commanded).
``write`` sends each drive's RPDO (controlword, target, and the feed-forward if mapped).

Several buses (``hil.buses``) or CAN FD: the master's and the drives' sides are each a
:class:`~.bus.BusGroup` of one :class:`~.bus.ChannelBus` per bus; in lockstep on the wire model
every bus has its own wire, run to the same times, each carrying its SYNC and its drives' TPDOs.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import can
import numpy as np

from hexapod.controller.runtime import Clock, Reading
from hexapod.controller.sim import Plant
from hexapod.models import Machine

from .bus import BusGroup, ChannelBus, open_bus
from .protocol import COB_SYNC
from .wire import WireBus
from .drive import DriveSimulator
from .faultbus import BusOffBus, FaultInjector
from .faults import Fault
from .master import Cia402Master, FrameLog
from .settings import HilSettings
from .supervisor import Order

__all__ = ["CanLink"]


def _is_sync(msg: can.Message) -> bool:
    return msg.arbitration_id == COB_SYNC


class CanLink:
    """Master, bus and drives over CAN (module docstring)."""

    def __init__(self, master: Cia402Master, sim: DriveSimulator | None, settings: HilSettings, clock: Clock,
                 frame_log: FrameLog, theta0: np.ndarray, wire: list[tuple[WireBus, WireBus | None]] | None = None):
        self.master, self.sim, self.clock, self.frame_log = master, sim, clock, frame_log
        self.wire = wire
        """Per bus, the master's and the drives' handles on the wire model (None: another bus)."""
        self.wires = [mine.wire for mine, _ in wire] if wire else []
        """The wire model of each bus."""
        nodes = settings.bus_nodes
        self._bus_tpdos = [frozenset(cob for cob in master.tpdo_cobs if cob & 0x7F in nodes[i]) for i in range(len(self.wires))]
        """Per bus, the COB-IDs of the TPDOs it carries in a cycle."""
        self._tpdo_cobs = frozenset(master.tpdo_cobs)
        self._t = 0.0
        self.theta0 = theta0
        """The drives' positions read at set-up, m."""
        self.realtime, self.scaling = clock.realtime, master.scaling
        self.overflow, self.window = settings.sync_overflow, settings.receive_window * clock.cycle
        self.Q_applied, self.last_theta = np.zeros(6), np.full(6, np.nan)

    @classmethod
    @contextmanager
    def open(cls, machine: Machine, settings: HilSettings, plant: Plant | None, faults: Sequence[Fault],
             injector: FaultInjector | None, clock: Clock, frame_log: FrameLog,
             check_start: Callable[[np.ndarray], list[str]] | None = None) -> Iterator[CanLink]:
        """Open the buses, start the simulated drives (``settings.drives == "simulated"``), set the
        drives up through the master (``check_start``: :meth:`Cia402Master.setup`); closes
        everything on exit."""
        cycle = float(machine.drive_cycle)
        per_bus = settings.buses_kwargs()
        # the wire model runs on HIL time (lockstep); in real time its Python event loop would be
        # the bottleneck of the cycle, and python-can's virtual bus is used
        wired = settings.interface == "virtual" and settings.wire and not clock.realtime
        grouped = len(per_bus) > 1 or settings.fd  # one ChannelBus per bus (FD framing, routing)
        pairs: list[list[WireBus]] = [[] for _ in per_bus]
        opened_buses: list[can.BusABC] = []
        off: dict[int, float] = {}
        """Per bus index: when the master's controller of that bus goes bus-off (the fault's bus,
        default the first), half a cycle before the fault's time (the cycle at ``at`` finds it off)."""
        for f in faults:
            if f.kind == "bus-off":
                i = (f.bus or 1) - 1
                off[i] = min(off.get(i, f.at), f.at)

        def opened(i: int, per_node: bool) -> can.BusABC:
            kwargs = per_bus[i]
            if not wired:
                b = open_bus(kwargs)
            else:
                b = WireBus(kwargs["channel"], settings.bitrate, settings.tx_queue, per_node=per_node,
                            data_bitrate=settings.data_bitrate if settings.fd else None)
                pairs[i].append(b)
            opened_buses.append(b)
            if not per_node and i in off:  # the master's handle of a bus that goes bus-off
                b = BusOffBus(b, off[i] - 0.5 * cycle, clock.now)
            return b

        def side(per_node: bool) -> can.BusABC:
            if not grouped:
                return opened(0, per_node)
            return BusGroup([ChannelBus(opened(i, per_node), nodes, i, settings.fd)
                             for i, nodes in enumerate(settings.bus_nodes)])

        drive_bus = sim = bus = None
        try:
            bus = side(False)
            if settings.drives == "simulated":
                drive_bus = side(True)
                sim = DriveSimulator(machine, settings, drive_bus, plant=plant, injector=injector)
                sim.start_thread()
            master = Cia402Master(settings, machine.limits, cycle, bus, frame_log=frame_log, clock=clock.now)
            if wired:
                master.stamp = pairs[0][0].now  # the wire's clock stamps the frames (every wire runs to the same times)
            with master.receiving():
                theta0 = master.setup(check_start)
            if sim is not None:
                sim.stop_thread()
            yield cls(master, sim, settings, clock, frame_log, theta0,
                      [(p[0], p[1] if len(p) > 1 else None) for p in pairs] if wired else None)
        finally:
            frame_log.start_cyclic()  # a set-up that failed leaves its frames in the log too
            try:
                if sim is not None:
                    sim.stop_thread()
            finally:
                for b in (bus, drive_bus, *opened_buses):
                    if b is not None:
                        b.shutdown()

    def start(self) -> None:
        if self.realtime:
            self.frame_log.defer()  # the CAN log is written in each cycle's idle time
        else:
            for wire in self.wires:
                wire.rebase(0.0)  # lockstep: the wire runs on HIL time from the first SYNC
        self.master.start()

    def read(self, k: int, t: float) -> Reading:
        master, sim, clock = self.master, self.sim, self.clock
        self.frame_log.set_time(clock.stamp)
        self._t = t
        if not self.realtime:
            for wire in self.wires:
                wire.run(t)  # what the last cycle queued, carried up to this SYNC
        master.begin_cycle(k, k % self.overflow + 1)
        if self.realtime:
            master.collect(deadline=clock.started + self.window)
        elif self.wire is not None:
            self._wired_cycle(t)
        else:
            if sim is not None:
                sim.pump()
                sim.tick()
            master.collect()
        f1, f2 = master.fresh()
        master.account((f1, f2))
        Q, force, torque = self.Q_applied, self.scaling.force, master.torque
        if master.has_torque:
            for leg in range(6):
                if f2[leg]:
                    Q[leg] = force(torque[leg])
        theta = None
        if all(f1):
            theta = self.last_theta = np.array([self.scaling.position(p) for p in master.position])
        return Reading(theta, Q.copy(), self.last_theta, (f1, f2))

    def _wired_cycle(self, t: float) -> None:
        """Lockstep on the wire model: the SYNC reaches the drives when the bus carries it (after
        what was queued before it), the drives answer then, the master reads what has arrived
        when every TPDO is in or the receive window closes. Several buses: each bus carries its
        SYNC and its drives' TPDOs on its own wire, on its own time."""
        master, sim, wires = self.master, self.sim, self.wires
        if sim is not None and self.wire[0][1] is not None:
            for wire in wires:
                wire.run(t + self.clock.cycle, until=_is_sync)
            sim.pump()
            sim.tick()
        for wire, expected in zip(wires, self._bus_tpdos):
            seen: set[int] = set()

            def all_in(msg: can.Message, expected: frozenset[int] = expected, seen: set[int] = seen) -> bool:
                cob = msg.arbitration_id
                if cob in expected:
                    seen.add(cob)
                return len(seen) == len(expected)

            wire.run(t + self.window, until=all_in)
        master.collect()

    def write(self, order: Order) -> np.ndarray:
        if order.send:
            self.master.send_setpoints(order.controlword, order.theta, order.Q_ff)
            if not self.master.has_torque:  # no torque actual mapped: the estimator's force is the command's
                self.Q_applied[:] = order.Q_ff
        if not self.realtime:
            for wire in self.wires:
                wire.run(self._t + self.clock.cycle)  # the RPDOs on the wire until the next SYNC
        return self.Q_applied.copy()

    def pose(self) -> np.ndarray | None:
        """The simulated plant's pose of the drives' last cycle (None with real drives)."""
        sim = self.sim
        if sim is None or not sim.history["q"]:
            return None
        return sim.history["q"][-1]

    def finish(self) -> None:
        self.master.shutdown()
        if not self.realtime:
            for wire in self.wires:
                wire.run(self._t + 2 * self.clock.cycle)  # the last frames (quick stop, NMT) carried
        self.frame_log.flush()
