"""Units at the boundary.

Inside the project every quantity is SI (m, rad, s, kg, N). Configuration files may give a
value either as a plain number in the documented unit of its key, or as a string with a unit,
``"350 mm"`` or ``"20 deg"``. A string whose unit measures something else (``"20 kg"`` for a
length) is rejected with the key, the value and the expected kind of unit.
"""

from __future__ import annotations

import math
import re

# kind -> {unit spelling: factor to SI}
_UNITS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0},
    "mass": {"kg": 1.0, "g": 1e-3},
    "inertia": {"kg*m^2": 1.0, "kg m^2": 1.0, "kg.m^2": 1.0, "kg*mm^2": 1e-6},
    "velocity": {"m/s": 1.0, "mm/s": 1e-3},
    "acceleration": {"m/s^2": 1.0, "mm/s^2": 1e-3},
    "jerk": {"m/s^3": 1.0, "mm/s^3": 1e-3},
    "force": {"N": 1.0, "kN": 1e3},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
    "volume": {"m^3": 1.0},
    "ratio": {"": 1.0},
}

_NUMBER_UNIT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def to_si(key: str, value: object, kind: str, default_unit: str, error: type[Exception]) -> float:
    """Convert a configuration value of the given kind to SI.

    ``value`` is a number in ``default_unit`` or a string ``"<number> <unit>"``.
    Raises ``error`` naming ``key``, the value and what was expected.
    """
    table = _UNITS[kind]
    if isinstance(value, bool):
        raise error(f"{key} = {value!r}: expected a number in {default_unit or 'no unit'}")
    if isinstance(value, (int, float)):
        number, unit = float(value), default_unit
    elif isinstance(value, str):
        match = _NUMBER_UNIT.match(value)
        if not match:
            raise error(f"{key} = {value!r}: expected a number, optionally with a {kind} unit")
        number, unit = float(match.group(1)), match.group(2)
        if unit not in table:
            known = ", ".join(u for u in table if u) or "none"
            raise error(f"{key} = {value!r}: unit {unit!r} is not a {kind} unit (expected one of: {known})")
    else:
        raise error(f"{key} = {value!r}: expected a number in {default_unit or 'no unit'}")
    if not math.isfinite(number):
        raise error(f"{key} = {value!r}: expected a finite number")
    return number * table[unit]
