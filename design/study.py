"""The study file of a design sweep (TOML), validated before any work starts.

```toml
machine = "reference"          # or a path to a machine TOML (relative to the study file)
[design]                       # [min, max, count]; angles in degrees
l     = [0.30, 0.45, 4]
psi_p = [10, 40, 4]
psi_b = [60, 110, 4]
ratio = [0.4, 0.7, 4]          # R_p / R_b
[poses]
x = [-0.08, 0.08, 9]
y = [-0.08, 0.08, 9]
z = [0.30, 0.50, 5]
roll = [-15, 15, 5]
pitch = [-15, 15, 5]
yaw = [-15, 15, 5]
[criteria]
eps = [0.0, 0.004]             # a number or a list, m^3
# alpha_max = 45               # degrees; omitted = not applied, as in the paper
```

Every axis is ``linspace(min, max, count)`` inclusive; count = 1 means the single value min
(and max must equal min). R_b and the stroke come from the machine. The sizes are bounded
before any work: :data:`MAX_COUNT` values per axis, :data:`MAX_DESIGNS` designs,
:data:`MAX_POSITIONS` positions and :data:`MAX_ORIENTATIONS` orientations per design, and
:data:`MAX_EVALUATIONS` poses in all (designs x poses).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from hexapod.models import ANGLE_NAMES, POSE_NAMES, Design, Machine, load_machine
from hexapod.models.exceptions import InputError
from hexapod.models.machine import REFERENCE, machine_path
from hexapod.models.schema import Key, Table, load_file, read_table


DESIGN_AXES = ("l", "psi_p", "psi_b", "ratio")
POSE_AXES = POSE_NAMES
_ANGLES = {"psi_p", "psi_b", *ANGLE_NAMES}
_DEG = math.pi / 180.0
MAX_COUNT = 100_000
MAX_DESIGNS = 1_000_000
MAX_POSITIONS = 1_000_000
MAX_ORIENTATIONS = 100_000
MAX_EVALUATIONS = 10**12
"""designs x poses: about 18 hours of the kernel on one core."""


@dataclass(frozen=True)
class Axis:
    name: str
    lo: float
    hi: float
    count: int

    @property
    def values(self) -> np.ndarray:
        """The grid values, SI (angles in rad)."""
        v = np.linspace(self.lo, self.hi, self.count) if self.count > 1 else np.array([self.lo])
        return np.radians(v) if self.name in _ANGLES else v


@dataclass(frozen=True, eq=False)
class Study:
    machine: Machine
    machine_source: str
    design: dict[str, Axis]
    poses: dict[str, Axis]
    eps: tuple[float, ...]
    alpha_max: float | None
    """rad, or None (not applied)."""
    digest: str
    """Hash of the normalised study: a resumed sweep must have the same one."""

    @property
    def n_designs(self) -> int:
        return math.prod(self.design[a].count for a in DESIGN_AXES)

    @property
    def n_poses(self) -> int:
        return math.prod(self.poses[a].count for a in POSE_AXES)

    def design_values(self, index: int) -> tuple[float, float, float, float]:
        """(l, psi_p, psi_b, ratio) of design ``index`` (SI), C order over l, psi_p, psi_b, ratio."""
        if not 0 <= index < self.n_designs:
            raise IndexError(f"design index {index}: expected 0 <= index < {self.n_designs}")
        values = self._axis_values
        counts = [self.design[a].count for a in DESIGN_AXES]
        out = []
        for axis, count in zip(reversed(range(4)), reversed(counts)):
            index, k = divmod(index, count)
            out.append(float(values[axis][k]))
        return tuple(reversed(out))  # type: ignore[return-value]

    @cached_property
    def _axis_values(self) -> list[np.ndarray]:
        return [self.design[a].values for a in DESIGN_AXES]

    def design_of(self, index: int) -> Design:
        l, psi_p, psi_b, ratio = self.design_values(index)
        return Design.from_H(l, psi_p, psi_b, ratio, self.machine.design.R_b)


_AXIS_KEYS = {"l": Key("length", "m", lo=0.0, lo_open=True), "psi_p": Key("angle", "deg", lo=0.0, hi=120 * _DEG, hi_open=True),
              "psi_b": Key("angle", "deg", lo=0.0, hi=120 * _DEG, hi_open=True), "ratio": Key("ratio", lo=0.0, lo_open=True),
              "x": Key("length", "m"), "y": Key("length", "m"), "z": Key("length", "m"),
              "roll": Key("angle", "deg"), "pitch": Key("angle", "deg"), "yaw": Key("angle", "deg")}
_COUNT = Key("int", lo=1, hi=MAX_COUNT)
STUDY_KEYS: dict[str, Key | Table] = {
    "machine": Key("str"),
    "design": Table({a: dataclasses.replace(_AXIS_KEYS[a], required=True) for a in DESIGN_AXES}, required=True),
    "poses": Table({a: dataclasses.replace(_AXIS_KEYS[a], required=True) for a in POSE_AXES}, required=True),
    "criteria": Table({"eps": Key("volume", "m^3", lo=0.0),
                       "alpha_max": Key("angle", "deg", lo=0.0, lo_open=True, hi=90 * _DEG, hi_open=True)}),
}
"""Every key of a study file (``docs/files.md``); an axis is [min, max, count] of values of its key."""


def _axis(name: str, key: Key, v: Any) -> Axis:
    """[min, max, count]; min and max stay in the key's file unit (as written: the study's digest
    and grids are computed from these numbers)."""
    if not isinstance(v, list) or len(v) != 3:
        raise InputError(f"{name} = {v!r}: expected [min, max, count]")
    lo, hi = key.read(f"{name}[0] (min)", v[0], si=False), key.read(f"{name}[1] (max)", v[1], si=False)
    count = _COUNT.read(f"{name}[2] (count)", v[2])
    if lo > hi:
        raise InputError(f"{name} = {v!r}: min {lo!r} > max {hi!r}")
    if count == 1 and lo != hi:
        raise InputError(f"{name} = {v!r}: count = 1 needs min = max")
    return Axis(name.rpartition(".")[2], lo, hi, count)


def _check_sizes(axes: dict[str, dict[str, Axis]]) -> None:
    """Every size of the study within its bound (exact integers: no wrap-around)."""
    def count(section: str, names: tuple[str, ...]) -> int:
        return math.prod(axes[section][n].count for n in names)

    designs = count("design", DESIGN_AXES)
    positions, orientations = count("poses", POSE_AXES[:3]), count("poses", POSE_AXES[3:])
    for what, n, limit, keys in (("designs", designs, MAX_DESIGNS, "design.*"),
                                 ("positions (x * y * z)", positions, MAX_POSITIONS, "poses.x, y, z"),
                                 ("orientations (roll * pitch * yaw)", orientations, MAX_ORIENTATIONS, "poses.roll, pitch, yaw"),
                                 ("poses evaluated (designs * poses)", designs * positions * orientations, MAX_EVALUATIONS, "the counts")):
        if n > limit:
            raise InputError(f"{keys}: {n:,} {what}; expected at most {limit:,}")


def load_study(path: str | Path) -> Study:
    return load_file(path, lambda data, base: study_from_dict(data, base=base))


def study_from_dict(data: dict[str, Any], base: Path = Path(".")) -> Study:
    top = read_table(data, STUDY_KEYS)
    machine_source = top.get("machine", REFERENCE)
    mpath = machine_path(machine_source, base)
    axes = {s: read_table(top[s], STUDY_KEYS[s].keys, s, read=_axis) for s in ("design", "poses")}  # type: ignore[union-attr]
    _check_sizes(axes)
    criteria_table = top.get("criteria", {})
    eps_raw = criteria_table.get("eps", 0.0)
    eps_list = eps_raw if isinstance(eps_raw, list) else [eps_raw]
    if not eps_list:
        raise InputError("criteria.eps = []: expected a number or a non-empty list")
    criteria = read_table({k: v for k, v in criteria_table.items() if k != "eps"}, STUDY_KEYS["criteria"].keys, "criteria")  # type: ignore[union-attr]
    eps_key = STUDY_KEYS["criteria"].keys["eps"]  # type: ignore[union-attr]
    eps = tuple(eps_key.read(f"criteria.eps[{i}]" if isinstance(eps_raw, list) else "criteria.eps", e)
                for i, e in enumerate(eps_list))
    if len(set(eps)) != len(eps):
        raise InputError(f"criteria.eps = {list(eps)!r}: values repeat")
    alpha_max = criteria.get("alpha_max")
    machine = load_machine(mpath)
    normal = {
        "machine": REFERENCE if mpath is None else str(mpath.resolve()),
        "design": {n: [a.lo, a.hi, a.count] for n, a in axes["design"].items()},
        "poses": {n: [a.lo, a.hi, a.count] for n, a in axes["poses"].items()},
        "eps": list(eps),
        "alpha_max": alpha_max,
    }
    digest = hashlib.sha256(json.dumps(normal, sort_keys=True).encode()).hexdigest()[:16]
    return Study(machine, machine_source, axes["design"], axes["poses"], eps, alpha_max, digest)
