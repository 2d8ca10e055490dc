"""Units at the boundary.

Inside the project every quantity is SI (m, rad, s, kg, N). An input file may give a value
either as a plain number in the documented unit of its key, or as a string with a unit,
``"350 mm"`` or ``"20 deg"`` (a string without a unit is a number in the key's unit). The same
spellings are accepted for a kind of quantity in every file. A string whose unit measures
something else (``"20 kg"`` for a length) is rejected with the key, the value and the units
of the expected kind.
"""

from __future__ import annotations

import math
import re

from .exceptions import InputError

_DEG = math.pi / 180.0

# kind -> {unit spelling: factor to SI}; the first spelling is the SI unit
UNITS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6},
    "angle": {"rad": 1.0, "deg": _DEG},
    "mass": {"kg": 1.0, "g": 1e-3},
    "inertia": {"kg*m^2": 1.0, "kg m^2": 1.0, "kg.m^2": 1.0, "kg*mm^2": 1e-6},
    "velocity": {"m/s": 1.0, "mm/s": 1e-3},
    "angular_rate": {"rad/s": 1.0, "deg/s": _DEG},
    "acceleration": {"m/s^2": 1.0, "mm/s^2": 1e-3},
    "jerk": {"m/s^3": 1.0, "mm/s^3": 1e-3},
    "force": {"N": 1.0, "kN": 1e3},
    "moment": {"N*m": 1.0, "N m": 1.0},
    "stiffness": {"N/m": 1.0, "N/mm": 1e3},
    "damping": {"N*s/m": 1.0, "N s/m": 1.0},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
    "frequency": {"Hz": 1.0, "kHz": 1e3},
    "area": {"m^2": 1.0, "mm^2": 1e-6},
    "volume": {"m^3": 1.0},
    "ratio": {"": 1.0},
}

_NUMBER_UNIT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def _split(key: str, value: object, kind: str, unit: str) -> tuple[float, str]:
    """(number, unit it is in) of a file value; ``unit`` is the unit of a plain number."""
    table = UNITS[kind]
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise InputError(f"{key} = {value!r}: expected a number in {unit or 'no unit'}")
    if isinstance(value, str):
        match = _NUMBER_UNIT.match(value)
        if not match:
            article = "an" if kind[0] in "aeiou" else "a"
            raise InputError(f"{key} = {value!r}: expected a number, optionally with {article} {kind} unit")
        number, written = float(match.group(1)), match.group(2) or unit
        if written not in table:
            known = [u for u in table if u]
            expected = (", ".join(known[:-1]) + " or " + known[-1]) if len(known) > 1 else (known[0] if known else "no unit")
            raise InputError(f"{key} = {value!r}: unknown {kind} unit {written!r}; expected {expected}")
    else:
        number, written = float(value), unit
    if not math.isfinite(number):
        raise InputError(f"{key} = {value!r}: expected a finite number")
    return number, written


def to_si(key: str, value: object, kind: str, unit: str) -> float:
    """A file value of the given kind in SI: ``value`` is a number in ``unit`` or a string
    ``"<number> <unit>"``. Raises :class:`InputError` naming ``key``, the value and what was
    expected."""
    number, written = _split(key, value, kind, unit)
    return number * UNITS[kind][written]


def in_unit(key: str, value: object, kind: str, unit: str) -> float:
    """A file value of the given kind as a number in ``unit`` (exactly the number when it is
    written in that unit)."""
    number, written = _split(key, value, kind, unit)
    return number if written == unit else number * UNITS[kind][written] / UNITS[kind][unit]


def si_unit(kind: str) -> str:
    """The SI unit of a kind (its factor-1 spelling)."""
    return next(iter(UNITS[kind]))
