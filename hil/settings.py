"""Settings of a HIL run: the bus, the CANopen protocol parameters, the supervision limits.

:class:`HilSettings` is a frozen dataclass in SI units, read and checked by
:mod:`hexapod.models.schema` (its keys: ``KEYS``). In a file (the ``[hil]`` table of a HIL
config file, ``hexapod hil --config FILE``, read by :func:`read_hil_config`) a value is a plain
number in the unit named in the attribute's documentation or a string with a unit
(``heartbeat_timeout = "50 ms"``). Unknown keys, values of the wrong type and out-of-range
values raise :class:`~hexapod.models.exceptions.InputError` naming the key, the index, the
value and the limit::

    >>> HilSettings.from_dict({"node_ids": [1, 2, 3, 4, 5, 5]})
    InputError: hil.node_ids[5] = 5: node id used twice (also hil.node_ids[4]); expected 6 distinct ids

The bus is chosen by configuration only (``interface``, ``channel``, ``bitrate``): ``virtual``
for tests and simulation, ``socketcan`` (or any python-can interface) on a real machine.
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from hexapod.models.exceptions import InputError
from hexapod.models.fileio import read_toml
from hexapod.models.schema import Key, Settings, Table, in_file, read_table

if TYPE_CHECKING:
    from .faults import Fault

__all__ = ["DRIVES", "ENCODERS", "HIL_CONFIG_KEYS", "HilSettings", "known_interfaces", "read_hil_config"]

MAPPING_NAMES = ("csp-ff", "csp", "vendor")
"""The names of :data:`hexapod.hil.protocol.MAPPINGS`."""
ENCODERS = ("absolute", "incremental")
"""``hil.encoders``: how the drives' position is made valid (docs/hil.md, "Homing")."""
DRIVES = ("simulated", "external")
"""``simulated``: this process runs six simulated CiA 402 drives and the plant on the same bus;
``external``: the drives are real (or another program's) and only the master runs here."""

_INT32 = 2**31 - 1
_UINT32 = 2**32 - 1
_channel_counter = itertools.count()
_MS = Key("time", "s", lo=0.001, hi=65.535)
"""A time that the protocol holds in whole milliseconds."""


def known_interfaces() -> tuple[str, ...]:
    """The interface names python-can accepts (``can.interfaces.VALID_INTERFACES``)."""
    from can.interfaces import VALID_INTERFACES

    return tuple(sorted(VALID_INTERFACES))


@dataclass(frozen=True)
class HilSettings(Settings):
    """Bus, protocol and supervision parameters of a HIL run (SI units)."""

    interface: str = "virtual"
    """python-can interface name: ``virtual`` (in-process, tests), ``socketcan``, ``pcan``, ..."""
    channel: str | None = None
    """Interface channel (``can0`` for socketcan). None with ``virtual``: a private channel name
    per run, so that concurrent runs in one process never hear each other; required otherwise."""
    bitrate: int = 1_000_000
    """Nominal bit rate, bit/s (passed to the interface; the virtual bus ignores it, but the
    summary's bus load is computed for it)."""
    drives: str = "simulated"
    """``simulated``: run the simulated drives and plant on the bus; ``external``: real drives."""
    node_ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    """CANopen node id of the drive of leg 1..6 (1..127, distinct)."""
    master_node_id: int = 127
    """Node id of the master's heartbeat (COB-ID 0x700 + id), consumed by the drives (0x1016)."""
    count_scale: float = 1e-7
    """Position scale, m per count (0.1 um by default) of 0x607A, 0x6064, 0x607D; velocity
    0x606C in counts/s, quick-stop deceleration 0x6085 in counts/s^2. A whole number of pm."""
    rated_force: float = 100.0
    """Rated force 0x6076, N: torque offset 0x60B2 and actual torque 0x6077 are int16 in
    thousandths of it (0.1 N with the default)."""
    heartbeat_period: float = 0.010
    """Heartbeat producer time (0x1017) of the drives and of the master, s (whole ms)."""
    heartbeat_timeout: float = 0.050
    """Heartbeat consumer time (0x1016) in both directions, s (whole ms): a node whose heartbeat
    is not heard for this long is lost."""
    max_gap: int = 10
    """Longest gap in fresh feedback that is bridged, drive cycles: a longer one, for any node,
    causes a controlled stop of all drives."""
    following_error_window: float = 5e-3
    """Following error window 0x6065 of the drives, m."""
    following_error_timeout: float = 0.010
    """Following error time out 0x6066, s (whole ms)."""
    sync_overflow: int = 240
    """Synchronous counter overflow value 0x1019: SYNC carries a counter 1..sync_overflow that
    the drives echo in their TPDOs (0x2001), so late and stale feedback is recognised."""
    sdo_timeout: float = 0.5
    """Time the master waits for one SDO response during set-up, s."""
    receive_window: float = 0.7
    """Real time only: fraction of the drive cycle the master waits for the TPDOs after SYNC."""
    stop_tail: float = 0.2
    """After a controlled stop has come to rest (or the master went bus-off), the run goes on for
    this long, so the drives' own reactions are in the log, then ends, s."""
    seed: int = 0
    """Seed of the fault injector's random numbers (frame loss)."""
    loss_window: float = 0.050
    """Frame-loss watchdog: the window over which each drive's missing feedback is counted, s."""
    max_loss: float = 0.3
    """Frame-loss watchdog: the largest fraction of a drive's cycles in ``loss_window`` without
    fresh feedback, in more than one gap; more causes a controlled stop (one long gap is
    ``max_gap``'s)."""
    rest_velocity: float = 1e-3
    """Normal end: the drives are disabled once every actuator's measured speed stayed below this
    for ``rest_cycles`` cycles (m/s)."""
    rest_timeout: float = 1.0
    """Normal end: the longest wait for rest before the drives are disabled anyway (an event), s."""
    pdo_mapping: str = "csp-ff"
    """The cyclic PDOs the master maps (:data:`~.protocol.MAPPINGS`): ``csp-ff`` (CiA 402
    objects, force feed-forward and torque actual), ``csp`` (the smallest), ``vendor`` (with
    the SYNC counter echo 0x2001 of the project's own drive)."""
    wire: bool = True
    """``virtual`` interface in lockstep only: model the wire (:mod:`~.wire`: each frame takes its bit time at
    ``bitrate``, arbitration by identifier, transmit queues of ``tx_queue`` frames); False:
    python-can's ``virtual`` bus, which delivers every frame at once."""
    tx_queue: int = 10
    """Wire model: frames each transmitter queues (socketcan's default txqueuelen)."""
    max_bus_load: float = 0.80
    """Highest nominal bus load of the schedule a run accepts (a fraction of the bit rate); a run
    above it is refused before any bus is opened. Raising it past 1 forces a schedule that the
    bus cannot carry (to rehearse what an overloaded bus does)."""

    drive_eds: str | None = None
    """The drives' device description (EDS or DCF; in a config file relative to its folder, on the
    command line to the working folder): the master writes only what it lists and the simulated drives take it as their object
    dictionary. None: the shipped standard-only drive (``cia402_drive.eds``)."""
    node_eds: tuple[str, ...] | None = None
    """Per leg 1..6, a description replacing ``drive_eds`` for that drive ("" keeps ``drive_eds``)."""
    drive_profiles: str | None = None
    """A drive profile file (:mod:`~.profiles`) whose profiles come before the shipped ones."""
    home_positions: tuple[float, ...] | None = None
    """Actuator positions of legs 1..6 that homing establishes (the home offset 0x607C), m; needed
    for drives whose profile says ``encoder = "incremental"``."""
    encoders: str | None = None
    """``incremental``: the simulated drives' encoders count from where they powered up, and the
    master homes every drive (mode 6) before reading θ0, whatever its profile says; ``absolute``:
    no drive is homed and the simulated encoders are absolute; None: each drive's profile says
    (``profile.encoder``; the simulated drives absolute)."""
    sync_window: float | None = None
    """Synchronous window length 0x1007, s (whole µs): written where the drive's description lists
    it; the drives send their TPDOs and take RPDOs only within it after SYNC, and the master
    judges a TPDO received later as late. None: the drive's own value is read (0: no window)."""
    ip_buffer: int = 1
    """Interpolated position, a drive whose description lists 0x60C4: the records its input
    buffer holds (0x60C4:02, a FIFO). 1 (default): a record is applied at the SYNC after it came,
    as in CSP; N adds N - 1 cycles of setpoint latency that the loop does not compensate."""
    buses: int = 1
    """Number of CAN buses the drives are split across (each with its own SYNC, heartbeats,
    load check and canopen network; the master is on every one)."""
    channels: tuple[str, ...] | None = None
    """The channel of each bus (``["can0", "can1"]``), as many as ``buses``; None: ``channel``
    for one bus, private channel names with ``virtual``; required otherwise."""
    nodes_per_bus: tuple[int, ...] | None = None
    """How many drives each bus carries, in leg order (``[3, 3]``: legs 1-3 on the first bus);
    None: as even a split as possible, the first buses taking one more."""
    fd: bool = False
    """CAN FD: every frame in FD format with bit-rate switch, the data phase at ``data_bitrate``
    (docs/hil.md, "CAN FD": what is and is not CANopen FD)."""
    data_bitrate: int = 5_000_000
    """CAN FD data-phase bit rate, bit/s (with ``fd``; at least ``bitrate``)."""

    _WHERE: ClassVar[str] = "hil"
    KEYS: ClassVar[dict[str, Key]] = {
        "interface": Key("str"), "channel": Key("str", optional=True), "bitrate": Key("int", "bit/s", lo=10_000, hi=8_000_000),
        "drives": Key("choice", choices=DRIVES), "node_ids": Key("int", lo=1, hi=127, length=6),
        "master_node_id": Key("int", lo=1, hi=127), "count_scale": Key("length", "m", lo=1e-12, hi=1e-3),
        "rated_force": Key("force", "N", lo=1e-3, lo_open=True, hi=4e6),
        "heartbeat_period": _MS, "heartbeat_timeout": _MS, "max_gap": Key("int", "cycles", lo=1, hi=100_000),
        "following_error_window": Key("length", "m", lo=0.0, lo_open=True, hi=1.0), "following_error_timeout": _MS,
        "sync_overflow": Key("int", lo=2, hi=240), "sdo_timeout": Key("time", "s", lo=0.0, lo_open=True, hi=60.0),
        "receive_window": Key("ratio", lo=0.0, lo_open=True, hi=1.0, hi_open=True),
        "stop_tail": Key("time", "s", lo=0.0, hi=3600.0), "seed": Key("int", lo=0, hi=2**63 - 1),
        "pdo_mapping": Key("choice", choices=MAPPING_NAMES),
        "loss_window": Key("time", "s", lo=0.0, lo_open=True, hi=60.0), "max_loss": Key("ratio", lo=0.0, hi=1.0),
        "rest_velocity": Key("velocity", "m/s", lo=0.0, lo_open=True, hi=10.0),
        "rest_timeout": Key("time", "s", lo=0.0, hi=600.0),
        "max_bus_load": Key("ratio", lo=0.0, lo_open=True, hi=10.0),
        "wire": Key("bool"), "tx_queue": Key("int", "frames", lo=1, hi=100_000),
        "drive_eds": Key("str", optional=True), "node_eds": Key("str", length=6, optional=True),
        "drive_profiles": Key("str", optional=True),
        "home_positions": Key("length", "m", lo=-100.0, hi=100.0, length=6, optional=True),
        "encoders": Key("choice", choices=ENCODERS, optional=True),
        "sync_window": Key("time", "s", lo=0.0, hi=4294.967295, optional=True),
        "ip_buffer": Key("int", "records", lo=1, hi=2**32 - 1),
        "buses": Key("int", lo=1, hi=6), "channels": Key("str", optional=True, max_length=6),
        "nodes_per_bus": Key("int", lo=1, hi=6, optional=True, max_length=6),
        "fd": Key("bool"), "data_bitrate": Key("int", "bit/s", lo=10_000, hi=16_000_000),
    }

    @classmethod
    def _check_combination(cls, v: dict[str, Any], w: str) -> None:
        names = known_interfaces()
        if v["interface"] not in names:
            raise InputError(f"{w}.interface = {v['interface']!r}: unknown python-can interface; expected one of {', '.join(names)}")
        if v["channel"] is not None and not v["channel"].strip():
            raise InputError(f"{w}.channel = {v['channel']!r}: expected a non-empty channel name")
        if v["channel"] is None and v["channels"] is None and v["buses"] == 1 and v["interface"] != "virtual":
            raise InputError(f"{w}.channel: required with interface {v['interface']!r} (e.g. can0 for socketcan)")
        seen: dict[int, int] = {}
        for i, n in enumerate(v["node_ids"]):
            if n in seen:
                raise InputError(f"{w}.node_ids[{i}] = {n}: node id used twice (also {w}.node_ids[{seen[n]}]); expected 6 distinct ids")
            seen[n] = i
        if v["master_node_id"] in seen:
            raise InputError(f"{w}.master_node_id = {v['master_node_id']}: also the node id of leg {seen[v['master_node_id']] + 1}")
        pm = v["count_scale"] / 1e-12
        if abs(pm - round(pm)) > 1e-6 * pm:
            raise InputError(f"{w}.count_scale = {v['count_scale']!r} m: expected a whole number of picometres per count")
        for name in ("heartbeat_period", "heartbeat_timeout", "following_error_timeout"):
            ms = v[name] * 1000.0
            if abs(ms - round(ms)) > 1e-6:
                raise InputError(f"{w}.{name} = {v[name]!r} s: expected a whole number of milliseconds")
        if v["heartbeat_timeout"] <= v["heartbeat_period"]:
            raise InputError(f"{w}.heartbeat_timeout = {v['heartbeat_timeout']:g} s: expected > heartbeat_period = {v['heartbeat_period']:g} s")
        buses, channels, split = v["buses"], v["channels"], v["nodes_per_bus"]
        if channels is not None:
            if len(channels) != buses:
                raise InputError(f"{w}.channels = {list(channels)!r}: {len(channels)} channels for {w}.buses = {buses}; "
                                 f"expected one channel per bus")
            for i, name in enumerate(channels):
                if not name.strip():
                    raise InputError(f"{w}.channels[{i}] = {name!r}: expected a non-empty channel name")
                if name in channels[:i]:
                    raise InputError(f"{w}.channels[{i}] = {name!r}: channel used twice; expected {buses} distinct channels")
            if v["channel"] is not None:
                raise InputError(f"{w}.channel = {v['channel']!r}: give the channels of the buses in {w}.channels only")
        elif buses > 1 and v["interface"] != "virtual":
            raise InputError(f"{w}.channels: required with {w}.buses = {buses} on interface {v['interface']!r} "
                             f"(e.g. [\"can0\", \"can1\"])")
        if split is not None:
            if len(split) != buses:
                raise InputError(f"{w}.nodes_per_bus = {list(split)!r}: {len(split)} entries for {w}.buses = {buses}; "
                                 f"expected one count per bus")
            if sum(split) != 6:
                raise InputError(f"{w}.nodes_per_bus = {list(split)!r}: {sum(split)} drives in all; expected 6")
        if v["encoders"] == "incremental" and v["home_positions"] is None:
            raise InputError(f"{w}.encoders = 'incremental': every drive is homed before theta0 is read; expected "
                             f"{w}.home_positions (the actuator positions homing establishes, --home-positions)")
        window = v["sync_window"]
        if window is not None and abs(window * 1e6 - round(window * 1e6)) > 1e-6:
            raise InputError(f"{w}.sync_window = {window!r} s: expected a whole number of microseconds (0x1007)")
        if v["fd"] and v["data_bitrate"] < v["bitrate"]:
            raise InputError(f"{w}.data_bitrate = {v['data_bitrate']} bit/s: expected >= bitrate = {v['bitrate']} bit/s")

    def check_external(self) -> None:
        """External drives are real ones: every leg needs its own device description (the master
        must not assume the simulated drive's); raises InputError naming ``drive_eds``."""
        w = self._WHERE
        if self.drives != "external":
            return
        for leg in range(6):
            own = self.node_eds[leg] if self.node_eds is not None else ""
            if not (own or self.drive_eds):
                raise InputError(f"{w}.drive_eds: required with {w}.drives = 'external' (--drive-eds FILE, or leg {leg + 1} "
                                 f"in {w}.node_eds): the real drives' EDS/DCF is the truth about them; the simulated "
                                 f"drive's description is not assumed")

    def check_machine(self, limits: Any, cycle: float) -> None:
        """The integer fields of the protocol hold this machine's values (raises InputError).

        limits: :class:`hexapod.models.Limits`; cycle: the drive cycle, s.
        """
        w = self._WHERE
        if self.sync_window is not None and self.sync_window >= cycle:
            raise InputError(f"{w}.sync_window = {self.sync_window:g} s: expected less than the drive cycle {cycle:g} s "
                             "(the synchronous PDOs of a SYNC go within the cycle), or 0 for none")
        s = self.count_scale
        for name, value, top in (("stroke", max(abs(limits.stroke_min), abs(limits.stroke_max)), _INT32),
                                 ("velocity", limits.velocity * 2, _INT32),
                                 ("acceleration", limits.acceleration, _UINT32),
                                 ("following_error_window", self.following_error_window, _UINT32)):
            if value / s > top:
                raise InputError(
                    f"{w}.count_scale = {s:g} m: {name} {value:g} is {value / s:.4g} counts, more than the "
                    f"{'int32' if top == _INT32 else 'uint32'} limit {top}; use a coarser scale")
        units = limits.force / self.rated_force * 1000.0
        if units > 32767:
            raise InputError(
                f"{w}.rated_force = {self.rated_force:g} N: the force limit {limits.force:g} N is {units:.0f} "
                "thousandths of it, more than the int16 limit 32767; use a larger rated force")
        if round(cycle * 1e6) < 1 or abs(cycle * 1e6 - round(cycle * 1e6)) > 1e-6:
            raise InputError(f"drive cycle = {cycle!r} s: expected a whole number of microseconds (0x1006)")
        hb_cycles = self.heartbeat_period / cycle
        if abs(hb_cycles - round(hb_cycles)) > 1e-9:
            raise InputError(f"{w}.heartbeat_period = {self.heartbeat_period:g} s: expected a whole number of drive cycles ({cycle:g} s)")

    # -- derived -------------------------------------------------------------------------------
    def eds_of(self, leg: int) -> Path:
        """The device description of the drive of leg ``leg`` (0..5)."""
        from .protocol import standard_eds_path

        own = self.node_eds[leg] if self.node_eds is not None else ""
        path = own or self.drive_eds
        return standard_eds_path() if path is None else Path(path)

    @property
    def scale_pm(self) -> int:
        """count_scale in whole picometres (manufacturer object 0x2100)."""
        return int(round(self.count_scale / 1e-12))

    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``can.Bus`` for this configuration (a fresh private channel for a
        virtual bus without a channel: call once per run and keep the result); the first bus of
        several (:meth:`buses_kwargs`)."""
        return self.buses_kwargs()[0]

    def buses_kwargs(self) -> list[dict[str, Any]]:
        """``can.Bus`` keyword arguments of each bus (fresh private channels for virtual buses
        without channels: call once per run and keep the result). With ``fd``: ``fd=True`` and
        ``data_bitrate``, as python-can's interfaces take them."""
        names = list(self.channels) if self.channels is not None else [self.channel] * self.buses
        out = []
        for name in names:
            if name is None:
                name = f"hexapod-hil-{os.getpid()}-{next(_channel_counter)}"
            kwargs: dict[str, Any] = {"interface": self.interface, "channel": name, "bitrate": self.bitrate}
            if self.fd:
                kwargs.update(fd=True, data_bitrate=self.data_bitrate)
            out.append(kwargs)
        return out

    @property
    def bus_nodes(self) -> tuple[tuple[int, ...], ...]:
        """The node ids on each bus, in leg order (``nodes_per_bus``, or an even split)."""
        return split_nodes(tuple(self.node_ids), self.buses, self.nodes_per_bus)


def split_nodes(nodes: tuple[int, ...], buses: int, counts: tuple[int, ...] | None = None) -> tuple[tuple[int, ...], ...]:
    """``nodes`` in order over ``buses`` buses, ``counts[i]`` on bus i (None: as evenly as
    possible, the first buses taking one more)."""
    if counts is None:
        base, extra = divmod(len(nodes), buses)
        counts = tuple(base + (i < extra) for i in range(buses))
    out, i = [], 0
    for n in counts:
        out.append(nodes[i:i + n])
        i += n
    return tuple(out)


HIL_CONFIG_KEYS: dict[str, Key | Table] = {"hil": Table(HilSettings.KEYS), "faults": Key("str")}
"""Every key of a HIL config file (``docs/files.md``); ``faults`` is a list of fault spec strings."""


def read_hil_config(path: str | Path | None, **overrides: Any) -> tuple[HilSettings, list[Fault]]:
    """The settings and faults of a HIL config file (``--config``: a ``[hil]`` table of
    :class:`HilSettings` keys and ``faults = ["SPEC", ...]``), None: the defaults and no faults.
    ``overrides`` that are not None (command-line flags, SI) replace the file's values; the
    faults are checked against the resulting node ids. Errors name the file."""
    from .faults import faults_from_config

    if path is None:
        return HilSettings.from_dict({}, **overrides), []
    data = read_toml(path)
    with in_file(path):
        top = read_table(data, HIL_CONFIG_KEYS, read=lambda name, key, raw: raw)  # faults: parsed below
        settings = HilSettings.from_dict(_relative_to(dict(top.get("hil", {})), Path(path).parent), **overrides)
        return settings, faults_from_config(top.get("faults", []), settings.node_ids)


def _relative_to(table: dict[str, Any], folder: Path) -> dict[str, Any]:
    """The file paths of a ``[hil]`` table (``drive_eds``, ``node_eds``, ``drive_profiles``)
    relative to the config file's folder, as every other path in an input file."""
    def resolve(value: Any) -> Any:
        return str(folder / value) if isinstance(value, str) and value and not Path(value).is_absolute() else value

    for name in ("drive_eds", "drive_profiles"):
        if name in table:
            table[name] = resolve(table[name])
    if isinstance(table.get("node_eds"), list):
        table["node_eds"] = [resolve(v) for v in table["node_eds"]]
    return table
