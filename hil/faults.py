"""Fault injection: the fault specs of ``hexapod hil --fault`` (what they do: :mod:`.faultbus`).

A spec is ``KIND:key=value,key=value`` (times in s from the first control cycle, node = CANopen
node id)::

    loss:rate=0.05[,node=N][,at=T][,duration=D]   each frame to or from the drives is lost with
                                                   probability rate (seeded)
    burst:at=2.0,cycles=20                         nothing gets through, both ways, for 20 cycles
    delay:cycles=2[,node=N][,at=T][,duration=D]    the drives' TPDOs arrive 2 cycles late
    heartbeat:node=3,at=1.5                        node 3 stops producing its heartbeat
    drive-fault:node=5,at=2.5[,code=0x2310]        node 5 goes to FAULT (EMCY with that code)
    spike:node=2,at=1.0,counts=50000               one TPDO1 of node 2 reports its position
                                                   off by 50000 counts (the servo is unaffected)
    stale:node=4,at=3.0[,duration=D]               node 4 repeats its last TPDOs unchanged
    bus-off:at=4.0[,bus=2]                         the master's controller of bus 2 (default 1, in
                                                   the order of hil.buses) goes bus-off: it can
                                                   neither send nor receive on it from then on

Where faults act: frame loss, bursts and delays are applied where the drives receive and
transmit (a frame lost towards a drive was sent by the master and is in its CAN log; a frame
lost from a drive never reached the master); ``spike`` and ``stale`` corrupt what a drive
reports, not what its servo sees; ``bus-off`` acts on the master's handle of that bus (the other
buses go on). Faults never
act before the first control cycle (set-up is clean).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from hexapod.models.exceptions import InputError
from hexapod.models.schema import Key, Table, read_table

__all__ = ["FAULT_KEYS", "FAULT_KINDS", "Fault", "check_fault_buses", "parse_fault", "faults_from_config"]

_INT32 = 2**31 - 1
_LONGEST = 1e6
"""Largest fault time and duration, s (a run is far shorter: these keep t / cycle an integer)."""
_AT = Key("time", "s", lo=0.0, hi=_LONGEST)
_NODE = Key("int")  # one of the drives' node ids (checked in parse_fault)
_DURATION = Key("time", "s", lo=0.0, lo_open=True, hi=_LONGEST)
_CYCLES = Key("int", "cycles", lo=1, hi=1_000_000, required=True)
_REQUIRED_AT, _REQUIRED_NODE = dataclasses.replace(_AT, required=True), dataclasses.replace(_NODE, required=True)
FAULT_KEYS: dict[str, dict[str, Key | Table]] = {
    "loss": {"rate": Key("ratio", lo=0.0, lo_open=True, hi=1.0, required=True), "node": _NODE, "at": _AT, "duration": _DURATION},
    "burst": {"at": _REQUIRED_AT, "cycles": _CYCLES},
    "delay": {"cycles": _CYCLES, "node": _NODE, "at": _AT, "duration": _DURATION},
    "heartbeat": {"node": _REQUIRED_NODE, "at": _REQUIRED_AT},
    "drive-fault": {"node": _REQUIRED_NODE, "at": _REQUIRED_AT, "code": Key("int", lo=0x1000, hi=0xFFFF)},
    "spike": {"node": _REQUIRED_NODE, "at": _REQUIRED_AT, "counts": Key("int", lo=-_INT32, hi=_INT32, required=True)},
    "stale": {"node": _REQUIRED_NODE, "at": _REQUIRED_AT, "duration": _DURATION},
    "bus-off": {"at": _REQUIRED_AT, "bus": Key("int", lo=1, hi=6)},
}
"""The keys of each kind of fault spec (``docs/files.md``); a missing key has the default of :class:`Fault`."""
FAULT_KINDS = tuple(FAULT_KEYS)


@dataclass(frozen=True)
class Fault:
    """One injected fault (SI: times in s)."""

    kind: str
    """One of :data:`FAULT_KINDS`."""
    at: float = 0.0
    """Start time, s from the first control cycle."""
    node: int | None = None
    """CANopen node id, None: every drive."""
    rate: float = 0.0
    """loss: probability of losing each frame."""
    cycles: int = 0
    """burst: length in drive cycles; delay: latency in drive cycles."""
    duration: float = math.inf
    """loss, delay, stale: how long the fault lasts, s."""
    counts: int = 0
    """spike: offset of the reported position, counts."""
    code: int = 0x2310
    """drive-fault: EMCY error code."""
    bus: int | None = None
    """bus-off: the bus, 1-based in the order of ``hil.buses`` (None: bus 1)."""
    spec: str = ""
    """The text the fault was parsed from."""

    def describe(self) -> str:
        return self.spec or self.kind


def parse_fault(spec: str, node_ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6), where: str = "--fault") -> Fault:
    """Parse ``KIND:key=value,...``; raises InputError naming the spec, the key, the value and
    the limit. Values are numbers in the key's unit or carry a unit (``at=1500 ms``)."""
    where = f"{where} {spec!r}" if where.startswith("--") else f"{where} = {spec!r}"
    if not isinstance(spec, str) or not spec.strip():
        raise InputError(f"{where}: expected KIND:key=value,... with KIND one of {', '.join(FAULT_KINDS)}")
    text = spec.strip()
    kind, _, rest = text.partition(":")
    kind = kind.strip()
    if kind not in FAULT_KEYS:
        raise InputError(f"{where}: unknown fault kind {kind!r}; expected one of {', '.join(FAULT_KINDS)}")
    keys = FAULT_KEYS[kind]
    given: dict[str, Any] = {}
    for item in filter(None, (p.strip() for p in rest.split(","))):
        key, eq, raw = (t.strip() for t in item.partition("="))
        if not eq or not raw:
            raise InputError(f"{where}: {item!r} is not key=value")
        if key in given:
            raise InputError(f"{where}: key {key!r} given twice")
        given[key] = _number(keys.get(key), raw)
    try:
        values = read_table(given, keys)
    except InputError as err:
        raise InputError(f"{where}: {err}") from None
    if values.get("node") is not None and values["node"] not in node_ids:
        raise InputError(f"{where}: node = {values['node']!r}: expected one of the drives' node ids {', '.join(map(str, node_ids))}")
    if values.get("counts") == 0:
        raise InputError(f"{where}: counts = 0: expected a non-zero count within int32")
    return Fault(kind=kind, spec=text, **values)


def check_fault_buses(faults: list[Fault], buses: int) -> None:
    """Every fault's ``bus`` is one of the ``buses`` buses (InputError naming the spec otherwise)."""
    for f in faults:
        if f.bus is not None and not 1 <= f.bus <= buses:
            raise InputError(f"--fault {f.describe()!r}: bus = {f.bus}: expected 1..{buses} (hil.buses = {buses})")


def _number(key: Key | Table | None, raw: str) -> Any:
    """The text of a value as the number it spells (hexadecimal for whole numbers too), else as
    written (a value with a unit, or a bad one that the key's check names)."""
    if not isinstance(key, Key):
        return raw
    try:
        return int(raw, 0) if key.kind == "int" else float(raw)
    except ValueError:
        return raw


def faults_from_config(items: list[Any], node_ids: tuple[int, ...], where: str = "faults") -> list[Fault]:
    """Faults from a config list of spec strings (a HIL config's ``faults = [...]``)."""
    if not isinstance(items, list):
        raise InputError(f"{where} = {items!r}: expected a list of fault specs")
    return [parse_fault(s, node_ids, f"{where}[{i}]") for i, s in enumerate(items)]
