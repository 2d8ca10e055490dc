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

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hexapod.models import Machine, load_machine
from hexapod.models.exceptions import InputError
from hexapod.models.fileio import read_toml
from hexapod.models.posefile import read_pose_csv

PLANNERS = ("cartesian", "joint", "optimal")


class TrajectoryFileError(InputError):
    """A trajectory file that cannot describe a motion."""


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


def _number(key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise TrajectoryFileError(f"{key} = {v!r}: expected a finite number")
    return float(v)


def load_trajectory(path: str | Path, machine: Machine | None = None) -> Waypoints:
    """Read and check a waypoint file; ``machine`` (from --machine) overrides the file's key."""
    path = Path(path)
    data = read_toml(path, "trajectory file", TrajectoryFileError)
    try:
        return trajectory_from_dict(data, base=path.parent, machine=machine)
    except TrajectoryFileError as err:
        raise TrajectoryFileError(f"trajectory file {str(path)!r}: {err}") from err


def trajectory_from_dict(data: dict[str, Any], base: Path = Path("."), machine: Machine | None = None) -> Waypoints:
    allowed = {"machine", "sample_rate", "planner", "waypoint"}
    for key in data:
        if key not in allowed:
            raise TrajectoryFileError(f"unknown key {key!r}: expected one of {', '.join(sorted(allowed))}")
    if machine is None:
        src = data.get("machine", "reference")
        if not isinstance(src, str):
            raise TrajectoryFileError(f"machine = {src!r}: expected \"reference\" or a path")
        machine = load_machine(src if src == "reference" or Path(src).is_absolute() else base / src)
    rate = _number("sample_rate", data.get("sample_rate", 1000))
    if not 1 <= rate <= 100_000:
        raise TrajectoryFileError(f"sample_rate = {rate!r} Hz: expected 1 <= sample_rate <= 100000 Hz")
    planner = data.get("planner")
    if planner is not None and planner not in PLANNERS:
        raise TrajectoryFileError(f"planner = {planner!r}: expected one of {', '.join(PLANNERS)}")
    wps = data.get("waypoint")
    if not isinstance(wps, list) or len(wps) < 2:
        raise TrajectoryFileError("expected at least two [[waypoint]] tables")
    poses, durations, dwells = [], [], []
    for k, wp in enumerate(wps):
        key = f"waypoint[{k}]"
        if not isinstance(wp, dict):
            raise TrajectoryFileError(f"{key}: expected a table")
        for name in wp:
            if name not in ("pose", "duration", "dwell"):
                raise TrajectoryFileError(f"unknown key {key}.{name}: expected pose, duration or dwell")
        pose = wp.get("pose")
        if not isinstance(pose, list) or len(pose) != 6:
            raise TrajectoryFileError(f"{key}.pose = {pose!r}: expected [x, y, z, roll, pitch, yaw] (m, deg)")
        q = np.array([_number(f"{key}.pose[{i}]", v) for i, v in enumerate(pose)])
        q[3:] = np.radians(q[3:])
        poses.append(q)
        if "duration" in wp:
            if k == 0:
                raise TrajectoryFileError(f"{key}.duration: the first waypoint is the start; a duration belongs to the move that ends at a waypoint")
            d = _number(f"{key}.duration", wp["duration"])
            if d <= 0:
                raise TrajectoryFileError(f"{key}.duration = {d!r} s: expected > 0 s")
            durations.append(d)
        elif k > 0:
            durations.append(None)
        dwell = _number(f"{key}.dwell", wp.get("dwell", 0.0))
        if dwell < 0:
            raise TrajectoryFileError(f"{key}.dwell = {dwell!r} s: expected >= 0 s")
        dwells.append(dwell)
    return Waypoints(machine, rate, np.array(poses), tuple(durations), tuple(dwells), planner)


def load_timed_samples(path: str | Path) -> TimedSamples:
    """Read a CSV of timed platform samples (t in s, x y z in m, angles in deg)."""
    arr = read_pose_csv(path, columns=("t", "x", "y", "z", "roll", "pitch", "yaw"))
    t = arr[:, 0]
    if len(t) < 2:
        raise TrajectoryFileError(f"pose file {str(path)!r}: expected at least two samples")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        k = int(bad[0])
        raise TrajectoryFileError(
            f"pose file {str(path)!r} row {k + 3}, column t: {t[k + 1]!r} s is not after the previous sample ({t[k]!r} s)"
        )
    return TimedSamples(t=t - t[0], poses=arr[:, 1:])
