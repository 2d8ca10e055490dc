"""Opening the bus from configuration, and the frame type of the cyclic path.

``open_bus(kwargs)`` is the only place a python-can bus is created: ``interface``, ``channel``
and ``bitrate`` come from :class:`~hexapod.hil.settings.HilSettings`, so the same code runs on the
``virtual`` interface (tests, simulation) and on ``socketcan`` or any other python-can interface.

Several buses (``hil.buses``) or CAN FD (``hil.fd``): each bus's handle sits behind a
:class:`ChannelBus` (its drives, the FD framing), and the buses of one side (the master, or the
simulated drives) are one :class:`BusGroup`, routing each frame to its drive's bus.
"""

from __future__ import annotations

import selectors
import time
from typing import Any

import can

from .exceptions import BusError

__all__ = ["BusGroup", "ChannelBus", "Frame", "frame", "open_bus"]


def open_bus(kwargs: dict[str, Any]) -> can.BusABC:
    """``can.Bus(**kwargs)``; a failure (no such device, driver missing) raises BusError naming the
    interface and channel."""
    try:
        return can.Bus(**kwargs)
    except (can.CanError, OSError, ImportError, ValueError) as err:
        raise BusError(f"cannot open CAN interface {kwargs.get('interface')!r} channel {kwargs.get('channel')!r}: {err}") from err


class Frame(can.Message):
    """A ``can.Message`` whose deep copy is a field copy.

    python-can's ``virtual`` bus deep-copies each frame once per receiving bus handle, and
    ``Message.__deepcopy__`` rebuilds the message through ``Message.__init__`` and
    ``copy.deepcopy`` of the data: with 20 frames per drive cycle the largest single cost of a
    lockstep cycle (``benchmarks/bench_hil.py``, docs/hil.md). This copy is equivalent (every
    field copied, the data as a new ``bytearray``) and much cheaper. On other interfaces nothing
    changes: they do not copy.
    """

    __slots__ = ()

    def __deepcopy__(self, memo: Any) -> "Frame":
        new = _new(Frame)
        new.timestamp = self.timestamp
        new.arbitration_id = self.arbitration_id
        new.is_extended_id = self.is_extended_id
        new.is_remote_frame = self.is_remote_frame
        new.is_error_frame = self.is_error_frame
        new.channel = self.channel
        new.dlc = self.dlc
        new.data = bytearray(self.data)
        new.is_fd = self.is_fd
        new.is_rx = self.is_rx
        new.bitrate_switch = self.bitrate_switch
        new.error_state_indicator = self.error_state_indicator
        return new


def frame(cob_id: int, data: bytes) -> Frame:
    """A classical CAN data frame with an 11-bit identifier (the fields as ``can.Message(
    arbitration_id=cob_id, data=data, is_extended_id=False)`` sets them, without its keyword
    handling: about half the time, 20 frames per drive cycle)."""
    new = _new(Frame)
    new.timestamp = 0.0
    new.arbitration_id = cob_id
    new.is_extended_id = False
    new.is_remote_frame = False
    new.is_error_frame = False
    new.channel = None
    payload = bytearray(data)
    new.data = payload
    new.dlc = len(payload)
    new.is_fd = False
    new.is_rx = True
    new.bitrate_switch = False
    new.error_state_indicator = False
    return new


_new = can.Message.__new__


class ChannelBus(can.BusABC):
    """One bus of several (``hil.buses``), in front of its python-can handle: the drives on it
    (their node ids) and, on a CAN FD bus, the frame format. With ``fd`` every data frame sent
    goes out in FD format with bit-rate switch, its data padded with zeros to an FD length (the
    CANopen content is unchanged: docs/hil.md, "CAN FD"); remote frames stay classical (FD has
    none). Received frames pass unchanged but for their ``channel``, which becomes the bus's
    index (0-based, python-can's field for the channel a frame was received on): the master logs
    each frame with its bus, and the simulated drives hear a broadcast only on their own bus.
    """

    def __init__(self, bus: can.BusABC, nodes: tuple[int, ...], index: int = 0, fd: bool = False, **kwargs: Any):
        self._inner = bus
        self.nodes = tuple(nodes)
        self.index = int(index)
        self.fd = bool(fd)
        super().__init__(channel=getattr(bus, "channel_info", f"bus {index}"), **kwargs)
        self.channel_info = f"bus {index + 1} ({getattr(bus, 'channel_info', '?')})"

    @property
    def inner(self) -> can.BusABC:
        return self._inner

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fd and not msg.is_fd and not msg.is_remote_frame and not msg.is_error_frame:
            _to_fd(msg)
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # the inner handle's own _recv_internal: its BusABC.recv layer (filters: none are set on
        # it) costs a few microseconds per poll, and the group polls every bus each time
        msg, filtered = self._inner._recv_internal(timeout)
        if msg is not None:
            msg.channel = self.index
        return msg, filtered

    def fileno(self) -> int:
        return self._inner.fileno()

    @property
    def state(self) -> can.BusState:
        return self._inner.state

    def shutdown(self) -> None:
        super().shutdown()
        self._inner.shutdown()


def _to_fd(msg: can.Message) -> None:
    """Make a classical data frame an FD frame with bit-rate switch, in place (the sender's log
    then shows what went on the bus), its data padded with zeros to an FD length."""
    from .wire import fd_length

    n = len(msg.data)
    pad = fd_length(n) - n
    if pad:
        msg.data = bytearray(msg.data) + bytearray(pad)
        msg.dlc = len(msg.data)
    msg.is_fd = True
    msg.bitrate_switch = True


class BusGroup(can.BusABC):
    """Several buses (:class:`ChannelBus`) as one python-can handle, for a node on all of them
    (the master) or standing for the drives of all of them (the simulated drives).

    ``send`` routes by COB-ID: a frame of a node (COB-ID & 0x7F a node id on one bus: RPDO, SDO,
    TPDO, EMCY, heartbeat of a drive) goes to that node's bus; the broadcasts (NMT, SYNC, the
    master's heartbeat: any other COB-ID) go to every bus, each bus carrying its own, but a bus
    silenced by :meth:`silence` (its controller bus-off: the master no longer transmits there). ``recv``
    returns what any bus received, taking the buses in turn (each frame's ``channel`` its bus's
    index); waiting with a time-out polls them (select on their file descriptors where every bus
    has one).
    """

    def __init__(self, members: list[ChannelBus], **kwargs: Any):
        if not members:
            raise ValueError("a bus group needs at least one bus")
        self.members = list(members)
        self._route = {nid: m for m in self.members for nid in m.nodes}
        self._next = 0
        self._fds: list[int] | None | bool = False  # not looked up yet
        self.refused: list[tuple[int, int, str]] = []
        """(COB-ID, bus index, error) of each broadcast some but not all buses refused (lost on those)."""
        self.silenced: set[int] = set()
        """The indices of the buses broadcasts no longer go to."""
        super().__init__(channel=", ".join(m.channel_info for m in self.members), **kwargs)
        self.channel_info = " + ".join(m.channel_info for m in self.members)

    def bus_of(self, node_id: int) -> ChannelBus | None:
        """The bus the drive ``node_id`` is on (None: on none)."""
        return self._route.get(node_id)

    def silence(self, index: int) -> None:
        """Send no more broadcasts on bus ``index`` (its controller went bus-off)."""
        self.silenced.add(int(index))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        member = self._route.get(msg.arbitration_id & 0x7F) if not msg.is_error_frame else None
        if member is not None:
            member.send(msg, timeout)
            return
        # a broadcast: a bus that refuses it does not keep it from the others, and a retry of the
        # caller must not repeat it on those that took it: it fails only if every bus refused it
        errors: list[tuple[int, can.CanError]] = []
        live = [m for m in self.members if m.index not in self.silenced] if self.silenced else self.members
        for m in live:
            try:
                m.send(msg, timeout)
            except can.CanError as err:
                errors.append((m.index, err))
        if len(errors) == len(live):
            if not live:
                raise can.CanOperationError("every bus of the group is silenced (bus-off)")
            raise errors[0][1]
        self.refused.extend((msg.arbitration_id, index, str(err)) for index, err in errors)

    def _poll(self) -> can.Message | None:
        members, n = self.members, len(self.members)
        start = self._next
        for i in range(n):
            m = members[(start + i) % n]
            msg = m._recv_internal(0.0)[0]  # no filters on the members: past BusABC.recv's layer
            if msg is not None:
                self._next = (start + i + 1) % n
                return msg
        return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self._poll()
        if msg is not None or timeout == 0.0:
            return msg, False
        deadline = None if timeout is None else time.monotonic() + timeout
        files = self._files()
        while True:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None, False
            if files is not None:
                with selectors.DefaultSelector() as sel:
                    for f in files:
                        sel.register(f, selectors.EVENT_READ)
                    sel.select(left)
            elif len(self.members) == 1:  # one bus (CAN FD): wait on it
                return self.members[0]._recv_internal(left)[0], False
            else:  # block briefly on one bus (in turn), then look at all
                m = self.members[self._next]
                self._next = (self._next + 1) % len(self.members)
                msg = m._recv_internal(min(1e-4, left) if left is not None else 1e-4)[0]
                if msg is not None:
                    return msg, False
            msg = self._poll()
            if msg is not None:
                return msg, False

    def _files(self) -> list[int] | None:
        """The members' file descriptors, if every one has one (socketcan), else None (virtual)."""
        if self._fds is False:
            try:
                files = [m.fileno() for m in self.members]
            except (NotImplementedError, OSError, AttributeError):
                files = None
            self._fds = files if files is not None and all(isinstance(f, int) and f >= 0 for f in files) else None
        return self._fds

    @property
    def state(self) -> can.BusState:
        states = [m.state for m in self.members]
        return next((st for st in states if st != can.BusState.ACTIVE), can.BusState.ACTIVE)

    def shutdown(self) -> None:
        super().shutdown()
        for m in self.members:
            m.shutdown()
