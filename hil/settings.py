"""Settings of a HIL run: the bus, the CANopen protocol parameters, the supervision limits.

:class:`HilSettings` is a frozen dataclass in SI units. In a file (the ``[hil]`` table of a
scenario TOML, or ``--hil FILE``) a value is a plain number in the unit named in the attribute's
documentation or a string with a unit (``heartbeat_timeout = "50 ms"``). Unknown keys, values of
the wrong type and out-of-range values raise :class:`~hexapod.hil.exceptions.HilInputError`
naming the key, the index, the value and the limit::

    >>> HilSettings.from_dict({"node_ids": [1, 2, 3, 4, 5, 5]})
    HilInputError: hil.node_ids[5] = 5: node id used twice (also hil.node_ids[4]); expected 6 distinct ids

The bus is chosen by configuration only (``interface``, ``channel``, ``bitrate``): ``virtual``
for tests and simulation, ``socketcan`` (or any python-can interface) on a real machine.
"""

from __future__ import annotations

import math
import os
import itertools
from dataclasses import dataclass, fields
from typing import Any, ClassVar

from hexapod.models.units import to_si

from .exceptions import HilInputError

__all__ = ["DRIVES", "HilSettings", "known_interfaces"]

DRIVES = ("simulated", "external")
"""``simulated``: this process runs six simulated CiA 402 drives and the plant on the same bus;
``external``: the drives are real (or another program's) and only the master runs here."""

_INT32 = 2**31 - 1
_UINT32 = 2**32 - 1
_channel_counter = itertools.count()


def known_interfaces() -> tuple[str, ...]:
    """The interface names python-can accepts (``can.interfaces.VALID_INTERFACES``)."""
    from can.interfaces import VALID_INTERFACES

    return tuple(sorted(VALID_INTERFACES))


@dataclass(frozen=True)
class HilSettings:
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

    _WHERE: ClassVar[str] = "hil"

    # -- checks --------------------------------------------------------------------------------
    def __post_init__(self) -> None:
        w = self._WHERE
        names = known_interfaces()
        if not isinstance(self.interface, str) or self.interface not in names:
            raise HilInputError(f"{w}.interface = {self.interface!r}: unknown python-can interface; expected one of {', '.join(names)}")
        if self.channel is not None and (not isinstance(self.channel, str) or not self.channel.strip()):
            raise HilInputError(f"{w}.channel = {self.channel!r}: expected a non-empty channel name")
        if self.channel is None and self.interface != "virtual":
            raise HilInputError(f"{w}.channel: required with interface {self.interface!r} (e.g. can0 for socketcan)")
        _int_in(f"{w}.bitrate", self.bitrate, 10_000, 8_000_000, "bit/s")
        if self.drives not in DRIVES:
            raise HilInputError(f"{w}.drives = {self.drives!r}: expected one of {', '.join(DRIVES)}")
        ids = self.node_ids
        if isinstance(ids, (str, bytes)) or not hasattr(ids, "__len__") or len(ids) != 6:
            raise HilInputError(f"{w}.node_ids = {ids!r}: expected 6 node ids, one per leg")
        seen: dict[int, int] = {}
        for i, n in enumerate(ids):
            _int_in(f"{w}.node_ids[{i}]", n, 1, 127, "")
            if n in seen:
                raise HilInputError(f"{w}.node_ids[{i}] = {n}: node id used twice (also {w}.node_ids[{seen[n]}]); expected 6 distinct ids")
            seen[n] = i
        object.__setattr__(self, "node_ids", tuple(int(n) for n in ids))
        _int_in(f"{w}.master_node_id", self.master_node_id, 1, 127, "")
        if self.master_node_id in seen:
            raise HilInputError(f"{w}.master_node_id = {self.master_node_id}: also the node id of leg {seen[self.master_node_id] + 1}")
        _float_in(f"{w}.count_scale", self.count_scale, 1e-12, 1e-3, "m", lo_open=False)
        pm = self.count_scale / 1e-12
        if abs(pm - round(pm)) > 1e-6 * pm:
            raise HilInputError(f"{w}.count_scale = {self.count_scale!r} m: expected a whole number of picometres per count")
        _float_in(f"{w}.rated_force", self.rated_force, 1e-3, 4e6, "N")
        for name in ("heartbeat_period", "heartbeat_timeout", "following_error_timeout"):
            _whole_ms(f"{w}.{name}", getattr(self, name), 0.001, 65.535)
        if self.heartbeat_timeout <= self.heartbeat_period:
            raise HilInputError(f"{w}.heartbeat_timeout = {self.heartbeat_timeout:g} s: expected > heartbeat_period = {self.heartbeat_period:g} s")
        _int_in(f"{w}.max_gap", self.max_gap, 1, 100_000, "cycles")
        _float_in(f"{w}.following_error_window", self.following_error_window, 0.0, 1.0, "m")
        _int_in(f"{w}.sync_overflow", self.sync_overflow, 2, 240, "")
        _float_in(f"{w}.sdo_timeout", self.sdo_timeout, 0.0, 60.0, "s")
        _float_in(f"{w}.receive_window", self.receive_window, 0.0, 1.0, "", hi_open=True)
        _float_in(f"{w}.stop_tail", self.stop_tail, 0.0, 3600.0, "s", lo_open=False)
        _int_in(f"{w}.seed", self.seed, 0, 2**63 - 1, "")

    def check_machine(self, limits: Any, cycle: float) -> None:
        """The integer fields of the protocol hold this machine's values (raises HilInputError).

        limits: :class:`hexapod.models.Limits`; cycle: the drive cycle, s.
        """
        w = self._WHERE
        s = self.count_scale
        for name, value, top in (("stroke", max(abs(limits.stroke_min), abs(limits.stroke_max)), _INT32),
                                 ("velocity", limits.velocity * 2, _INT32),
                                 ("acceleration", limits.acceleration, _UINT32),
                                 ("following_error_window", self.following_error_window, _UINT32)):
            if value / s > top:
                raise HilInputError(
                    f"{w}.count_scale = {s:g} m: {name} {value:g} is {value / s:.4g} counts, more than the "
                    f"{'int32' if top == _INT32 else 'uint32'} limit {top}; use a coarser scale")
        units = limits.force / self.rated_force * 1000.0
        if units > 32767:
            raise HilInputError(
                f"{w}.rated_force = {self.rated_force:g} N: the force limit {limits.force:g} N is {units:.0f} "
                "thousandths of it, more than the int16 limit 32767; use a larger rated force")
        if round(cycle * 1e6) < 1 or abs(cycle * 1e6 - round(cycle * 1e6)) > 1e-6:
            raise HilInputError(f"drive cycle = {cycle!r} s: expected a whole number of microseconds (0x1006)")
        hb_cycles = self.heartbeat_period / cycle
        if abs(hb_cycles - round(hb_cycles)) > 1e-9:
            raise HilInputError(f"{w}.heartbeat_period = {self.heartbeat_period:g} s: expected a whole number of drive cycles ({cycle:g} s)")

    # -- derived -------------------------------------------------------------------------------
    @property
    def scale_pm(self) -> int:
        """count_scale in whole picometres (manufacturer object 0x2100)."""
        return int(round(self.count_scale / 1e-12))

    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``can.Bus`` for this configuration (a fresh private channel for a
        virtual bus without a channel: call once per run and keep the result)."""
        channel = self.channel
        if channel is None:
            channel = f"hexapod-hil-{os.getpid()}-{next(_channel_counter)}"
        return {"interface": self.interface, "channel": channel, "bitrate": self.bitrate}

    # -- from a file ---------------------------------------------------------------------------
    _KINDS: ClassVar[dict[str, tuple[str, str]]] = {
        "interface": ("str", ""), "channel": ("str", ""), "drives": ("str", ""),
        "bitrate": ("int", "bit/s"), "node_ids": ("ints", ""), "master_node_id": ("int", ""),
        "count_scale": ("length", "m"), "rated_force": ("force", "N"),
        "heartbeat_period": ("time", "s"), "heartbeat_timeout": ("time", "s"), "max_gap": ("int", "cycles"),
        "following_error_window": ("length", "m"), "following_error_timeout": ("time", "s"),
        "sync_overflow": ("int", ""), "sdo_timeout": ("time", "s"), "receive_window": ("ratio", ""),
        "stop_tail": ("time", "s"), "seed": ("int", ""),
    }

    @classmethod
    def from_dict(cls, table: dict[str, Any], where: str = "hil", **overrides: Any) -> "HilSettings":
        """Settings from a parsed TOML table (missing keys keep their defaults); ``overrides``
        (e.g. from command-line flags, already in SI) replace table values."""
        if not isinstance(table, dict):
            raise HilInputError(f"{where} = {table!r}: expected a table [{where}]")
        names = [f.name for f in fields(cls)]
        values: dict[str, Any] = {}
        for key, raw in table.items():
            if key not in cls._KINDS:
                raise HilInputError(f"unknown key {where}.{key}: expected one of {', '.join(names)}")
            kind, unit = cls._KINDS[key]
            name = f"{where}.{key}"
            if kind == "str":
                if not isinstance(raw, str):
                    raise HilInputError(f"{name} = {raw!r}: expected a string")
                values[key] = raw
            elif kind == "int":
                values[key] = _as_int(name, raw)
            elif kind == "ints":
                if not isinstance(raw, list):
                    raise HilInputError(f"{name} = {raw!r}: expected a list of 6 node ids")
                values[key] = tuple(_as_int(f"{name}[{i}]", v) for i, v in enumerate(raw))
            else:
                values[key] = to_si(name, raw, kind, unit, HilInputError)
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)


def _as_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise HilInputError(f"{name} = {value!r}: expected a whole number")
    return value


def _int_in(name: str, value: Any, lo: int, hi: int, unit: str) -> None:
    u = f" {unit}" if unit else ""
    if isinstance(value, bool) or not isinstance(value, int):
        raise HilInputError(f"{name} = {value!r}: expected a whole number{u}")
    if not lo <= value <= hi:
        raise HilInputError(f"{name} = {value}: expected {lo} <= value <= {hi}{u}")


def _float_in(name: str, value: Any, lo: float, hi: float, unit: str, lo_open: bool = True, hi_open: bool = False) -> None:
    u = f" {unit}" if unit else ""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise HilInputError(f"{name} = {value!r}: expected a finite number{u}")
    bad_lo = value <= lo if lo_open else value < lo
    bad_hi = value >= hi if hi_open else value > hi
    if bad_lo or bad_hi:
        raise HilInputError(f"{name} = {value!r}: expected {'>' if lo_open else '>='} {lo:g}{u} and {'<' if hi_open else '<='} {hi:g}{u}")


def _whole_ms(name: str, value: Any, lo: float, hi: float) -> None:
    _float_in(name, value, lo, hi, "s", lo_open=False)
    ms = value * 1000.0
    if abs(ms - round(ms)) > 1e-6:
        raise HilInputError(f"{name} = {value!r} s: expected a whole number of milliseconds")
