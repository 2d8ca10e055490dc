"""The CANopen master of the six drives: set-up with canopen, the 1 kHz path over python-can.

>>> master = Cia402Master(settings, machine.limits, machine.drive_cycle, bus)
>>> with master.receiving():          # a python-can Notifier feeds canopen while SDOs run
...     theta0 = master.setup()       # NMT reset, boot-up, SDO configuration, PDO mapping, enable
>>> master.start()                    # NMT start: PDOs flow
>>> master.begin_cycle(t, counter)    # SYNC (+ the master's heartbeat when due)
>>> master.collect()                  # TPDOs, heartbeats, EMCYs received since
>>> master.send_setpoints(controlword, theta, force)  # RPDO1 of every drive

canopen (``canopen.Network`` on the bus, one ``RemoteNode`` per drive with its device description,
:mod:`.description`; its drive profile, :mod:`.profiles`, matched by 0x1018 at set-up) does
the NMT commands, the boot-up wait, every SDO transfer of the set-up (the PDO mapping through
``PdoMap.save``), and consumes heartbeats and EMCYs.

SYNC, RPDOs and TPDOs go past canopen: packed with :mod:`struct` (the layouts of :mod:`.protocol`)
on the python-can bus directly, since canopen's PDO path costs several times more per frame than
the drive cycle leaves (``benchmarks/bench_hil.py``, docs/hil.md). Every frame goes to the CAN
log. Heartbeats and EMCYs read on that path are handed to canopen with ``Network.notify``,
stamped with HIL time, so that supervision runs on the run's clock (simulated in lockstep).
"""

from __future__ import annotations

import collections
import contextlib
import errno
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import can
import canopen
import numpy as np

from hexapod.models import Limits
from hexapod.models.exceptions import InputError

from .bus import frame
from .exceptions import BusError, ConfigurationError
from .description import check_description, has, layouts_for, load_description, mapped_sub, object_name
from .profiles import ON_THE_SPOT, DriveProfile, load_profiles, match_profile
from .protocol import (COB_NMT, COB_SYNC, CW_OPERATION_MODE, DEVICE_TYPE, HEARTBEAT_BASE, MAPPINGS, MODE_BIT, MODE_CSP,
                       MODE_HOMING, MODE_IP, MODE_NAMES, OD, SW_HOMING_ATTAINED, SW_HOMING_ERROR, SW_TARGET_REACHED,
                       Controlword, DriveState, NmtState, Scaling, frame_bits, state_from_statusword)
from .settings import HilSettings

__all__ = ["Cia402Master", "FrameLog"]


class FrameLog:
    """Every frame the master sends or receives, written with a python-can writer.

    ``writer``: a python-can ``Listener`` (``can.Logger(path)`` picks the format by suffix:
    ``.log`` candump, ``.asc``, ``.blf``) or None. Timestamps are HIL time: s from the first SYNC
    (simulated in lockstep, where the frames of one cycle get 1 us steps in transmission order so
    that the order survives tools that sort). Frames before the first SYNC (set-up) are held and
    written when :meth:`start_cyclic` is called, with negative times (wall-clock seconds before
    the first SYNC).

    ``channel``: the name of the bus, or one name per bus (several buses): each frame is logged
    with the bus it was on (:meth:`log`'s ``bus``), as its ``Message.channel``. The candump
    writer writes that name as the interface; ASC and BLF number their channels, and python-can's
    writers take the name's trailing digits for the number, so with several buses these get the
    bus index instead (bus i is channel i + 1 in the file; python-can's readers give i back).
    """

    def __init__(self, writer: can.Listener | None, channel: str | Sequence[str] = "can0"):
        self.writer = writer
        names = (channel,) if isinstance(channel, str) else tuple(channel)
        if not names:
            raise ValueError("a frame log needs the name of at least one bus")
        self.names = names
        """The name of each bus."""
        self.channel = names[0]
        numbered = isinstance(writer, (can.ASCWriter, can.BLFWriter))
        self.channels: tuple[str | int, ...] = tuple(range(len(names))) if numbered and len(names) > 1 else names
        """What each bus's frames get as ``channel`` (:class:`FrameLog` docstring)."""
        self.deferred: collections.deque[can.Message] | None = None
        """With :meth:`defer`: the stamped frames not written yet (real time writes them in the
        cycle's idle time, :meth:`flush`)."""
        self._setup: list[tuple[float, can.Message]] | None = []
        self.time = 0.0
        self._step = 0
        self.bits = [0, 0]
        """(nominal, worst case) bits of the frames logged since the first SYNC (every bus's)."""

    def start_cyclic(self) -> None:
        if self._setup is None:
            return
        end = time.perf_counter()
        held, self._setup = self._setup, None
        if self.writer is not None:
            for wall, msg in held:
                msg.timestamp = wall - end
                self.writer.on_message_received(msg)

    def set_time(self, t: float) -> None:
        """Frames logged from now on are stamped t, t + 1 us, ..."""
        self.time = t
        self._step = 0

    def log(self, msg: can.Message, rx: bool, bus: int = 0) -> None:
        """Log a frame sent (``rx`` False) or received on bus ``bus`` (index); it is stamped in
        place (it is the master's own: sent, or received from its own handle)."""
        if self._setup is None and not msg.is_error_frame:  # an error frame is the interface's notice, not bus time
            nominal, worst = _BITS[min(len(msg.data), 8)]
            bits = self.bits
            bits[0] += nominal
            bits[1] += worst
        if self.writer is None:
            return
        out = msg
        out.is_rx = rx
        out.channel = self.channels[bus]
        if self._setup is not None:
            self._setup.append((time.perf_counter(), out))
            return
        out.timestamp = self.time + 1e-6 * self._step
        self._step += 1
        if self.deferred is not None:
            self.deferred.append(out)
            return
        self.writer.on_message_received(out)

    def defer(self) -> None:
        """From now on frames are stamped when logged but written by :meth:`flush` (in order)."""
        if self.writer is not None and self.deferred is None:
            self.deferred = collections.deque()

    def flush(self, until: float | None = None) -> None:
        """Write the deferred frames: all of them, or until ``time.perf_counter()`` passes
        ``until`` (eight at a time: one frame takes a few microseconds to format)."""
        frames = self.deferred
        if not frames:
            return
        write, pop = self.writer.on_message_received, frames.popleft
        clock = time.perf_counter
        while frames:
            for _ in range(min(8, len(frames))):
                write(pop())
            if until is not None and clock() >= until:
                return


_BITS = [frame_bits(n) for n in range(9)]


class _LoggedNetwork(canopen.Network):
    """canopen's network whose own transmissions (SDO requests, NMT commands) go to the CAN log
    too (canopen sends them past the master's cyclic path)."""

    def __init__(self, bus: can.BusABC, log: FrameLog, index: int = 0):
        super().__init__(bus)
        self.frame_log = log
        self.index = index
        """The bus this network is on (index into the master's buses)."""

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        super().send_message(can_id, data, remote)
        msg = frame(can_id, bytes(data))
        msg.is_remote_frame = remote
        if getattr(self.bus, "fd", False) and not remote:  # a CAN FD bus (ChannelBus) sent it as an FD frame
            msg.is_fd = msg.bitrate_switch = True
        self.frame_log.log(msg, rx=False, bus=self.index)


class Cia402Master:
    """CANopen master of the six drives of one machine (leg i = ``settings.node_ids[i]``)."""

    def __init__(self, settings: HilSettings, limits: Limits, cycle: float, bus: can.BusABC, *,
                 frame_log: FrameLog | None = None, clock: Callable[[], float] | None = None, eds: Path | None = None):
        self.settings = settings
        self.limits = limits
        self.cycle = float(cycle)
        self.bus = bus
        self.log = FrameLog(None) if frame_log is None else frame_log
        self.clock = clock if clock is not None else (lambda: self.log.time)
        """HIL time now, s (stamps heartbeats and EMCYs handed to canopen)."""
        self.scaling = Scaling(settings.count_scale, settings.rated_force)
        # one canopen network per bus (a BusGroup of several: each drive's on its own bus), fed by
        # _dispatch (Notifier in set-up, polled when cyclic)
        members = getattr(bus, "members", None) or [bus]
        self.members = members
        """The handle of each bus (one: the bus itself)."""
        self.grouped = len(members) > 1 or members[0] is not bus
        """The bus is a BusGroup: received frames carry their bus index as ``channel``."""
        self.networks = [_LoggedNetwork(b, self.log, i) for i, b in enumerate(members)]
        self.network = self.networks[0]
        bus_of = getattr(bus, "bus_of", None)
        network_of = {nid: self.networks[members.index(bus_of(nid))] if bus_of is not None and bus_of(nid) is not None
                      else self.network for nid in settings.node_ids}
        self._notify = self.network.notify if len(self.networks) == 1 else (
            lambda cob, data, t: network_of.get(cob & 0x7F, self.network).notify(cob, data, t))
        self.nodes: list[canopen.RemoteNode] = []
        self.emcys: list[tuple[float, int, int, int]] = []
        """(HIL time, leg, error code, error register) of every EMCY received."""
        self.profiles = load_profiles(settings.drive_profiles)
        self.profile: dict[int, DriveProfile] = {}
        """Per node id: the drive profile its identity matched at set-up."""
        self.modes = [MODE_CSP] * 6
        """Per leg: the cyclic position mode set up (8 CSP, 7 interpolated position)."""
        self.skipped: dict[int, list[str]] = {}
        """Per node id: the optional settings skipped because the drive's description lacks them."""
        self.sync_windows = [0.0] * 6
        """Per leg: the synchronous window 0x1007 (s) written or read at set-up; 0: none (the
        freshness of its TPDOs is judged by receive time after SYNC alone)."""
        self.window_clock: bool | None = None
        """The receive time stamps share the SYNC's clock closely enough to judge the window by
        (the wire model's clock, or real time); None: decided at the first collect (lockstep on
        python-can's virtual bus stamps with the wall clock of a simulation: not judged)."""
        self._window_end: list[float] | None = None
        self.homed: dict[int, int] = {}
        """Per node id: the homing method run at set-up (incremental encoders)."""
        for leg, nid in enumerate(settings.node_ids):
            od = load_description(settings.eds_of(leg) if eds is None else eds, nid)
            node = network_of[nid].add_node(nid, od)
            node.sdo.RESPONSE_TIMEOUT = settings.sdo_timeout
            node.emcy.add_callback(self._emcy_callback(leg))
            self.nodes.append(node)
        self._leg_of = {nid: leg for leg, nid in enumerate(settings.node_ids)}
        self._ids = tuple(settings.node_ids)
        self.leg_bus = [members.index(bus_of(nid)) if bus_of is not None and bus_of(nid) is not None else 0
                        for nid in settings.node_ids]
        """Per leg: the index of the bus its drive is on."""
        self.bus_nodes = tuple(tuple(nid for leg, nid in enumerate(self._ids) if self.leg_bus[leg] == i)
                               for i in range(len(members)))
        """Per bus: the node ids of the drives on it."""
        n = 6
        self.mapping = MAPPINGS[settings.pdo_mapping]
        rpdo = next(layout for layout in self.mapping if layout.receive)
        self._rpdo_cob, self._pack_rpdo = rpdo.cob_base, rpdo.struct.pack
        self._rpdo_ff = OD.TORQUE_OFFSET in rpdo.objects
        tpdos = [layout for layout in self.mapping if not layout.receive]
        self.counted = any(OD.SAMPLE_SYNC in layout.objects for layout in tpdos)
        """The TPDOs carry the SYNC counter echo 0x2001 (freshness by counter, else by receive time)."""
        self.has_torque = any(OD.TORQUE_ACTUAL in layout.objects for layout in tpdos)
        # last value of each mapped object of each drive (lists: cheaper than numpy for
        # single-element updates at a dozen frames per cycle)
        self.statusword = [0] * n
        self.position = [0] * n
        self.velocity = [0] * n
        self.torque = [0] * n
        self.counters = [[-1] * n for _ in tpdos]
        """Per TPDO: the SYNC counter of the last one received from each drive (the echoed one, or
        this cycle's when received after its SYNC)."""
        self._torque_tpdo = next((i for i, layout in enumerate(tpdos) if OD.TORQUE_ACTUAL in layout.objects), 0)
        values = {OD.STATUSWORD: self.statusword, OD.POSITION_ACTUAL: self.position, OD.VELOCITY_ACTUAL: self.velocity,
                  OD.TORQUE_ACTUAL: self.torque}
        # TPDO COB-ID -> (leg, size, unpack, the lists its fields go to (None: the counter), its
        # counters, the last frames, judged late)
        self._tpdos: dict[int, tuple[int, int, Any, tuple[list[int] | None, ...], list[int], list[bytes | None], bool]] = {}
        for i, layout in enumerate(tpdos):
            fields = tuple(None if index == OD.SAMPLE_SYNC else values.get(index, [0] * n) for index in layout.objects)
            prev: list[bytes | None] = [None] * n
            for leg, nid in enumerate(self._ids):
                self._tpdos[layout.cob_base + nid] = (leg, layout.struct.size, layout.struct.unpack, fields,
                                                      self.counters[i], prev, i == 0)
        self.tpdo_cobs = tuple(self._tpdos)
        """The COB-IDs of every TPDO the master expects in a cycle."""
        self._sync_stamp = 0.0
        """Receive-clock time (``msg.timestamp``) just before this cycle's SYNC was sent."""
        self.stamp: Callable[[], float] = time.time
        """The clock of the received frames' time stamps (python-can's virtual and socketcan
        interfaces: the wall clock; the wire model: its own)."""
        self.repeated = [False] * n
        """In the last collect, drive i sent a TPDO identical to its previous one (stale)."""
        self.late = [False] * n
        """In the last collect, drive i sent a TPDO with an older SYNC counter (late)."""
        self.sent = {"broadcast": 0, **{nid: 0 for nid in settings.node_ids}}
        self.received = {nid: 0 for nid in settings.node_ids}
        self.received_other = 0
        self.lost = {nid: 0 for nid in settings.node_ids}
        self.late_frames = {nid: 0 for nid in settings.node_ids}
        self.bus_failure: str | None = None
        """Why the bus failed (bus-off, send error), None while it works; with several buses:
        once every bus has failed (the master can no longer transmit at all)."""
        self.bus_failures: list[str | None] = [None] * len(members)
        """Per bus: why it failed, None while it works (the master no longer transmits on a
        failed bus; the others go on)."""
        self.boot_retries: dict[int, int] = {}
        """Per node id: the NMT resets sent to it alone because its boot-up did not come."""
        self.identity: dict[int, tuple[int, int]] = {}
        """Per node id: (vendor id, product code) read from 0x1018 at set-up."""
        self.tx_queue_full = 0
        """Sends refused because the transmit queue was full (each retried once)."""
        self.tx_lost = 0
        """Frames not sent: the queue was still full on the retry."""
        self.error_frames = 0
        self.bus_state = "error active"
        """The controller's state as the interface's error frames report it: error active, error
        warning, error passive, bus-off; with several buses the worst of :attr:`bus_states`."""
        self.bus_states = ["error active"] * len(members)
        """Per bus: its controller's state, as that bus's error frames report it."""
        self.bus_error_frames = [0] * len(members)
        """Per bus: the error frames received from it."""
        self.bus_errors: list[tuple[float, str, str]] = []
        """(HIL time, bus state, detail) of every error frame received (the detail names the bus
        when there are several)."""
        self._notifier: can.Notifier | None = None
        self._heartbeat_every = max(1, int(round(settings.heartbeat_period / self.cycle)))
        self._cyclic = False
        self._expected = 0
        self._boot_callbacks: dict[int, bool] = {}
        self._ip: list[bool] | None = None
        self._windowed = False

    # -- receiving -------------------------------------------------------------------------------
    def _emcy_callback(self, leg: int) -> Callable[[Any], None]:
        def on_emcy(entry: Any) -> None:
            self.emcys.append((float(entry.timestamp), leg, int(entry.code), int(entry.register)))
        return on_emcy

    def _dispatch(self, msg: can.Message) -> None:
        stamp = msg.timestamp  # the receive time (the log stamps the frame with HIL time)
        bus = msg.channel if self.grouped else 0  # the bus index (ChannelBus); the log renames it
        self.log.log(msg, rx=True, bus=bus)
        if msg.is_error_frame:
            self._error_frame(msg, bus)
            return
        if msg.is_remote_frame:
            return
        cob, data = msg.arbitration_id, msg.data
        tpdo = self._tpdos.get(cob)
        if tpdo is not None:
            leg, size, unpack, fields, counter, prev, judged_late = tpdo
            self.received[self._ids[leg]] += 1
            if len(data) >= size:
                raw = bytes(data) if len(data) == size else bytes(data[:size])
                ctr = self._expected if stamp >= self._sync_stamp else -2  # received before this SYNC: older
                ends = self._window_end
                if ends is not None and stamp > ends[leg]:
                    ctr = -3  # after the synchronous window 0x1007: late
                for field, value in zip(fields, unpack(raw)):
                    if field is None:
                        ctr = value
                    else:
                        field[leg] = value
                counter[leg] = ctr
                if self.counted and raw == prev[leg]:  # with a counter, the same bytes again are stale
                    self.repeated[leg] = True
                prev[leg] = raw
                if judged_late and self._cyclic and ctr != self._expected:
                    self.late[leg] = True
            return
        leg = self._leg_of.get(cob & 0x7F)
        if leg is not None:
            self.received[self._ids[leg]] += 1
        else:
            self.received_other += 1
        self._notify(cob, data, self.clock())

    def _error_frame(self, msg: can.Message, bus: int = 0) -> None:
        """An error frame of the interface (socketcan's CAN_ERR_*: the class in the identifier,
        the controller's state in data[1]): the bus state it reports goes to :attr:`bus_errors`;
        bus-off is the bus failing."""
        err, data = msg.arbitration_id, bytes(msg.data)
        ctrl = data[1] if len(data) > 1 else 0
        state = None
        if err & _CAN_ERR_BUSOFF:
            state = "bus-off"
        elif err & _CAN_ERR_CRTL and ctrl & (_CTRL_RX_PASSIVE | _CTRL_TX_PASSIVE):
            state = "error passive"
        elif err & _CAN_ERR_CRTL and ctrl & (_CTRL_RX_WARNING | _CTRL_TX_WARNING):
            state = "error warning"
        elif err & _CAN_ERR_CRTL and ctrl & _CTRL_ACTIVE or err & _CAN_ERR_RESTARTED:
            state = "error active"
        self.error_frames += 1
        self.bus_error_frames[bus] += 1
        detail = f"error frame class 0x{err:08X}, data {data.hex(' ')}"
        if len(self.members) > 1:
            detail = f"{self.bus_label(bus)}: {detail}"
        if state is not None:
            self.bus_states[bus] = state
            self.bus_state = max(self.bus_states, key=_STATE_RANK.index)
        self.bus_errors.append((self.clock(), state or self.bus_states[bus], detail))
        if state == "bus-off" and self.bus_failures[bus] is None:
            self._fail(bus, "bus-off (error frame from the interface)")

    def bus_label(self, bus: int) -> str:
        """``bus 2 of 2 (nodes 4, 5, 6)``: a bus in words."""
        return f"bus {bus + 1} of {len(self.members)} (nodes {', '.join(map(str, self.bus_nodes[bus]))})"

    def _fail(self, bus: int, why: str) -> None:
        """Bus ``bus`` failed: nothing more is sent on it; when every bus has, :attr:`bus_failure`."""
        self.bus_failures[bus] = why
        silence = getattr(self.bus, "silence", None)
        if silence is not None:
            silence(bus)
        if all(f is not None for f in self.bus_failures):
            self.bus_failure = why if len(self.members) == 1 else f"every bus failed ({why})"

    @contextlib.contextmanager
    def receiving(self) -> Iterator[None]:
        """Feed canopen from a python-can Notifier thread (for the blocking SDO and NMT calls of
        the set-up); the cyclic phase reads the bus itself, in the cycle."""
        self._notifier = can.Notifier(self.bus, [self._dispatch], timeout=0.005)
        try:
            yield
        finally:
            self._notifier.stop(timeout=5.0)
            self._notifier = None

    # -- set-up ------------------------------------------------------------------------------------
    def setup(self, check_start: Callable[[np.ndarray], list[str]] | None = None) -> np.ndarray:
        """Reset, configure and enable every drive; returns their positions (m) read by SDO.

        ``check_start(theta0)``: what the start pose breaks (each limit in words); any, and no
        drive is enabled. Raises :class:`ConfigurationError` naming the node, the object and the
        value when a drive does not boot, refuses a value, is not a CiA 402 drive, matches no drive
        profile, lacks a required object or offers neither CSP nor IP, does not home, or does not
        reach OPERATION ENABLED, or naming the limits the start pose breaks.
        """
        s = self.settings
        booted = threading.Event()
        seen: set[int] = set()

        def on_heartbeat(node_id: int) -> Callable[[int], None]:
            def callback(state: int) -> None:
                if state == NmtState.BOOT_UP:
                    seen.add(node_id)
                    if len(seen) == len(self.nodes):
                        booted.set()
            return callback

        for node in self.nodes:
            if not self._boot_callbacks.get(node.id):
                node.nmt.add_heartbeat_callback(on_heartbeat(node.id))
                self._boot_callbacks[node.id] = True
        try:
            for network in self.networks:
                network.nmt.send_command(0x82)  # reset communication, all nodes (of each bus)
        except can.CanError as err:
            raise BusError(f"cannot send on {self.bus.channel_info}: {err}") from err
        wait = max(1.0, 4 * s.sdo_timeout)
        for attempt in range(1, BOOT_ATTEMPTS + 1):
            if booted.wait(timeout=wait):
                break
            missing = [node for node in self.nodes if node.id not in seen]
            if attempt == BOOT_ATTEMPTS:
                raise ConfigurationError(
                    f"node {missing[0].id}: no boot-up message after NMT reset communication, {BOOT_ATTEMPTS} attempts "
                    f"(missing: {', '.join(str(node.id) for node in missing)})")
            for node in missing:  # a drive still powering up: reset it alone and wait again
                self.boot_retries[node.id] = self.boot_retries.get(node.id, 0) + 1
                try:
                    node.nmt.send_command(0x82)
                except can.CanError as err:
                    raise BusError(f"cannot send on {self.bus.channel_info}: {err}") from err
            wait = max(0.5, 2 * s.sdo_timeout)
        theta0 = np.empty(6)
        actual: list[int | None] = []
        homing = []
        for leg, node in enumerate(self.nodes):
            if self._configure(leg, node):
                homing.append(leg)
                actual.append(None)
                continue
            actual.append(self._sdo_read(node, OD.POSITION_ACTUAL))
        if homing:
            self._home_all(homing)
            for leg in homing:
                node = self.nodes[leg]
                self._set_mode(node, self.modes[leg])
                self._map(leg, node)
                actual[leg] = self._sdo_read(node, OD.POSITION_ACTUAL)
        for leg, counts in enumerate(actual):
            theta0[leg] = self.scaling.position(counts)
        broken = check_start(theta0) if check_start is not None else []
        if broken:
            raise ConfigurationError(f"start pose from the drives' positions {np.round(theta0, 6).tolist()} m breaks "
                                     f"{'; '.join(broken)}: no drive enabled")
        for leg, (node, counts) in enumerate(zip(self.nodes, actual)):
            self._sdo_write(node, OD.TARGET_POSITION, None, counts)  # 0x607A = 0x6064: no step on enabling
            if self.modes[leg] == MODE_IP:
                self._sdo_write(node, OD.IP_DATA, 1, counts)  # the interpolation's target, likewise
            self._enable(node)
        return theta0

    def _sdo_write(self, node: canopen.RemoteNode, index: int, sub: int | None, value: Any) -> None:
        try:
            var = node.sdo[index] if sub is None else node.sdo[index][sub]
        except KeyError:
            raise ConfigurationError(f"node {node.id}: SDO write {object_name(index, sub)}: not in the drive's description") from None
        try:
            var.raw = value
        except canopen.SdoAbortedError as err:
            raise ConfigurationError(f"node {node.id}: SDO write {object_name(index, sub)} = {value!r} refused ({err})") from err
        except canopen.SdoCommunicationError as err:
            raise ConfigurationError(f"node {node.id}: SDO write {object_name(index, sub)}: {err}") from err

    def _sdo_read(self, node: canopen.RemoteNode, index: int, sub: int | None = None) -> Any:
        try:
            var = node.sdo[index] if sub is None else node.sdo[index][sub]
        except KeyError:
            raise ConfigurationError(f"node {node.id}: SDO read {object_name(index, sub)}: not in the drive's description") from None
        try:
            return var.raw
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as err:
            raise ConfigurationError(f"node {node.id}: SDO read {object_name(index, sub)}: {err}") from err

    def incremental(self, profile: DriveProfile) -> bool:
        """The drive's encoder is incremental (``hil.encoders``, else its profile): homing first."""
        encoders = self.settings.encoders
        return profile.encoder == "incremental" if encoders is None else encoders == "incremental"

    def _configure(self, leg: int, node: canopen.RemoteNode) -> bool:
        """Identify the drive (0x1000, 0x1018 -> its profile), check its description against what
        the master needs (the modes the drive reports in 0x6502), write the settings it lists
        (the optional ones it lacks are skipped and reported in :attr:`skipped`), home an
        incremental encoder, set the cyclic mode and map the PDOs. Returns True for a drive to
        home first (its mode and PDOs are set after homing)."""
        s, lim, sc = self.settings, self.limits, self.scaling
        od = node.object_dictionary
        device = self._sdo_read(node, OD.DEVICE_TYPE)
        if device & 0xFFFF != DEVICE_TYPE & 0xFFFF:
            raise ConfigurationError(f"node {node.id}: device type 0x1000 = 0x{device:08X}, not a CiA 402 drive (expected 0x{DEVICE_TYPE:08X})")
        vendor, product = (int(self._sdo_read(node, OD.IDENTITY, sub)) for sub in (1, 2))
        self.identity[node.id] = (vendor, product)
        profile = match_profile(self.profiles, vendor, product)
        if profile is None:
            raise ConfigurationError(f"node {node.id}: no drive profile for vendor id 0x{vendor:08X}, product code 0x{product:08X} "
                                     "(0x1018); add one with hil.drive_profiles (docs/files.md, \"Drive profile file\")")
        if profile.device_type is not None and device != profile.device_type:
            raise ConfigurationError(f"node {node.id}: device type 0x1000 = 0x{device:08X}, {profile.describe()} expects "
                                     f"0x{profile.device_type:08X}")
        self.profile[node.id] = profile
        self.skipped[node.id] = []
        supported = int(self._sdo_read(node, OD.SUPPORTED_MODES))
        try:
            mode = check_description(od, f"node {node.id}", s.pdo_mapping, supported=supported)
        except InputError as err:
            raise ConfigurationError(str(err)) from None
        if s.pdo_mapping == "vendor" and "sample_sync" not in profile.vendor:
            raise ConfigurationError(f"node {node.id}: hil.pdo_mapping = 'vendor' maps the SYNC counter echo, which "
                                     f"{profile.describe()} does not name (vendor.sample_sync)")
        for quantity, index in profile.vendor.items():
            if not has(od, index):
                raise ConfigurationError(f"node {node.id}: {profile.describe()} names {object_name(index)} for "
                                         f"{quantity}; the drive's description lacks it")
        self.modes[leg] = mode
        skipped = self.skipped.setdefault(node.id, [])
        force_limit = min(float(lim.force), profile.peak_force or math.inf)
        writes: list[tuple[int, int | None, Any, bool]] = self._scaling_writes(node, profile)
        value, index = interpolation_period(self.cycle)
        vendor_objects = profile.vendor
        writes += [
            (OD.RATED_FORCE, None, int(round(s.rated_force * 1000)), False),
            (OD.SYNC_OVERFLOW, None, s.sync_overflow, False),  # before 0x1006: a conformant stack refuses it after
            (OD.CYCLE_PERIOD, None, int(round(self.cycle * 1e6)), False),
            (OD.INTERPOLATION_PERIOD, 1, value, False),  # the CSP/IP interpolation period: the drive cycle
            (OD.INTERPOLATION_PERIOD, 2, index, False),
            (OD.FOLLOWING_ERROR_WINDOW, None, int(round(s.following_error_window / s.count_scale)), False),
            (OD.FOLLOWING_ERROR_TIMEOUT, None, int(round(s.following_error_timeout * 1000)), False),
            (OD.SOFTWARE_LIMIT, 1, sc.counts(lim.stroke_min), False),
            (OD.SOFTWARE_LIMIT, 2, sc.counts(lim.stroke_max), False),
            (OD.QUICK_STOP_DECELERATION, None, int(round(lim.acceleration / s.count_scale)), False),
        ]
        if "quick_stop_jerk" in vendor_objects:
            writes.append((vendor_objects["quick_stop_jerk"], None, float(lim.jerk), True))
        if "setpoint_timeout" in vendor_objects:
            writes.append((vendor_objects["setpoint_timeout"], None, s.max_gap, True))  # cycles: the drive's side of the gap limit
        writes += [
            (OD.MAX_TORQUE, None, min(65535, int(round(force_limit / s.rated_force * 1000))), False),
            *self._speed_writes(node, profile),
            (OD.QUICK_STOP_OPTION, None, 6, False),   # decelerate on the quick-stop ramp, stay in QUICK STOP ACTIVE
            (OD.SHUTDOWN_OPTION, None, 0, False),   # shutdown (at rest only): the power stage off, the brake holds
            (OD.DISABLE_OPERATION_OPTION, None, 1, False),   # disable operation: slow down, then off
            (OD.HALT_OPTION, None, 1, False),   # halt: slow down
            (OD.FAULT_REACTION_OPTION, None, 2, False),   # decelerate on the quick-stop ramp
            (OD.ABORT_CONNECTION, None, 1, False),   # communication lost (heartbeat): fault
            (OD.PRODUCER_HEARTBEAT, None, int(round(s.heartbeat_period * 1000)), False),
            (OD.CONSUMER_HEARTBEAT, 1, (s.master_node_id << 16) | int(round(s.heartbeat_timeout * 1000)), False),
        ]
        if mode == MODE_IP:
            writes.append((OD.IP_SUB_MODE, None, 0, False))  # linear interpolation
            writes += self._ip_buffer_writes(node)
        if s.sync_window is not None:
            writes.append((OD.SYNC_WINDOW, None, int(round(s.sync_window * 1e6)), False))
        elif has(od, OD.SYNC_WINDOW):  # the drive's own window: the freshness of its TPDOs is judged by it
            self.sync_windows[leg] = int(self._sdo_read(node, OD.SYNC_WINDOW)) * 1e-6
        for index, sub, value, required in writes:
            if not has(od, index, sub):
                if required:
                    raise ConfigurationError(f"node {node.id}: {object_name(index, sub)} missing from the drive's description; "
                                             f"{profile.describe()} needs it")
                skipped.append(object_name(index, sub))
                continue
            self._sdo_write(node, index, sub, value)
            if index == OD.SYNC_WINDOW:
                self.sync_windows[leg] = value * 1e-6
        if self.incremental(profile):
            self._homing_checks(leg, node, profile, supported)
            return True  # homed with the others, then its mode and PDOs (setup)
        self._set_mode(node, mode)
        self._map(leg, node)
        return False

    def _scaling_writes(self, node: canopen.RemoteNode, profile: DriveProfile) -> list[tuple[int, int | None, Any, bool]]:
        """The writes that make the drive's position unit ``count_scale`` m (the profile's way)."""
        s = self.settings
        if profile.scaling == "vendor":
            return [(profile.vendor["position_scale"], None, s.scale_pm, True)]
        if profile.scaling == "counts":
            if abs(profile.counts_per_metre * s.count_scale - 1.0) > 1e-9:
                raise ConfigurationError(f"node {node.id}: hil.count_scale = {s.count_scale:g} m, but {profile.describe()} "
                                         f"counts {profile.counts_per_metre} per metre; set count_scale = {1 / profile.counts_per_metre:g}")
            return []
        feed = profile.lead / s.count_scale
        if abs(feed - round(feed)) > 1e-6 * feed or not 1 <= round(feed) <= 2**32 - 1:
            raise ConfigurationError(f"node {node.id}: feed constant 0x6092 = lead {profile.lead:g} m / count_scale "
                                     f"{s.count_scale:g} m = {feed:g}: expected a whole number of position units up to 2^32 - 1")
        motor, shaft = profile.gear
        return [(OD.FEED_CONSTANT, 1, int(round(feed)), True), (OD.FEED_CONSTANT, 2, 1, True),
                (OD.GEAR_RATIO, 1, motor, False), (OD.GEAR_RATIO, 2, shaft, False)]

    def _ip_buffer_writes(self, node: canopen.RemoteNode) -> list[tuple[int, int | None, Any, bool]]:
        """Interpolated position's input buffer 0x60C4, where the drive has it: clear it (sub 6 =
        0), its size ``hil.ip_buffer`` records (sub 2; at most sub 1, read from the drive), a FIFO
        (sub 3 = 0), then enable it (sub 6 = 1)."""
        od, n = node.object_dictionary, self.settings.ip_buffer
        if not has(od, OD.IP_DATA_CONFIGURATION, 2):
            return []
        if has(od, OD.IP_DATA_CONFIGURATION, 1):
            most = int(self._sdo_read(node, OD.IP_DATA_CONFIGURATION, 1))
            if n > most:
                raise ConfigurationError(f"node {node.id}: hil.ip_buffer = {n} records, more than the drive's maximum buffer size "
                                         f"{object_name(OD.IP_DATA_CONFIGURATION, 1)} = {most}")
        index = OD.IP_DATA_CONFIGURATION
        return [(index, 6, 0, False), (index, 2, n, True), (index, 3, 0, False), (index, 6, 1, False)]

    def _speed_writes(self, node: canopen.RemoteNode, profile: DriveProfile) -> list[tuple[int, int | None, Any, bool]]:
        """0x6080 max motor speed (rpm) from the actuator speed limit, where the profile gives the lead."""
        if profile.lead is None:
            if has(node.object_dictionary, OD.MAX_MOTOR_SPEED):
                self.skipped.setdefault(node.id, []).append(f"{object_name(OD.MAX_MOTOR_SPEED)}: the profile has no lead")
            return []
        speed = min(float(self.limits.velocity), profile.max_speed or math.inf)
        motor, shaft = profile.gear
        rpm = speed / profile.lead * 60.0 * motor / shaft
        return [(OD.MAX_MOTOR_SPEED, None, min(2**32 - 1, int(math.ceil(rpm - 1e-9))), False)]

    def _set_mode(self, node: canopen.RemoteNode, mode: int) -> None:
        """0x6060 = mode, then 0x6061 polled until the drive shows it (as BaseNode402)."""
        self._sdo_write(node, OD.MODES_OF_OPERATION, None, mode)
        deadline = time.monotonic() + ENABLE_TIMEOUT
        while True:
            shown = self._sdo_read(node, OD.MODES_DISPLAY)
            if shown == mode:
                return
            if time.monotonic() >= deadline:
                raise ConfigurationError(f"node {node.id}: modes of operation display 0x6061 = {shown} for {ENABLE_TIMEOUT:g} s, "
                                         f"expected {mode} ({MODE_NAMES.get(mode, 'mode')})")
            time.sleep(ENABLE_POLL)

    def _homing_checks(self, leg: int, node: canopen.RemoteNode, profile: DriveProfile, supported: int) -> None:
        """What homing needs of the settings and of the drive (refused naming it)."""
        s, od = self.settings, node.object_dictionary
        if s.home_positions is None:
            raise ConfigurationError(f"node {node.id}: {profile.describe()} has an incremental encoder: hil.home_positions "
                                     "(the actuator positions homing establishes) is needed before theta0 is read")
        if not supported & MODE_BIT[MODE_HOMING]:
            raise ConfigurationError(f"node {node.id}: {object_name(OD.SUPPORTED_MODES)} = 0x{supported:08X} has no homing "
                                     f"(6, bit 5); the incremental encoder of {profile.describe()} needs it")
        needed = [(OD.HOMING_METHOD, None), (OD.HOME_OFFSET, None)]
        if profile.homing_method not in ON_THE_SPOT:
            needed += [(OD.HOMING_SPEEDS, 1), (OD.HOMING_SPEEDS, 2), (OD.HOMING_ACCELERATION, None)]
        for index, sub in needed:
            if not has(od, index, sub):
                raise ConfigurationError(f"node {node.id}: {object_name(index, sub)} missing from the drive's description; "
                                         f"homing method {profile.homing_method} needs it")

    def _home_all(self, legs: list[int]) -> None:
        """Homing (mode 6) of the drives with incremental encoders, all together: 0x6098 = the
        profile's method, 0x607C = the leg's home position, the speeds 0x6099:1/2 and acceleration
        0x609A (a method that moves), enable, start every drive (controlword bit 4), wait for
        homing attained and target reached on all of them within :func:`homing_timeout`, then
        shutdown; 0x6064 is valid from then on. A homing error or the time-out stops every drive
        (quick stop) and refuses the set-up.

        Homing on a switch moves the platform: it is run only when all six legs home with the same
        method, speeds and acceleration (the legs move together, at one speed, toward the same end:
        a platform that starts level moves vertically), started one after the other within a few
        SDO exchanges."""
        s, sc = self.settings, self.scaling
        profiles = [self.profile[self.nodes[leg].id] for leg in legs]
        moving = [p for p in profiles if p.homing_method not in ON_THE_SPOT]
        if moving:
            plans = {(p.homing_method, p.homing_switch_speed, p.homing_zero_speed, p.homing_acceleration) for p in profiles}
            if len(legs) != 6 or len(plans) != 1:
                raise ConfigurationError(
                    f"node {self.nodes[legs[0]].id}: homing method {moving[0].homing_method} moves the platform: all six legs must "
                    f"home together with one method, speeds and acceleration (homing: legs {', '.join(str(leg + 1) for leg in legs)}; "
                    f"plans {sorted(plans, key=str)})")
        for leg, profile in zip(legs, profiles):
            node = self.nodes[leg]
            self._sdo_write(node, OD.HOMING_METHOD, None, profile.homing_method)
            self._sdo_write(node, OD.HOME_OFFSET, None, sc.counts(s.home_positions[leg]))
            if profile.homing_method not in ON_THE_SPOT:
                self._sdo_write(node, OD.HOMING_SPEEDS, 1, max(1, int(round(profile.homing_switch_speed / s.count_scale))))
                self._sdo_write(node, OD.HOMING_SPEEDS, 2, max(1, int(round(profile.homing_zero_speed / s.count_scale))))
                self._sdo_write(node, OD.HOMING_ACCELERATION, None, max(1, int(round(profile.homing_acceleration / s.count_scale))))
            self._set_mode(node, MODE_HOMING)
            self._enable(node)
        timeout = max(homing_timeout(p, float(self.limits.stroke_max - self.limits.stroke_min)) for p in profiles)
        for leg in legs:  # start them together
            self._sdo_write(self.nodes[leg], OD.CONTROLWORD, None, int(Controlword.ENABLE_OPERATION) | CW_OPERATION_MODE)
        deadline = time.monotonic() + timeout
        done = SW_HOMING_ATTAINED | SW_TARGET_REACHED
        waiting = list(legs)
        while waiting:
            for leg in list(waiting):
                node = self.nodes[leg]
                sw = self._sdo_read(node, OD.STATUSWORD)
                if sw & SW_HOMING_ERROR:
                    self._stop_homing(legs)
                    raise ConfigurationError(f"node {node.id}: homing method {profiles[legs.index(leg)].homing_method}: homing "
                                             f"error (statusword 0x{sw:04X}); every homing drive quick-stopped")
                if sw & done == done:
                    waiting.remove(leg)
            if not waiting:
                break
            if time.monotonic() >= deadline:
                self._stop_homing(legs)
                raise ConfigurationError(
                    f"node {self.nodes[waiting[0]].id}: homing method {profiles[legs.index(waiting[0])].homing_method} not attained in "
                    f"{timeout:.3g} s (the time-out from the stroke and the homing speeds; not attained: nodes "
                    f"{', '.join(str(self.nodes[leg].id) for leg in waiting)}); every homing drive quick-stopped")
            time.sleep(ENABLE_POLL)
        for leg, profile in zip(legs, profiles):
            node = self.nodes[leg]
            self._sdo_write(node, OD.CONTROLWORD, None, int(Controlword.SHUTDOWN))
            self._wait_state(node, Controlword.SHUTDOWN, DriveState.READY_TO_SWITCH_ON)
            self.homed[node.id] = profile.homing_method

    def _stop_homing(self, legs: list[int]) -> None:
        """Quick stop (controlword 0x0002) to every homing drive, errors ignored (set-up fails anyway)."""
        for leg in legs:
            with contextlib.suppress(ConfigurationError):
                self._sdo_write(self.nodes[leg], OD.CONTROLWORD, None, int(Controlword.QUICK_STOP))

    def _map(self, leg: int, node: canopen.RemoteNode) -> None:
        """Write the PDO mapping of the settings (:data:`.protocol.MAPPINGS`, the target in 0x60C1:1
        in interpolated position) with canopen (disable, map, enable), the RPDO's deadline
        monitoring (event timer, sub-index 5: the gap limit) where the drive has it; every other
        PDO the drive has is disabled."""
        s, od = self.settings, node.object_dictionary
        deadline_ms = min(65535, int(math.ceil(s.max_gap * self.cycle * 1000.0 - 1e-9)))
        try:
            node.rpdo.read(from_od=True)
            node.tpdo.read(from_od=True)
            used = set()
            for layout in layouts_for(s.pdo_mapping, self.modes[leg]):
                m = (node.rpdo if layout.receive else node.tpdo)[layout.number]
                used.add((layout.receive, layout.number))
                m.clear()
                for index in layout.objects:
                    m.add_variable(index, mapped_sub(index))
                m.cob_id = layout.cob_base + node.id
                m.trans_type = 1  # synchronous, every SYNC
                if layout.receive:
                    comm = m.com_record.od.index
                    if has(od, comm, 5):
                        m.event_timer = deadline_ms  # no RPDO for this long: the drive faults (EMCY 0x8250)
                    else:
                        self.skipped.setdefault(node.id, []).append(f"{object_name(comm, 5)}: RPDO deadline monitoring")
                m.enabled = True
                m.save()
            for receive, maps in ((True, node.rpdo), (False, node.tpdo)):
                for number, m in maps.map.items():
                    if (receive, number) not in used and m.enabled:  # an unused PDO stays off the bus
                        m.enabled = False
                        m.save()
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as err:
            raise ConfigurationError(f"node {node.id}: PDO mapping refused ({err})") from err

    def state_of(self, node: canopen.RemoteNode) -> DriveState | None:
        return state_from_statusword(self._sdo_read(node, OD.STATUSWORD))

    def _wait_state(self, node: canopen.RemoteNode, cw: int, expected: DriveState) -> None:
        """Poll the statusword until the drive reports ``expected``, for up to ENABLE_TIMEOUT; the
        first read comes one poll interval after the command (a power stage takes its time)."""
        deadline = time.monotonic() + ENABLE_TIMEOUT
        while True:
            time.sleep(ENABLE_POLL)
            state = self.state_of(node)
            if state == expected:
                return
            if time.monotonic() >= deadline:
                raise ConfigurationError(
                    f"node {node.id}: controlword 0x{int(cw):04X} left the drive in {getattr(state, 'name', state)} for "
                    f"{ENABLE_TIMEOUT:g} s, expected {expected.name}")

    def _enable(self, node: canopen.RemoteNode) -> None:
        """CiA 402 state machine to OPERATION ENABLED by SDO, each step polled with a time-out
        (as canopen's BaseNode402); a drive in FAULT first gets a fault reset on a 0 -> 0x80
        edge of the controlword and must leave FAULT."""
        state = self.state_of(node)
        if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            self._sdo_write(node, OD.CONTROLWORD, None, Controlword.DISABLE_VOLTAGE)
            self._sdo_write(node, OD.CONTROLWORD, None, Controlword.FAULT_RESET)
            self._wait_state(node, Controlword.FAULT_RESET, DriveState.SWITCH_ON_DISABLED)
        for cw, expected in ((Controlword.SHUTDOWN, DriveState.READY_TO_SWITCH_ON),
                             (Controlword.SWITCH_ON, DriveState.SWITCHED_ON),
                             (Controlword.ENABLE_OPERATION, DriveState.OPERATION_ENABLED)):
            self._sdo_write(node, OD.CONTROLWORD, None, int(cw))
            self._wait_state(node, cw, expected)

    # -- cyclic ------------------------------------------------------------------------------------
    def start(self) -> None:
        """NMT start (all nodes): the drives go OPERATIONAL, PDOs flow from the next SYNC."""
        self._ip = [mode == MODE_IP for mode in self.modes] if MODE_IP in self.modes else None
        self._windowed = any(w > 0 for w in self.sync_windows)
        self.log.start_cyclic()
        self._send(frame(COB_NMT, bytes([0x01, 0x00])), None)  # start remote node
        for node in self.nodes:
            node.nmt.timestamp = 0.0  # supervised from the first SYNC on
        self._cyclic = True

    def _transmit(self, msg: can.Message, refused: can.CanError | None = None, bus: int = 0,
                  handle: can.BusABC | None = None) -> bool:
        """Send one frame on bus ``bus`` (through ``handle``, default the master's bus;
        ``refused``: the error its first send raised); a full transmit queue (ENOBUFS, "Transmit
        buffer full") is retried once, waiting up to a tenth of the cycle for room, and then
        counted as a lost frame: it is not bus-off. Any other send error is that bus failing
        (:attr:`bus_failures`)."""
        handle = self.bus if handle is None else handle
        if refused is None:
            try:
                handle.send(msg)
                return True
            except can.CanError as err:
                refused = err
        if not _queue_full(refused):
            self._fail(bus, str(refused) or type(refused).__name__)
            return False
        self.tx_queue_full += 1
        try:
            handle.send(msg, timeout=0.1 * self.cycle)
            return True
        except can.CanError as err:
            if not _queue_full(err):
                self._fail(bus, str(err) or type(err).__name__)
                return False
        self.tx_lost += 1
        return False

    def _send(self, msg: can.Message, node_id: int | None) -> bool:
        """Send a frame of the master's cyclic path and log it: a broadcast (``node_id`` None) on
        every bus that has not failed, each bus's copy logged with its bus."""
        if self.bus_failure is not None:
            return False
        if node_id is not None or len(self.members) == 1:
            bus = 0 if node_id is None else self.leg_bus[self._leg_of[node_id]]
            if self.bus_failures[bus] is not None or not self._transmit(msg, bus=bus):
                return False
            self.log.log(msg, rx=False, bus=bus)
        else:
            first = True
            for bus, handle in enumerate(self.members):
                if self.bus_failures[bus] is not None:
                    continue
                copy = msg if first else frame(msg.arbitration_id, msg.data)
                if self._transmit(copy, bus=bus, handle=handle):
                    self.log.log(copy, rx=False, bus=bus)
                    first = False
            if first:
                return False
        self.sent["broadcast" if node_id is None else node_id] += 1
        return True

    def begin_cycle(self, k: int, counter: int) -> None:
        """SYNC with the counter (and the master's heartbeat every heartbeat period)."""
        self._expected = counter
        self.late = [False] * 6
        self.repeated = [False] * 6
        self._sync_stamp = stamp = self.stamp()
        if self.window_clock and self._windowed:
            self._window_end = [stamp + w if w > 0 else math.inf for w in self.sync_windows]
        self._send(frame(COB_SYNC, bytes((counter,))), None)
        if k % self._heartbeat_every == 0:
            self._send(frame(HEARTBEAT_BASE + self.settings.master_node_id, bytes((NmtState.OPERATIONAL,))), None)

    def collect(self, deadline: float | None = None) -> None:
        """Read what arrived: everything waiting (deadline None, lockstep), or until every TPDO of
        this SYNC is in or ``time.perf_counter()`` passes the deadline (real time)."""
        recv, dispatch = self.bus.recv, self._dispatch
        if self.window_clock is None:
            self.window_clock = deadline is not None or self.stamp is not time.time
        if deadline is None:
            msg = recv(0.0)
            while msg is not None:
                dispatch(msg)
                msg = recv(0.0)
            return
        clock = time.perf_counter
        while True:
            if self.complete():
                msg = recv(0.0)
                if msg is None:
                    return
            else:
                left = deadline - clock()
                if left <= 0:
                    return
                msg = recv(left)
                if msg is None:
                    return
            dispatch(msg)

    def complete(self) -> bool:
        """Both TPDOs of every drive carry this cycle's SYNC counter."""
        e = self._expected
        return all(c.count(e) == 6 for c in self.counters)

    def fresh(self) -> tuple[list[bool], list[bool]]:
        """(positions fresh, forces fresh) per leg: the TPDO with the position (TPDO1), and the one
        with the torque actual (TPDO2 of the vendor mapping, else TPDO1; TPDO1's freshness when no
        TPDO carries it), received with this cycle's counter and not a repeat."""
        e, rep = self._expected, self.repeated
        f = [[c == e and not r for c, r in zip(counter, rep)] for counter in self.counters]
        return f[0], f[self._torque_tpdo]

    def account(self, fresh: tuple[list[bool], list[bool]]) -> None:
        """Count this cycle's lost feedback: each TPDO not received fresh (``fresh``: :meth:`fresh`)."""
        f1, f2 = fresh
        two = len(self.counters) > 1
        ids, lost, late_frames, late = self._ids, self.lost, self.late_frames, self.late
        for leg in range(6):
            if f1[leg] and f2[leg] and not late[leg]:
                continue
            nid = ids[leg]
            lost[nid] += (not f1[leg]) + (two and not f2[leg])
            late_frames[nid] += late[leg]

    def send_setpoints(self, controlword: int, theta: list[float], force: list[float]) -> None:
        """RPDO1 of every drive: controlword, target position (m -> counts), torque offset (N, when
        the mapping has it)."""
        cw = int(controlword)
        if self.bus_failure is not None:
            return
        send, log, sent, legs, failed = self.bus.send, self.log.log, self.sent, self.leg_bus, self.bus_failures
        counts, units, pack, cob, ff = self.scaling.counts, self.scaling.force_units, self._pack_rpdo, self._rpdo_cob, self._rpdo_ff
        ip = self._ip
        cw_ip = cw | CW_OPERATION_MODE if cw & 0x0F == 0x0F else cw  # interpolated position: bit 4 enables the interpolation
        for leg, nid in enumerate(self._ids):
            bus = legs[leg]
            if failed[bus] is not None:  # that drive's bus is off: it stops on its own
                continue
            c = cw_ip if ip and ip[leg] else cw
            data = pack(c, counts(theta[leg]), units(force[leg])) if ff else pack(c, counts(theta[leg]))
            msg = frame(cob + nid, data)
            try:
                send(msg)
            except can.CanError as err:
                if not self._transmit(msg, err, bus):  # retried once if the queue was full, else the bus failed
                    if self.bus_failure is not None:
                        return
                    continue
            log(msg, False, bus)
            sent[nid] += 1

    # -- end ---------------------------------------------------------------------------------------
    def shutdown(self) -> None:
        """NMT pre-operational for all nodes (PDOs stop); the bus stays open (the caller owns it)."""
        if self._notifier is not None:
            self._notifier.stop(timeout=5.0)
            self._notifier = None
        self._send(frame(COB_NMT, bytes([0x80, 0x00])), None)  # enter pre-operational
        self._cyclic = False


BOOT_ATTEMPTS = 3
"""NMT reset communication, to all and then to each drive that did not boot, at most this often."""
ENABLE_TIMEOUT = 1.0
"""Longest wait for a drive to reach the state a controlword asks for, s."""
ENABLE_POLL = 0.005


def homing_timeout(profile: DriveProfile, stroke: float) -> float:
    """The longest wait for homing attained, s: on the current position (35, 37) 1 s; on a switch
    1.5 times the time to search the whole stroke at 0x6099:1, to brake from it and to leave the
    switch over the braking distance at 0x6099:2 (with the accelerations at 0x609A), plus 0.5 s
    for the set-up's SDO exchanges."""
    if profile.homing_method in ON_THE_SPOT:
        return 1.0
    fast, slow, accel = profile.homing_switch_speed, profile.homing_zero_speed, profile.homing_acceleration
    motion = stroke / fast + 2.0 * fast / accel + fast ** 2 / (2.0 * accel) / slow + 2.0 * slow / accel
    return 1.5 * motion + 0.5


def interpolation_period(cycle: float) -> tuple[int, int]:
    """0x60C2 for a cycle (s): (value, index) with value * 10^index = cycle, value 1..255, the
    largest index that represents it exactly (2 ms: (2, -3))."""
    for index in (-3, -4, -5, -6):
        value = cycle / 10.0 ** index
        if abs(value - round(value)) < 1e-6 * max(1.0, value) and 1 <= round(value) <= 255:
            return int(round(value)), index
    raise ConfigurationError(f"drive cycle {cycle!r} s: not representable in 0x60C2 (value 1..255 times 10^-3..10^-6 s)")


# socketcan's error frame classes (linux/can/error.h) and controller states (data[1])
_CAN_ERR_CRTL = 0x00000004
_CAN_ERR_BUSOFF = 0x00000040
_CAN_ERR_RESTARTED = 0x00000100
_CTRL_RX_WARNING, _CTRL_TX_WARNING, _CTRL_RX_PASSIVE, _CTRL_TX_PASSIVE, _CTRL_ACTIVE = 0x04, 0x08, 0x10, 0x20, 0x40


_STATE_RANK = ["error active", "error warning", "error passive", "bus-off"]
"""The controller states from the best to the worst."""


def _queue_full(err: can.CanError) -> bool:
    """The error is a full transmit queue (socketcan's ENOBUFS, python-can's "Transmit buffer
    full"), a transient condition, not the controller leaving the bus."""
    return getattr(err, "error_code", None) == errno.ENOBUFS or "buffer" in str(err).lower()
