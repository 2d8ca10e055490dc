"""The bus load of a HIL schedule, computed from the settings before any bus is opened.

One drive cycle on the bus carries the SYNC (one byte: its counter), one RPDO per drive, the
drive's TPDOs of the mapping (:data:`~.protocol.MAPPINGS`), and the heartbeats of the drives and
of the master, one per heartbeat period each. A classical CAN frame with an 11-bit identifier
and ``n`` data bytes occupies 47 + 8 n bit times with the 3-bit intermission, and at most
(34 + 8 n - 1) // 4 more with worst-case bit stuffing (:func:`~.protocol.frame_bits`). The load
is those bits per cycle over the bits the bus carries in a cycle (``bitrate * cycle``).

>>> load = schedule_load(settings, 0.002)
>>> round(load.nominal, 3), round(load.worst_case, 3), round(load.frames, 1)   # the defaults
(0.732, 0.888, 14.4)

:func:`check_schedule` refuses a schedule above ``settings.max_bus_load`` nominal (InputError,
exit 2 at the command line) naming its load and a schedule that fits, and returns a warning
above :data:`WARN_LOAD`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hexapod.models.exceptions import InputError

from .protocol import MAPPINGS, frame_bits
from .settings import HilSettings

__all__ = ["WARN_LOAD", "BusLoad", "check_schedule", "schedule_load"]

WARN_LOAD = 0.60
"""Above this nominal load a schedule is accepted with a warning: a real bus needs room for
error frames and retransmissions (vendors plan for 40-80 % in cyclic modes)."""
SYNC_BYTES = 1
"""The SYNC carries its counter (0x1019 > 0)."""
HEARTBEAT_BYTES = 1


@dataclass(frozen=True)
class BusLoad:
    """The load of one bus: the frames of one drive cycle and their bits."""

    nodes: tuple[int, ...]
    """The drives on this bus (node ids)."""
    cycle: float
    """Drive cycle, s."""
    bitrate: int
    """bit/s."""
    frames: float
    """Frames per cycle (heartbeats as their average share of the cycle)."""
    bits_nominal: float
    """Bits per cycle without stuff bits."""
    bits_worst: float
    """Bits per cycle with worst-case bit stuffing."""
    mapping: str

    @property
    def nominal(self) -> float:
        return self.bits_nominal / (self.bitrate * self.cycle)

    @property
    def worst_case(self) -> float:
        return self.bits_worst / (self.bitrate * self.cycle)

    def as_dict(self) -> dict[str, Any]:
        return {"nodes": list(self.nodes), "cycle": self.cycle, "bitrate": self.bitrate, "mapping": self.mapping,
                "frames_per_cycle": round(self.frames, 4), "bits_nominal": round(self.bits_nominal, 3),
                "bits_worst_case": round(self.bits_worst, 3), "nominal": round(self.nominal, 4),
                "worst_case": round(self.worst_case, 4)}

    def describe(self) -> str:
        return (f"{self.nominal * 100:.0f} % nominal ({self.worst_case * 100:.0f} % with worst-case stuffing) of "
                f"{self.bitrate / 1e6:g} Mbit/s: {self.frames:.1f} frames per {self.cycle * 1e3:g} ms cycle, "
                f"{len(self.nodes)} drives, PDO mapping {self.mapping!r}")


def schedule_load(settings: HilSettings, cycle: float, *, mapping: str | None = None,
                  nodes: tuple[int, ...] | None = None) -> BusLoad:
    """The load of the schedule of ``settings`` (or with another ``mapping`` / ``nodes``) at
    drive cycle ``cycle`` (s) on one bus."""
    mapping = settings.pdo_mapping if mapping is None else mapping
    nodes = tuple(settings.node_ids) if nodes is None else nodes
    frames: list[tuple[int, float]] = [(SYNC_BYTES, 1.0)]  # (data bytes, frames per cycle)
    for layout in MAPPINGS[mapping]:
        frames.append((layout.struct.size, float(len(nodes))))
    frames.append((HEARTBEAT_BYTES, (len(nodes) + 1) * cycle / settings.heartbeat_period))
    nominal = sum(frame_bits(n)[0] * per for n, per in frames)
    worst = sum(frame_bits(n)[1] * per for n, per in frames)
    return BusLoad(nodes, float(cycle), settings.bitrate, sum(per for _, per in frames), nominal, worst, mapping)


def _fitting(settings: HilSettings, cycle: float) -> str:
    """A schedule that fits: another mapping at this cycle, else the shortest longer cycle in
    whole milliseconds (what drives accept for 0x60C2) with this mapping or the smallest one;
    the first under :data:`WARN_LOAD`, else the first under ``settings.max_bus_load``."""
    candidates = [(cycle, name) for name in MAPPINGS if name != settings.pdo_mapping]
    candidates += [(ms * 1e-3, name) for ms in range(1, 101) if ms * 1e-3 > cycle + 1e-12
                   for name in dict.fromkeys((settings.pdo_mapping, "csp"))]
    loads = [schedule_load(settings, c, mapping=name) for c, name in candidates]
    for top in (min(WARN_LOAD, settings.max_bus_load), settings.max_bus_load):
        for load in loads:
            if load.nominal <= top:
                where = "at this cycle" if load.cycle == cycle else f"with [drive] cycle = {load.cycle:g}"
                return f"hil.pdo_mapping = {load.mapping!r} {where} ({load.nominal * 100:.0f} % nominal)"
    return "a faster bus (bitrate) or fewer drives per bus"


def check_schedule(settings: HilSettings, cycle: float) -> tuple[BusLoad, str | None]:
    """The schedule's load and a warning above :data:`WARN_LOAD` (None below it); raises
    InputError above ``settings.max_bus_load``, naming the load and a schedule that fits."""
    load = schedule_load(settings, cycle)
    if load.nominal > settings.max_bus_load:
        raise InputError(
            f"bus load {load.describe()}: more than hil.max_bus_load = {settings.max_bus_load * 100:.0f} % of the bus; "
            f"a schedule that fits: {_fitting(settings, cycle)}")
    if load.nominal > WARN_LOAD:
        return load, (f"warning: bus load {load.nominal * 100:.0f} % nominal ({load.worst_case * 100:.0f} % worst case) "
                      f"is above {WARN_LOAD * 100:.0f} %: little room for error frames and retransmissions")
    return load, None
