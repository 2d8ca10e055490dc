"""Trajectory input: a TOML file of waypoints, or a CSV of timed platform samples.

```toml
machine = "reference"                 # or a path to a machine TOML (relative to this file)
sample_rate = 1000                    # Hz, for validation and the output profile
planner = "cartesian"                 # optional: cartesian | joint | optimal
[[waypoint]]
pose = [0.0, 0.0, 0.40, 0, 0, 0]      # x y z in m, roll pitch yaw in degrees
[[waypoint]]
pose = [0.04, 0.0, 0.42, 5, 0, 0]
duration = 0.8                        # s, optional: otherwise as fast as the limits allow
dwell = 0.2                           # s, optional stop at this waypoint
```

``duration`` is the time of the move that ends at this waypoint; ``dwell`` the time spent at
rest at it. The CSV form (``--poses FILE.csv``) has columns t,x,y,z,roll,pitch,yaw (s, m, deg)
with strictly increasing t.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hexapod.models import POSE_NAMES, Machine, load_machine
from hexapod.models.exceptions import InputError
from hexapod.models.fileio import check_input_size
from hexapod.models.machine import REFERENCE, machine_path
from hexapod.models.schema import Key, Table, load_file, read_table
from hexapod.models.posefile import read_pose_csv

PLANNERS = ("cartesian", "joint", "optimal")


@dataclass(frozen=True, eq=False)
class Waypoints:
    machine: Machine
    sample_rate: float
    """Hz."""
    poses: np.ndarray
    """(K, 6) SI."""
    durations: tuple[float | None, ...]
    """Per segment k (waypoint k -> k+1): given duration or None (as fast as the limits allow)."""
    dwells: tuple[float, ...]
    """Per waypoint: time at rest there, s."""
    planner: str | None = None


@dataclass(frozen=True, eq=False)
class TimedSamples:
    t: np.ndarray
    """(N,) s, strictly increasing."""
    poses: np.ndarray
    """(N, 6) SI."""


PLAN_KEYS: dict[str, Key | Table] = {
    "machine": Key("str"),
    "sample_rate": Key("frequency", "Hz", lo=1.0, hi=100_000.0),
    "planner": Key("choice", choices=PLANNERS),
    "waypoint": Table({"pose": Key("pose", length=6, required=True),
                       "duration": Key("time", "s", lo=0.0, lo_open=True),
                       "dwell": Key("time", "s", lo=0.0)}, required=True, many=True),
}
"""Every key of a plan (waypoint) file (``docs/files.md``)."""


def load_trajectory(path: str | Path, machine: Machine | None = None) -> Waypoints:
    """Read and check a waypoint file; ``machine`` (from --machine) overrides the file's key."""
    return load_file(path, lambda data, base: trajectory_from_dict(data, base=base, machine=machine))


def trajectory_from_dict(data: dict[str, Any], base: Path = Path("."), machine: Machine | None = None) -> Waypoints:
    top = read_table(data, PLAN_KEYS)
    if machine is None:
        machine = load_machine(machine_path(top.get("machine", REFERENCE), base))
    wps = top["waypoint"]
    if len(wps) < 2:
        raise InputError(f"waypoint: {len(wps)} [[waypoint]] table(s); expected at least two")
    poses, durations, dwells = [], [], []
    for k, table in enumerate(wps):
        wp = read_table(table, PLAN_KEYS["waypoint"].keys, f"waypoint[{k}]")  # type: ignore[union-attr]
        poses.append(wp["pose"])
        if "duration" in wp:
            if k == 0:
                raise InputError(f"waypoint[0].duration = {table['duration']!r}: the first waypoint is the start; "
                                 "a duration belongs to the move that ends at a waypoint")
            durations.append(wp["duration"])
        elif k > 0:
            durations.append(None)
        dwells.append(wp.get("dwell", 0.0))
    return Waypoints(machine, top.get("sample_rate", 1000.0), np.array(poses), tuple(durations), tuple(dwells), top.get("planner"))


def load_timed_samples(path: str | Path) -> TimedSamples:
    """Read a CSV of timed platform samples (t in s, x y z in m, angles in deg)."""
    check_input_size(path, "pose file")
    try:
        arr = read_pose_csv(path, columns=("t", *POSE_NAMES))
    except (csv.Error, ValueError) as err:  # a field longer than the csv module's limit, a NUL in the name
        if isinstance(err, InputError):
            raise
        raise InputError(f"pose file {str(path)!r}: not a CSV file of timed samples ({err})") from None
    t = arr[:, 0]
    if len(t) < 2:
        raise InputError(f"pose file {str(path)!r}: expected at least two samples")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0])
        raise InputError(
            f"pose file {str(path)!r} row {k + 3}, column t: {float(t[k + 1])!r} s is not after the previous sample ({float(t[k])!r} s)"
        )
    return TimedSamples(t=t - t[0], poses=arr[:, 1:])
