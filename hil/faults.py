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
    bus-off:at=4.0                                 the master's controller goes bus-off: it can
                                                   neither send nor receive from then on

Where faults act: frame loss, bursts and delays are applied where the drives receive and
transmit (a frame lost towards a drive was sent by the master and is in its CAN log; a frame
lost from a drive never reached the master); ``spike`` and ``stale`` corrupt what a drive
reports, not what its servo sees; ``bus-off`` acts on the master's bus handle. Faults never
act before the first control cycle (set-up is clean).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .exceptions import HilInputError
from .faultbus import BusOffBus, FaultInjector

__all__ = ["FAULT_KINDS", "Fault", "FaultInjector", "BusOffBus", "parse_fault", "faults_from_config"]

# kind -> (required keys, optional keys with defaults)
_KEYS: dict[str, tuple[tuple[str, ...], dict[str, Any]]] = {
    "loss": (("rate",), {"node": None, "at": 0.0, "duration": math.inf}),
    "burst": (("at", "cycles"), {}),
    "delay": (("cycles",), {"node": None, "at": 0.0, "duration": math.inf}),
    "heartbeat": (("node", "at"), {}),
    "drive-fault": (("node", "at"), {"code": 0x2310}),
    "spike": (("node", "at", "counts"), {}),
    "stale": (("node", "at"), {"duration": math.inf}),
    "bus-off": (("at",), {}),
}
FAULT_KINDS = tuple(_KEYS)
_INT_KEYS = {"node", "cycles", "counts", "code"}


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
    spec: str = ""
    """The text the fault was parsed from."""

    def describe(self) -> str:
        return self.spec or self.kind


def parse_fault(spec: str, node_ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6), where: str = "--fault") -> Fault:
    """Parse ``KIND:key=value,...``; raises HilInputError naming the key, the value and the limit."""
    if not isinstance(spec, str) or not spec.strip():
        raise HilInputError(f"{where} {spec!r}: expected KIND:key=value,... with KIND one of {', '.join(FAULT_KINDS)}")
    text = spec.strip()
    kind, _, rest = text.partition(":")
    kind = kind.strip()
    if kind not in _KEYS:
        raise HilInputError(f"{where} {spec!r}: unknown fault kind {kind!r}; expected one of {', '.join(FAULT_KINDS)}")
    required, optional = _KEYS[kind]
    values: dict[str, Any] = dict(optional)
    given: set[str] = set()
    for item in filter(None, (p.strip() for p in rest.split(","))):
        key, eq, raw = item.partition("=")
        key, raw = key.strip(), raw.strip()
        if not eq or not raw:
            raise HilInputError(f"{where} {spec!r}: {item!r} is not key=value")
        if key not in required and key not in optional:
            raise HilInputError(f"{where} {spec!r}: unknown key {key!r} for {kind}; expected {', '.join((*required, *optional))}")
        if key in given:
            raise HilInputError(f"{where} {spec!r}: key {key!r} given twice")
        given.add(key)
        values[key] = _number(where, spec, key, raw)
    missing = [k for k in required if k not in given]
    if missing:
        raise HilInputError(f"{where} {spec!r}: {kind} needs {', '.join(missing)}")
    _check(where, spec, kind, values, node_ids)
    return Fault(kind=kind, spec=text, **values)


def _number(where: str, spec: str, key: str, raw: str) -> float | int:
    try:
        if key in _INT_KEYS:
            return int(raw, 0)
        value = float(raw)
    except ValueError:
        what = "a whole number" if key in _INT_KEYS else "a number"
        raise HilInputError(f"{where} {spec!r}: {key} = {raw!r}: expected {what}") from None
    if not math.isfinite(value):
        raise HilInputError(f"{where} {spec!r}: {key} = {raw!r}: expected a finite number")
    return value


def _check(where: str, spec: str, kind: str, v: dict[str, Any], node_ids: tuple[int, ...]) -> None:
    def bad(key: str, limit: str) -> HilInputError:
        return HilInputError(f"{where} {spec!r}: {key} = {v[key]!r}: expected {limit}")

    if "at" in v and v["at"] < 0:
        raise bad("at", ">= 0 s")
    if v.get("node") is not None and v["node"] not in node_ids:
        raise bad("node", f"one of the drives' node ids {', '.join(map(str, node_ids))}")
    if kind == "loss" and not 0.0 < v["rate"] <= 1.0:
        raise bad("rate", "0 < rate <= 1")
    if kind in ("burst", "delay") and not 1 <= v["cycles"] <= 1_000_000:
        raise bad("cycles", "1 <= cycles <= 1000000")
    if "duration" in v and not v["duration"] > 0:
        raise bad("duration", "> 0 s")
    if kind == "spike" and not (v["counts"] != 0 and abs(v["counts"]) < 2**31):
        raise bad("counts", "a non-zero count within int32")
    if kind == "drive-fault" and not 0x1000 <= v["code"] <= 0xFFFF:
        raise bad("code", "an EMCY error code 0x1000..0xFFFF")


def faults_from_config(items: list[Any], node_ids: tuple[int, ...], where: str = "faults") -> list[Fault]:
    """Faults from a config list of spec strings (a scenario's ``faults = [...]``)."""
    if not isinstance(items, list):
        raise HilInputError(f"{where} = {items!r}: expected a list of fault specs")
    return [parse_fault(s, node_ids, f"{where}[{i}]") for i, s in enumerate(items)]
