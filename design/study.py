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
(and max must equal min). R_b and the stroke come from the machine.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from hexapod.models import Design, Machine, load_machine
from hexapod.models.exceptions import InputError
from hexapod.models.fileio import read_toml


class StudyFileError(InputError):
    """A study file that cannot describe a sweep."""


DESIGN_AXES = ("l", "psi_p", "psi_b", "ratio")
POSE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")
_ANGLES = {"psi_p", "psi_b", "roll", "pitch", "yaw"}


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
        return int(np.prod([self.design[a].count for a in DESIGN_AXES]))

    @property
    def n_poses(self) -> int:
        return int(np.prod([self.poses[a].count for a in POSE_AXES]))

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


def _number(key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise StudyFileError(f"{key} = {v!r}: expected a finite number")
    return float(v)


def _axis(section: str, name: str, v: Any) -> Axis:
    key = f"{section}.{name}"
    if not isinstance(v, list) or len(v) != 3:
        raise StudyFileError(f"{key} = {v!r}: expected [min, max, count]")
    lo, hi = _number(f"{key}[0] (min)", v[0]), _number(f"{key}[1] (max)", v[1])
    count = v[2]
    if isinstance(count, bool) or not isinstance(count, int):
        raise StudyFileError(f"{key}[2] (count) = {count!r}: expected an integer >= 1")
    if count < 1:
        raise StudyFileError(f"{key}[2] (count) = {count}: expected an integer >= 1")
    if lo > hi:
        raise StudyFileError(f"{key} = {v!r}: min {lo!r} > max {hi!r}")
    if count == 1 and lo != hi:
        raise StudyFileError(f"{key} = {v!r}: count = 1 needs min = max")
    return Axis(name, lo, hi, count)


def load_study(path: str | Path) -> Study:
    path = Path(path)
    data = read_toml(path, "study file", StudyFileError)
    try:
        return study_from_dict(data, base=path.parent)
    except StudyFileError as err:
        raise StudyFileError(f"study file {str(path)!r}: {err}") from err


def study_from_dict(data: dict[str, Any], base: Path = Path(".")) -> Study:
    allowed = {"machine", "design", "poses", "criteria"}
    for key in data:
        if key not in allowed:
            raise StudyFileError(f"unknown key {key!r}: expected one of {', '.join(sorted(allowed))}")
    machine_source = data.get("machine", "reference")
    if not isinstance(machine_source, str):
        raise StudyFileError(f"machine = {machine_source!r}: expected \"reference\" or a path")
    axes: dict[str, dict[str, Axis]] = {}
    for section, names in (("design", DESIGN_AXES), ("poses", POSE_AXES)):
        table = data.get(section)
        if not isinstance(table, dict):
            raise StudyFileError(f"missing table [{section}] with keys {', '.join(names)}")
        for key in table:
            if key not in names:
                raise StudyFileError(f"unknown key {section}.{key}: expected one of {', '.join(names)}")
        for name in names:
            if name not in table:
                raise StudyFileError(f"missing key {section}.{name} = [min, max, count]")
        axes[section] = {n: _axis(section, n, table[n]) for n in names}
    d = axes["design"]
    if d["l"].lo <= 0:
        raise StudyFileError(f"design.l min = {d['l'].lo!r} m: expected a length > 0 m")
    if d["ratio"].lo <= 0:
        raise StudyFileError(f"design.ratio min = {d['ratio'].lo!r}: expected R_p / R_b > 0")
    for name in ("psi_p", "psi_b"):
        if d[name].lo < 0 or d[name].hi >= 120:
            raise StudyFileError(f"design.{name} = [{d[name].lo!r}, {d[name].hi!r}] deg: expected 0 <= {name} < 120 deg")
    criteria = data.get("criteria", {})
    if not isinstance(criteria, dict):
        raise StudyFileError(f"criteria = {criteria!r}: expected a table [criteria]")
    for key in criteria:
        if key not in ("eps", "alpha_max"):
            raise StudyFileError(f"unknown key criteria.{key}: expected eps or alpha_max")
    eps_raw = criteria.get("eps", 0.0)
    eps_list = eps_raw if isinstance(eps_raw, list) else [eps_raw]
    if not eps_list:
        raise StudyFileError("criteria.eps = []: expected a number or a non-empty list")
    eps = tuple(_number(f"criteria.eps[{i}]" if isinstance(eps_raw, list) else "criteria.eps", e) for i, e in enumerate(eps_list))
    for i, e in enumerate(eps):
        if e < 0:
            raise StudyFileError(f"criteria.eps[{i}] = {e!r} m^3: expected >= 0")
    if len(set(eps)) != len(eps):
        raise StudyFileError(f"criteria.eps = {list(eps)!r}: values repeat")
    alpha_max = None
    if "alpha_max" in criteria:
        a = _number("criteria.alpha_max", criteria["alpha_max"])
        if not 0 < a < 90:
            raise StudyFileError(f"criteria.alpha_max = {a!r} deg: expected 0 < alpha_max < 90 deg")
        alpha_max = math.radians(a)
    if machine_source == "reference":
        machine = load_machine()
    else:
        mpath = Path(machine_source)
        machine = load_machine(mpath if mpath.is_absolute() else base / mpath)
    normal = {
        "machine": machine_source if machine_source == "reference" else str((base / machine_source).resolve()),
        "design": {n: [a.lo, a.hi, a.count] for n, a in axes["design"].items()},
        "poses": {n: [a.lo, a.hi, a.count] for n, a in axes["poses"].items()},
        "eps": list(eps),
        "alpha_max": alpha_max,
    }
    digest = hashlib.sha256(json.dumps(normal, sort_keys=True).encode()).hexdigest()[:16]
    return Study(machine, machine_source, axes["design"], axes["poses"], eps, alpha_max, digest)
