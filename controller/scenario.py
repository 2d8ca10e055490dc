"""Closed-loop scenarios: a machine, a reference motion, and the plant, estimator and NMPC settings.

A scenario file (TOML; angles in degrees, as everywhere at the boundary)::

    name = "figure8"
    machine = "reference"          # or a path to a machine TOML (relative to the scenario file)
    duration = 10.0                # s
    seed = 1                       # for the plant's noise
    [reference]
    kind = "figure8"               # figure8 | ramp | hold | profile
    centre = [0.0, 0.0, 0.40, 0.0, 0.0, 0.0]      # x y z (m), roll pitch yaw (deg)
    amplitude = [0.04, 0.03, 0.0, 4.0, 4.0, 0.0]  # figure8: per axis, m and deg
    period = 5.0                   # figure8: s per loop
    ramp_in = 1.0                  # figure8: s to reach full speed (smooth)
    # ramp: axis = "roll", target = 60.0 (deg or m), start = 0.5 (s), rate = 20.0 (deg/s or m/s)
    # profile: path = "out/plan/profile.csv" (what ``hexapod plan`` writes; relative to this file)
    [limits]                       # overrides of the machine's limits (same keys and units)
    alpha_kp = 80
    [mpc]                          # MPCSettings
    [plant]                        # PlantSettings
    [estimator]                    # EstimatorSettings
    [servo]                        # kp (N/m), kd (N s/m) of the drives' position servo

``examples/{figure8,constraints,singularity,stroke,disturbance,mismatch}.toml`` are shipped;
``load_scenario("figure8")`` finds them by name.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hexapod.models import POSE_NAMES, Machine, load_machine
from hexapod.models.exceptions import InputError
from hexapod.models.machine import LIMIT_KEYS, REFERENCE, machine_path
from hexapod.models.schema import Key, Table, load_file, read_table

from .sim.servo import ServoGains
from .settings import EstimatorSettings, MPCSettings, PlantSettings

__all__ = ["Scenario", "Reference", "ProfileReference", "TabulatedReference", "load_scenario", "scenario_from_dict", "AXES", "SHIPPED"]

AXES = POSE_NAMES
SHIPPED = ("figure8", "constraints", "singularity", "stroke", "disturbance", "mismatch",
           "figure8_fast", "two_moves_fast", "border")


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u), 6.0 * u * (1.0 - u)


@dataclass(frozen=True)
class Reference:
    """A platform reference q(t), dq(t) (SI), vectorised over t."""

    kind: str
    centre: np.ndarray
    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(6))
    period: float = 5.0
    ramp_in: float = 1.0
    axis: int = 3
    target: float = 0.0
    start: float = 0.0
    rate: float = 1.0

    def __call__(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(q, dq) at times t: arrays (len(t), 6) (or (6,) for a scalar t)."""
        t_arr = np.atleast_1d(np.asarray(t, dtype=float))
        q = np.tile(self.centre, (t_arr.size, 1))
        dq = np.zeros_like(q)
        if self.kind == "figure8":
            w = 2.0 * math.pi / self.period
            T = self.ramp_in
            if T > 0:
                u = np.clip(t_arr / T, 0.0, 1.0)
                # phase rate w * smoothstep(t / T): phase = w T (u^3 - u^4 / 2) while ramping in
                phase = np.where(t_arr < T, w * T * (u**3 - 0.5 * u**4), w * T * 0.5 + w * (t_arr - T))
                dphase = w * _smoothstep(t_arr / T)[0]
            else:
                phase, dphase = w * t_arr, np.full_like(t_arr, w)
            # x, roll follow sin(phase); y, pitch follow sin(2 phase) / 2 x-amplitude shape: a figure 8
            pattern = np.stack([np.sin(phase), np.sin(2 * phase), np.sin(phase),
                                np.sin(phase), np.sin(2 * phase), np.sin(phase)], axis=1)
            dpattern = np.stack([np.cos(phase), 2 * np.cos(2 * phase), np.cos(phase),
                                 np.cos(phase), 2 * np.cos(2 * phase), np.cos(phase)], axis=1) * dphase[:, None]
            q = q + self.amplitude * pattern
            dq = self.amplitude * dpattern
        elif self.kind == "ramp":
            span = self.target - self.centre[self.axis]
            T = 1.5 * abs(span) / self.rate if span != 0 else 1.0
            s, ds = _smoothstep((t_arr - self.start) / T)
            q[:, self.axis] = self.centre[self.axis] + span * s
            dq[:, self.axis] = span * ds / T
        if np.ndim(t) == 0:
            return q[0], dq[0]
        return q, dq


class ProfileReference:
    """A reference read from a profile CSV (``hexapod plan``, ``hexapod move --out``: columns t and
    x, y, z, roll, pitch, yaw in SI, rad; others ignored): the pose interpolated linearly between
    the samples, its rate the samples' finite-difference rate (``np.gradient``) interpolated the
    same way; after the last sample the last pose is held at rest."""

    def __init__(self, t: np.ndarray, q: np.ndarray, path: str = "", dq: np.ndarray | None = None, kind: str = "profile"):
        self.kind = kind
        """"profile" (read from a CSV) or "plan" (planned from a waypoint file)."""
        self.t, self.q, self.path = np.asarray(t, dtype=float), np.asarray(q, dtype=float), str(path)
        self.dq = np.gradient(self.q, self.t, axis=0) if dq is None else np.asarray(dq, dtype=float)
        self.centre = self.q[0]

    @classmethod
    def plan(cls, path: str | Path, machine: Machine) -> ProfileReference:
        """The Cartesian planner's profile of the waypoint file at ``path`` (``hexapod plan``'s),
        with its exact rates; :class:`InputError` when the planner rejects it (its first
        violation): the loop tracks only what the planner accepts."""
        from hexapod.models import Model
        from hexapod.planner.plan import plan_waypoints
        from hexapod.planner.trajectory import load_trajectory

        wp = load_trajectory(path, machine)
        plan = plan_waypoints(Model(machine), wp, "cartesian")
        if not plan.ok:
            v = plan.violations[0]
            leg = f" leg {v['leg']}" if v["leg"] else ""
            raise InputError(f"reference.path = {str(path)!r}: the planner rejects it: {v['quantity']}{leg} "
                             f"{v['value']:.6g} against the limit {v['limit']:.6g} at t = {v['time']:.3f} s")
        p = plan.profile
        return cls(p.t, p.q, str(path), dq=p.dq, kind="plan")

    @classmethod
    def read(cls, path: str | Path) -> ProfileReference:
        """The profile at ``path``; a bad file raises :class:`~hexapod.models.exceptions.PoseInputError`
        naming the file, the row (header = row 1) and the column."""
        from hexapod.models.exceptions import PoseInputError
        from hexapod.models.posefile import read_pose_csv

        what = "profile file"
        arr = read_pose_csv(path, ("t", *AXES), degrees=False, others=True, what=what)
        name = f"{what} {str(path)!r}"
        if len(arr) < 2:
            raise PoseInputError(f"{name}: {len(arr)} data row; expected at least 2")
        t = arr[:, 0]
        if t[0] != 0.0:
            raise PoseInputError(f"{name} row 2, column t: {float(t[0])!r} s; expected the profile to start at t = 0")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            i = int(bad[0]) + 1
            raise PoseInputError(f"{name} row {i + 2}, column t: {float(t[i])!r} s after {float(t[i - 1])!r} s; "
                                 "expected strictly increasing times")
        return cls(t, arr[:, 1:], str(path))

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def __call__(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(q, dq) at times t: arrays (len(t), 6) (or (6,) for a scalar t); before 0 the first pose."""
        t_arr = np.atleast_1d(np.asarray(t, dtype=float))
        q = np.column_stack([np.interp(t_arr, self.t, self.q[:, i]) for i in range(6)])
        dq = np.column_stack([np.interp(t_arr, self.t, self.dq[:, i]) for i in range(6)])
        dq[(t_arr >= self.t[-1]) | (t_arr < 0.0)] = 0.0
        if np.ndim(t) == 0:
            return q[0], dq[0]
        return q, dq


_CHUNK = 1000


class TabulatedReference:
    """``reference(t) -> (q, dq)`` of a scenario's :class:`~hexapod.controller.scenario.Reference`,
    tabulated on the grid k * step (module docstring)."""

    def __init__(self, reference: Any, step: float, chunk: int = _CHUNK, pad: int = 0, keep: int | None = None):
        if not step > 0:
            raise ValueError(f"step = {step!r}: expected > 0")
        self.reference = reference
        self.step = float(step)
        self.chunk = int(chunk)
        self.pad = int(pad)
        """Grid points past its end that each chunk also holds, so that a run of samples
        starting near a chunk's end (the NMPC's stages) is still one slice."""
        self.keep = keep
        """Chunks kept at most (the oldest are dropped), None: all (for a prefilled run)."""
        self._q: dict[int, np.ndarray] = {}
        self._dq: dict[int, np.ndarray] = {}
        self.direct = 0
        """Calls answered by evaluating the reference itself (off the grid or before t = 0)."""

    def __getattr__(self, name: str) -> Any:  # kind, centre, ... of the wrapped reference
        return getattr(self.__dict__["reference"], name)

    def _fill(self, c: int) -> None:
        if self.keep is not None and len(self._q) >= self.keep:
            oldest = min(self._q)
            del self._q[oldest], self._dq[oldest]
        ts = (c * self.chunk + np.arange(self.chunk + self.pad)) * self.step
        q, dq = self.reference(ts)
        self._q[c], self._dq[c] = np.asarray(q), np.asarray(dq)

    def q_at(self, t: float) -> np.ndarray:
        """q at one time t on the grid (a view; the fast path of the loop's log), else evaluated."""
        k = round(t / self.step)
        if k < 0 or abs(k * self.step - t) > 1e-9 * self.step:
            self.direct += 1
            return self.reference(t)[0]
        c, i = divmod(k, self.chunk)
        if c not in self._q:
            self._fill(c)
        return self._q[c][i]

    def prefill(self, duration: float) -> None:
        """Tabulate [0, duration] (plus one chunk) now rather than during the run."""
        for c in range(int(duration / self.step) // self.chunk + 2):
            if c not in self._q:
                self._fill(c)

    def __call__(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        scalar = np.ndim(t) == 0
        t_arr = np.atleast_1d(np.asarray(t, dtype=float))
        n = t_arr.size
        if n > 1:
            # fast path: evenly spaced grid times within one chunk (the NMPC's stages) -> a slice
            step = self.step
            t0 = float(t_arr[0])
            k0, stride = round(t0 / step), round((float(t_arr[1]) - t0) / step)
            c0, i0 = divmod(k0, self.chunk)
            i1 = i0 + stride * (n - 1)
            if (k0 >= 0 and stride > 0 and i1 < self.chunk + self.pad
                    and np.abs(t_arr - (k0 + stride * np.arange(n)) * step).max() <= 1e-9 * step):
                if c0 not in self._q:
                    self._fill(c0)
                return self._q[c0][i0:i1 + 1:stride].copy(), self._dq[c0][i0:i1 + 1:stride].copy()
        k = np.rint(t_arr / self.step)
        if t_arr.size == 0 or np.any(k < 0) or np.any(np.abs(k * self.step - t_arr) > 1e-9 * self.step):
            self.direct += 1
            return self.reference(t)
        k = k.astype(np.int64)
        c, i = np.divmod(k, self.chunk)
        c0, c1 = int(c[0]), int(c[-1])
        for cc in range(min(c0, c1), max(c0, c1) + 1):
            if cc not in self._q:
                self._fill(cc)
        if c0 == c1:
            q, dq = self._q[c0][i], self._dq[c0][i]
        else:
            q = np.stack([self._q[int(a)][b] for a, b in zip(c, i)])
            dq = np.stack([self._dq[int(a)][b] for a, b in zip(c, i)])
        if scalar:
            return q[0], dq[0]
        return q, dq


@dataclass(frozen=True)
class Scenario:
    """Everything a closed-loop run needs (SI inside)."""

    name: str
    machine: Machine
    reference: Reference | ProfileReference
    duration: float = 10.0
    seed: int = 1
    mpc: MPCSettings = field(default_factory=MPCSettings)
    plant: PlantSettings = field(default_factory=PlantSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    servo: ServoGains = field(default_factory=ServoGains)


_REF_KINDS = {"figure8": ("kind", "centre", "amplitude", "period", "ramp_in"),
              "ramp": ("kind", "centre", "axis", "target", "start", "rate"),
              "hold": ("kind", "centre"), "profile": ("kind", "path"), "plan": ("kind", "path")}
REFERENCE_KEYS: dict[str, Key | Table] = {
    "kind": Key("choice", choices=tuple(_REF_KINDS)),
    "centre": Key("pose", length=6),
    "amplitude": Key("pose", length=6),
    "period": Key("time", "s", lo=0.0, lo_open=True),
    "ramp_in": Key("time", "s", lo=0.0),
    "axis": Key("choice", choices=AXES),
    "target": Key("length", "m", required=True),
    "start": Key("time", "s", lo=0.0),
    "rate": Key("velocity", "m/s", lo=0.0, lo_open=True),
    "path": Key("str", required=True),
}
"""The [reference] keys; ``target`` and ``rate`` of a ramp of roll, pitch or yaw are in deg and deg/s."""
_ANGULAR_RAMP = {"target": Key("angle", "deg", required=True), "rate": Key("angular_rate", "deg/s", lo=0.0, lo_open=True)}
_REF_DEFAULTS = {"amplitude": [0.04, 0.03, 0.0, 4.0, 4.0, 0.0], "period": 5.0, "ramp_in": 1.0, "axis": "roll",
                 "start": 0.0, "rate": 20.0}
SERVO_KEYS: dict[str, Key | Table] = {"kp": Key("stiffness", "N/m", lo=0.0), "kd": Key("damping", "N*s/m", lo=0.0),
                                      "period": Key("time", "s", lo=0.0, lo_open=True)}
SCENARIO_KEYS: dict[str, Key | Table] = {
    "name": Key("str"), "machine": Key("str"), "duration": Key("time", "s", lo=0.0, lo_open=True), "seed": Key("int", lo=0),
    "reference": Table(REFERENCE_KEYS), "limits": Table(LIMIT_KEYS), "mpc": Table(MPCSettings.KEYS),
    "plant": Table(PlantSettings.KEYS), "estimator": Table(EstimatorSettings.KEYS), "servo": Table(SERVO_KEYS),
}
"""Every key of a scenario file (``docs/files.md``)."""


def _reference(table: dict[str, Any], machine: Machine, base: Path | None = None) -> Reference | ProfileReference:
    kind = REFERENCE_KEYS["kind"].read("reference.kind", table.get("kind", "hold"))
    for key in table:
        if key not in _REF_KINDS[kind]:
            raise InputError(f"reference.{key} = {table[key]!r}: unknown key for kind {kind!r}; "
                             f"expected one of {', '.join(_REF_KINDS[kind])}")
    keys = {k: REFERENCE_KEYS[k] for k in _REF_KINDS[kind]}
    if kind == "ramp" and table.get("axis", "roll") in AXES[3:]:
        keys.update(_ANGULAR_RAMP)
    defaults = {k: v for k, v in _REF_DEFAULTS.items() if k in keys}
    v = read_table({**defaults, **table}, keys, "reference")
    if kind == "profile":
        return ProfileReference.read(Path(base or ".") / v["path"])
    if kind == "plan":
        return ProfileReference.plan(Path(base or ".") / v["path"], machine)
    centre = np.array(v["centre"]) if "centre" in v else np.asarray(machine.home, dtype=float)
    if kind == "figure8":
        return Reference("figure8", centre, np.array(v["amplitude"]), v["period"], v["ramp_in"])
    if kind == "ramp":
        return Reference("ramp", centre, axis=AXES.index(v["axis"]), target=v["target"], start=v["start"], rate=v["rate"])
    return Reference("hold", centre)


def scenario_from_dict(data: dict, name: str = "scenario", base: Path | None = None) -> Scenario:
    """Validate a parsed scenario document (errors name the key and the value); a relative
    machine path is relative to ``base``."""
    top = read_table(data, SCENARIO_KEYS)
    source = machine_path(top.get("machine", REFERENCE), base)
    machine = load_machine(source)
    limits = read_table(top.get("limits", {}), LIMIT_KEYS, "limits")
    if limits:
        machine = dataclasses.replace(machine, limits=dataclasses.replace(machine.limits, **limits))
    reference = _reference(top.get("reference", {"kind": "hold"}), machine, base)
    mpc = MPCSettings.from_dict(top.get("mpc", {}), "mpc")
    plant = PlantSettings.from_dict(top.get("plant", {}), "plant")
    estimator = EstimatorSettings.from_dict(top.get("estimator", {}), "estimator")
    servo = ServoGains(**read_table(top.get("servo", {}), SERVO_KEYS, "servo"))
    ratio = 1.0 / (machine.drive_cycle * mpc.rate)
    if abs(ratio - round(ratio)) > 1e-9:
        raise InputError(
            f"mpc.rate = {mpc.rate:g} Hz: expected a whole number of drive cycles "
            f"({machine.drive_cycle * 1e3:g} ms) per NMPC step")
    return Scenario(top.get("name", name), machine, reference, top.get("duration", 10.0), top.get("seed", 1),
                    mpc, plant, estimator, servo)


def examples_dir() -> Path:
    """The folder of the shipped scenarios: the package data ``hexapod.examples`` (``examples/``)."""
    from importlib import resources

    return Path(str(resources.files("hexapod.examples")))


def load_scenario(source: str | Path, machine: str | Path | None = None, reference: str | Path | None = None) -> Scenario:
    """A scenario from a TOML file, or a shipped one by name (``"figure8"``); ``machine`` (a
    machine file) replaces the scenario's machine, the scenario's [limits] still apply;
    ``reference`` (a profile CSV, :class:`ProfileReference`) replaces its reference."""
    path = Path(source)
    if not path.exists() and str(source) in SHIPPED:
        path = examples_dir() / f"{source}.toml"

    def build(data: dict[str, Any], base: Path) -> Scenario:
        if machine is not None:
            data["machine"] = str(Path(machine).resolve())
        return scenario_from_dict(data, name=path.stem, base=base)

    scenario = load_file(path, build)
    if reference is not None:
        scenario = dataclasses.replace(scenario, reference=ProfileReference.read(reference))
    return scenario
