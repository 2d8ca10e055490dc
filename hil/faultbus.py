"""What the injected faults do: :class:`FaultInjector` decides frame by frame and cycle by cycle;
:class:`FaultyBus` applies the line faults on the simulated drives' bus handle and
:class:`BusOffBus` takes the master's handle off the bus, both python-can bus decorators (``send``
and ``_recv_internal``); ``drive-fault``, ``spike`` and ``stale`` act inside a drive (:mod:`.node`).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from .bus import frame
from .protocol import COB_NMT, COB_SYNC, EMCY_BASE, HEARTBEAT_BASE, RPDO1_BASE, TPDO1_BASE, TPDO2_BASE

if TYPE_CHECKING:
    from .faults import Fault

__all__ = ["BusOffBus", "FaultInjector", "FaultyBus"]


class FaultInjector:
    """Answers, for each frame a simulated drive receives or transmits, what the faults do to it.

    Times are drive cycles k (k = 0 at the first control cycle; set-up frames have k < 0 and are
    never touched). The random frame loss draws one number per frame from a seeded generator,
    in the order the simulation handles frames: a lockstep run is reproducible.
    """

    def __init__(self, faults: list[Fault], cycle: float, seed: int = 0):
        self.faults = list(faults)
        self.cycle = float(cycle)
        self.rng = np.random.default_rng(seed)
        self.counts = {key: collections.Counter() for key in ("dropped_to_drive", "dropped_from_drive", "delayed", "corrupted", "repeated")}
        """Frames (or cycles) each kind of fault touched, per node."""

        def k(t: float) -> int:
            return int(round(t / self.cycle))

        def window(f: Fault) -> tuple[int, float]:
            end = math.inf if math.isinf(f.duration) else k(f.at + f.duration)
            return k(f.at), end

        self._loss = [(f.node, f.rate, *window(f)) for f in faults if f.kind == "loss"]
        self._burst = [(k(f.at), k(f.at) + f.cycles) for f in faults if f.kind == "burst"]
        self._delay = [(f.node, f.cycles, *window(f)) for f in faults if f.kind == "delay"]
        self._stale = [(f.node, *window(f)) for f in faults if f.kind == "stale"]
        self._heartbeat = {f.node: k(f.at) for f in faults if f.kind == "heartbeat"}
        self._drive_fault = [(f.node, k(f.at), f.code) for f in faults if f.kind == "drive-fault"]
        self._spike = [(f.node, k(f.at), f.counts) for f in faults if f.kind == "spike"]

    # -- the line ------------------------------------------------------------------------------
    def _lost(self, node: int, k: int) -> bool:
        if k < 0:
            return False
        for start, end in self._burst:
            if start <= k < end:
                return True
        lost = False
        for n, rate, start, end in self._loss:
            if (n is None or n == node) and start <= k < end:
                lost = self.rng.random() < rate or lost
        return lost

    def _count(self, key: str, node: int, hit: Any) -> Any:
        if hit:
            self.counts[key][node] += 1
        return hit

    def lost_to(self, node: int, k: int) -> bool:
        """A frame towards drive ``node`` in cycle k is lost."""
        return self._count("dropped_to_drive", node, self._lost(node, k))

    def lost_from(self, node: int, k: int) -> bool:
        """A frame from drive ``node`` in cycle k is lost."""
        return self._count("dropped_from_drive", node, self._lost(node, k))

    def delay(self, node: int, k: int) -> int:
        """Cycles by which drive ``node``'s TPDOs of cycle k are held back (0: none)."""
        if k < 0:
            return 0
        d = 0
        for n, cycles, start, end in self._delay:
            if (n is None or n == node) and start <= k < end:
                d = max(d, cycles)
        return self._count("delayed", node, d)

    # -- the drives ----------------------------------------------------------------------------
    def stale(self, node: int, k: int) -> bool:
        """Drive ``node`` repeats its previous TPDOs unchanged in cycle k."""
        return self._count("repeated", node, any(n == node and start <= k < end and k >= 0 for n, start, end in self._stale))

    def spike(self, node: int, k: int) -> int:
        """Offset in counts of drive ``node``'s reported position in cycle k."""
        return self._count("corrupted", node, sum(counts for n, at, counts in self._spike if n == node and at == k))

    def heartbeat_silent(self, node: int, k: int) -> bool:
        at = self._heartbeat.get(node)
        return at is not None and k >= at >= 0

    def drive_fault(self, node: int, k: int) -> int | None:
        """EMCY code of a fault that drive ``node`` suffers in cycle k, else None."""
        for n, at, code in self._drive_fault:
            if n == node and at == k:
                return code
        return None

    def summary(self) -> dict[str, Any]:
        return {key: dict(sorted(c.items())) for key, c in self.counts.items()}


class FaultyBus(can.BusABC):
    """The simulated drives' bus handle with the line faults of an injector.

    ``cycle()`` gives the drive cycle the frames belong to now (-1 during set-up: never
    faulted). Frames towards the drives (``recv``): an RPDO or NMT command for one drive that
    drive loses is dropped; a SYNC, the master's heartbeat or an NMT command for all comes through
    with :attr:`lost_by`, the drives that did not hear it. Frames from the drives (``send``): a
    TPDO may be held back (``delay``) until :meth:`end_cycle` of its cycle of arrival, a heartbeat
    may be silenced, and any of them lost. The random draws come in the order the drives would
    handle the frames: per frame, then per drive in node order.
    """

    def __init__(self, bus: can.BusABC, injector: FaultInjector, node_ids: Iterable[int], master_node_id: int,
                 cycle: Callable[[], int], **kwargs: Any):
        self._inner = bus
        self.injector = injector
        self.node_ids = tuple(node_ids)
        self._cycle = cycle
        self._master_heartbeat = HEARTBEAT_BASE + master_node_id
        self._rpdo = {RPDO1_BASE + n: n for n in self.node_ids}
        self._tpdo = {base + n: n for n in self.node_ids for base in (TPDO1_BASE, TPDO2_BASE)}
        self._from = {base + n: n for n in self.node_ids for base in (EMCY_BASE, HEARTBEAT_BASE)} | self._tpdo
        self._held: list[tuple[int, int, can.Message]] = []
        self.lost_by: frozenset[int] = frozenset()
        """The drives that did not hear the frame ``recv`` returned last."""
        self.sent = {n: 0 for n in self.node_ids}
        """Frames from each drive put on the line."""
        super().__init__(channel=getattr(bus, "channel_info", "faulty"), **kwargs)
        self.channel_info = f"fault injector in front of {bus.channel_info}"

    @property
    def state(self) -> can.BusState:
        return self._inner.state

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self._inner.recv(timeout)
        while msg is not None and not self._heard(msg):
            msg = self._inner.recv(0.0)
        return msg, False

    def _heard(self, msg: can.Message) -> bool:
        """Decide who hears ``msg`` (:attr:`lost_by`); False: nobody it was for."""
        lost: frozenset[int] = frozenset()
        if not (msg.is_error_frame or msg.is_remote_frame):
            cob, k, lost_to = msg.arbitration_id, self._cycle(), self.injector.lost_to
            node = self._rpdo.get(cob)
            if node is not None:
                return not lost_to(node, k)
            if cob == COB_SYNC or cob == self._master_heartbeat:
                lost = frozenset(n for n in self.node_ids if lost_to(n, k))
            elif cob == COB_NMT:
                target = msg.data[1] if len(msg.data) > 1 else 0
                lost = frozenset(n for n in self.node_ids if target in (0, n) and lost_to(n, k))
                if target and target in lost:
                    return False
        self.lost_by = lost
        return True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        node = self._from.get(msg.arbitration_id)
        if node is not None:
            inj, k, cob = self.injector, self._cycle(), msg.arbitration_id
            if cob in self._tpdo:
                d = inj.delay(node, k)
                if d:
                    self._held.append((k + d, node, msg))
                    return
            elif cob == HEARTBEAT_BASE + node and inj.heartbeat_silent(node, k):
                return
            if inj.lost_from(node, k):
                return
            self.sent[node] += 1
        self._inner.send(msg, timeout)

    def end_cycle(self, k: int) -> None:
        """The end of drive cycle k: the held frames due by then go out (or are lost now)."""
        if not self._held:
            return
        keep = []
        for due, node, msg in self._held:
            if due > k:
                keep.append((due, node, msg))
            elif not self.injector.lost_from(node, k):
                self.sent[node] += 1
                self._inner.send(msg)
        self._held = keep

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()

    def __del__(self) -> None:
        pass  # a view of a bus its creator owns and shuts down: nothing of its own to release


class BusOffBus(can.BusABC):
    """A python-can bus in front of another that goes bus-off at a given time: from then on
    ``send`` raises :class:`can.CanOperationError` and nothing is received but, once, the error
    frame socketcan reports the state change with (class ``CAN_ERR_BUSOFF``), as a CAN controller
    in bus-off state. ``now()`` gives the HIL time (s) against which ``at`` is compared. With
    several buses it stands in front of one of them (the fault's ``bus``).
    """

    def __init__(self, bus: can.BusABC, at: float, now: Any, **kwargs: Any):
        self._inner = bus
        self._at = float(at)
        self._now = now
        self._reported = False
        super().__init__(channel=getattr(bus, "channel_info", "bus-off"), **kwargs)
        self.channel_info = f"bus-off injector in front of {bus.channel_info}"

    @property
    def is_off(self) -> bool:
        return self._now() >= self._at - 1e-12

    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR if self.is_off else self._inner.state

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.is_off:
            raise can.CanOperationError("bus-off (injected): the controller does not transmit")
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.is_off:  # what arrives is not received: drain it
            while self._inner.recv(0.0) is not None:
                pass
            if not self._reported:
                self._reported = True
                return bus_off_frame(), False
            return None, False
        return self._inner.recv(timeout), False

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()


CAN_ERR_BUSOFF = 0x00000040
"""socketcan's error class of a controller gone bus-off (linux/can/error.h)."""


def bus_off_frame() -> can.Message:
    """The error frame socketcan delivers when the controller goes bus-off."""
    msg = frame(CAN_ERR_BUSOFF, bytes(8))
    msg.is_error_frame = True
    return msg
