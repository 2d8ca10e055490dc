"""Settings of the simulated machine (:class:`PlantSettings`) and of the state estimator
(:class:`EstimatorSettings`).

Both are frozen dataclasses in SI units. In a settings file (a table of a scenario TOML) a value
is a plain number in the unit named in the attribute's documentation, or a string with a unit
(``encoder_resolution = "0.1 um"``) where the quantity has units in
:mod:`hexapod.models.units`. Plain angles in a file are in degrees (docs/conventions.md §2), as in
the machine file (rates in deg/s). ``from_dict(table, where)`` rejects unknown keys naming the key, and values of
the wrong type or out of range naming the key, the value and the limit, with
:class:`~hexapod.models.exceptions.InputError`::

    >>> PlantSettings.from_dict({"encoder_noise": -1}, where="plant")
    InputError: plant.encoder_noise = -1: expected >= 0 m

The same range checks run when a dataclass is built directly in Python (``where`` is then the
class's default prefix, ``plant`` or ``estimator``, and values are shown in SI).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from typing import Any, ClassVar, Self

from hexapod.models.exceptions import InputError
from hexapod.models.units import to_si

__all__ = ["EstimatorSettings", "MPCSettings", "PlantSettings"]

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class _Spec:
    """How one settings key is read and checked."""

    kind: str | None
    """A kind of :mod:`hexapod.models.units` (strings with units accepted), None (plain numbers
    only), "bool" or "int"."""
    unit: str
    """Unit of a plain number in a file, shown in messages about file values."""
    si_unit: str
    """SI unit, shown in messages about values given in Python."""
    factor: float = 1.0
    """SI value of one ``unit`` for kinds without a units table (deg/s, N*m)."""
    lo: float | None = None
    lo_open: bool = False
    hi: float | None = None
    hi_open: bool = False
    length: int | None = None
    """None: a scalar; n: a list of n numbers."""
    optional: bool = False
    """The default is None (meaning: taken from the machine)."""
    allow_inf: bool = False
    """+inf is a valid value in Python (never in a file: TOML users give a finite time)."""


def _expected(spec: _Spec, factor: float, unit: str) -> str:
    """Text of the bounds (given in SI), shown as multiples of ``factor`` in ``unit``."""
    unit = f" {unit}" if unit else ""
    parts = []
    if spec.lo is not None:
        parts.append((">" if spec.lo_open else ">=") + f" {spec.lo / factor:g}{unit}")
    if spec.hi is not None:
        parts.append(("<" if spec.hi_open else "<=") + f" {spec.hi / factor:g}{unit}")
    return " and ".join(parts) if parts else "a finite number"


def _in_range(value: float, spec: _Spec) -> bool:
    if math.isnan(value):
        return False
    if spec.lo is not None and (value <= spec.lo if spec.lo_open else value < spec.lo):
        return False
    if spec.hi is not None and (value >= spec.hi if spec.hi_open else value > spec.hi):
        return False
    return True


def _scalar_from_file(key: str, value: Any, spec: _Spec) -> float:
    """A file value in SI; the range is checked against the number as written."""
    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise InputError(f"{key} = {value!r}: expected true or false")
        return value
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{key} = {value!r}: expected a whole number")
        if not _in_range(float(value), spec):
            raise InputError(f"{key} = {value!r}: expected {_expected(spec, 1.0, '')}")
        return value
    if spec.kind is not None:
        si = to_si(key, value, spec.kind, spec.unit, InputError)
    else:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(f"{key} = {value!r}: expected a finite number in {spec.unit or 'no unit'}")
        si = float(value) * spec.factor
    if not _in_range(si, spec):
        factor = spec.factor if spec.kind is None else to_si(key, 1.0, spec.kind, spec.unit, InputError)
        raise InputError(f"{key} = {value!r}: expected {_expected(spec, factor, spec.unit)}")
    return si


def _check_si(key: str, value: Any, spec: _Spec) -> Any:
    """Check an attribute given in Python (SI); returns it as float or tuple of floats."""
    if spec.optional and value is None:
        return None
    if spec.length is not None and (isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != spec.length):
        raise InputError(f"{key} = {value!r}: expected {spec.length} numbers in {spec.si_unit}")
    if spec.kind == "bool":
        if not isinstance(value, bool):
            raise InputError(f"{key} = {value!r}: expected True or False")
        return value
    if spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not _in_range(float(value), spec):
            raise InputError(f"{key} = {value!r}: expected a whole number {_expected(spec, 1.0, '')}")
        return int(value)
    values = tuple(value) if spec.length is not None else (value,)
    for i, v in enumerate(values):
        name = f"{key}[{i}]" if spec.length is not None else key
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise InputError(f"{name} = {v!r}: expected a number in {spec.si_unit or 'no unit'}")
        if not math.isfinite(v) and not (spec.allow_inf and v == math.inf):
            raise InputError(f"{name} = {v!r}: expected a finite number in {spec.si_unit or 'no unit'}")
        if not _in_range(float(v), spec):
            raise InputError(f"{name} = {v!r}: expected {_expected(spec, 1.0, spec.si_unit)}")
    floats = tuple(float(v) for v in values)
    return floats if spec.length is not None else floats[0]


class _SettingsMixin:
    """``from_dict`` and the range checks, driven by the class's ``_SPECS``."""

    _WHERE: ClassVar[str]
    _SPECS: ClassVar[dict[str, _Spec]]

    def __post_init__(self) -> None:
        values = {}
        for f in fields(self):  # type: ignore[arg-type]
            values[f.name] = _check_si(f"{self._WHERE}.{f.name}", getattr(self, f.name), self._SPECS[f.name])
            object.__setattr__(self, f.name, values[f.name])  # numpy scalars, lists -> float, tuple
        self._check_combination(values, self._WHERE)

    @classmethod
    def _check_combination(cls, values: dict[str, Any], where: str) -> None:
        """Checks that involve more than one key (none by default)."""

    @classmethod
    def from_dict(cls, table: dict[str, Any], where: str | None = None) -> Self:
        """Settings from a parsed TOML table; ``where`` (e.g. ``"plant"``) prefixes every key in
        messages. Missing keys keep their defaults."""
        where = cls._WHERE if where is None else where
        if not isinstance(table, dict):
            raise InputError(f"{where} = {table!r}: expected a table [{where}]")
        names = [f.name for f in fields(cls)]  # type: ignore[arg-type]
        for key in table:
            if key not in cls._SPECS:
                raise InputError(f"unknown key {where}.{key}: expected one of {', '.join(names)}")
        values: dict[str, Any] = {}
        for key, raw in table.items():
            spec, name = cls._SPECS[key], f"{where}.{key}"
            if spec.length is None:
                values[key] = _scalar_from_file(name, raw, spec)
            else:
                if not isinstance(raw, list) or len(raw) != spec.length:
                    raise InputError(f"{name} = {raw!r}: expected a list of {spec.length} numbers in {spec.unit}")
                values[key] = tuple(_scalar_from_file(f"{name}[{i}]", v, spec) for i, v in enumerate(raw))
        defaults = {f.name: f.default for f in fields(cls)}  # type: ignore[arg-type]
        cls._check_combination({**defaults, **values}, where)
        return cls(**values)


@dataclass(frozen=True)
class PlantSettings(_SettingsMixin):
    """The simulated machine: encoders, force ripple, model mismatch, external disturbance."""

    encoder_resolution: float = 1e-7
    """Encoder count, m (0.1 um by default); the reading is a whole number of counts. 0: no
    quantisation."""
    encoder_noise: float = 0.0
    """Standard deviation of the Gaussian encoder noise added before quantisation, m."""
    force_noise: float = 0.0
    """Standard deviation of a Gaussian force ripple per actuator, N, drawn once per integration
    step and held over it (not saturated: it is what the drive does not control)."""
    mass_scale: float = 1.0
    """Model mismatch: the plant's platform mass is ``mass_scale`` times the machine file's
    (1.2 = +20 %)."""
    inertia_scale: float = 1.0
    """Model mismatch: the plant's platform inertia is ``inertia_scale`` times the machine file's."""
    disturbance_start: float = 0.0
    """Time at which the step wrench below starts to act, s."""
    disturbance_duration: float = math.inf
    """How long the step wrench acts, s (for ever by default)."""
    disturbance_force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """External force on the platform at its centre of mass, base frame, N."""
    disturbance_moment: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """External moment on the platform, base frame, N*m."""
    integration_step: float | None = None
    """Longest RK4 step, s; None: the machine's drive cycle. A longer ``Plant.step`` is split."""

    _WHERE: ClassVar[str] = "plant"
    _SPECS: ClassVar[dict[str, _Spec]] = {
        "encoder_resolution": _Spec("length", "m", "m", lo=0.0),
        "encoder_noise": _Spec("length", "m", "m", lo=0.0),
        "force_noise": _Spec("force", "N", "N", lo=0.0),
        "mass_scale": _Spec("ratio", "", "", lo=0.0, lo_open=True),
        "inertia_scale": _Spec("ratio", "", "", lo=0.0, lo_open=True),
        "disturbance_start": _Spec("time", "s", "s", lo=0.0),
        "disturbance_duration": _Spec("time", "s", "s", lo=0.0, lo_open=True, allow_inf=True),
        "disturbance_force": _Spec("force", "N", "N", length=3),
        "disturbance_moment": _Spec(None, "N*m", "N*m", length=3),
        "integration_step": _Spec("time", "s", "s", lo=0.0, lo_open=True, optional=True),
    }

    @property
    def has_disturbance(self) -> bool:
        """True when the step wrench is not zero."""
        return any(v != 0.0 for v in (*self.disturbance_force, *self.disturbance_moment))

    def disturbance_at(self, t: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(force, moment) of the step wrench at time t."""
        if self.disturbance_start <= t < self.disturbance_start + self.disturbance_duration:
            return self.disturbance_force, self.disturbance_moment
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class EstimatorSettings(_SettingsMixin):
    """The extended Kalman filter: what it assumes about the encoders and the unknown forces."""

    encoder_noise: float = 1e-6
    """Assumed standard deviation of the encoder noise, m."""
    encoder_resolution: float = 1e-7
    """Encoder count, m; its quantisation error (variance resolution^2 / 12) is added to the
    measurement noise."""
    force_noise: float = 1.0
    """Process noise: standard deviation of an unknown force per actuator, N, constant over one
    step (force ripple, friction, and whatever the model misses, expressed at the actuators)."""
    initial_position_std: float = 1e-4
    """Initial standard deviation of x, y, z, m."""
    initial_angle_std: float = 1e-3
    """Initial standard deviation of roll, pitch, yaw, rad (deg in a settings file)."""
    initial_velocity_std: float = 1e-2
    """Initial standard deviation of the platform's linear rates, m/s."""
    initial_rate_std: float = 0.05
    """Initial standard deviation of the angle rates, rad/s (deg/s in a settings file)."""
    gate_probability: float = 0.9999
    """Mahalanobis gate: a measurement whose squared distance d^2 = y^T S^-1 y exceeds the
    chi-square quantile of this probability (6 degrees of freedom) is rejected."""
    iterated_update: bool = True
    """Relinearise IK once at the updated estimate and update again (iterated EKF): exact to
    second order in the pose error, so a start a few mm off converges; false: the plain EKF."""

    _WHERE: ClassVar[str] = "estimator"
    _SPECS: ClassVar[dict[str, _Spec]] = {
        "encoder_noise": _Spec("length", "m", "m", lo=0.0),
        "encoder_resolution": _Spec("length", "m", "m", lo=0.0),
        "force_noise": _Spec("force", "N", "N", lo=0.0, lo_open=True),
        "initial_position_std": _Spec("length", "m", "m", lo=0.0, lo_open=True),
        "initial_angle_std": _Spec("angle", "deg", "rad", lo=0.0, lo_open=True),
        "initial_velocity_std": _Spec("velocity", "m/s", "m/s", lo=0.0, lo_open=True),
        "initial_rate_std": _Spec(None, "deg/s", "rad/s", factor=_DEG, lo=0.0, lo_open=True),
        "gate_probability": _Spec("ratio", "", "", lo=0.0, lo_open=True, hi=1.0, hi_open=True),
        "iterated_update": _Spec("bool", "", ""),
    }

    @classmethod
    def _check_combination(cls, values: dict[str, Any], where: str) -> None:
        if values["encoder_noise"] == 0.0 and values["encoder_resolution"] == 0.0:
            raise InputError(
                f"{where}.encoder_noise = 0 and {where}.encoder_resolution = 0: the measurement "
                "noise must be > 0 (give at least one of them)"
            )

    @property
    def measurement_variance(self) -> float:
        """Variance of one encoder reading, m^2: noise^2 + resolution^2 / 12."""
        return self.encoder_noise**2 + self.encoder_resolution**2 / 12.0

    @property
    def gate_threshold(self) -> float:
        """chi2.ppf(gate_probability, 6): the largest accepted d^2."""
        from scipy.stats import chi2

        return float(chi2.ppf(self.gate_probability, 6))


@dataclass(frozen=True)
class MPCSettings(_SettingsMixin):
    """The NMPC: horizon, rate, cost scales, slack penalty, OSQP options, failure handling.

    The tracking cost of one stage is sum((e_j / scale_j)^2) over the pose error, the rate error
    and the force deviation from gravity compensation; the stroke, singularity, pressure-angle,
    actuator-speed and reach constraints are softened with one slack per group and stage,
    penalised by ``slack_penalty`` times the slack in units of its ``*_slack_scale`` (an exact
    penalty: the constraint holds whenever it can) plus a small quadratic term.
    """

    horizon: int = 20
    """Number of shooting intervals N."""
    rate: float = 100.0
    """NMPC rate, Hz; one shooting interval lasts 1 / rate."""
    position_scale: float = 1e-3
    """Position error that costs as much as one unit, m."""
    angle_scale: float = 0.01745
    """Orientation error that costs one unit, rad (deg in a file: 1 deg by default)."""
    velocity_scale: float = 0.05
    """Platform speed error that costs one unit, m/s."""
    rate_scale: float = 0.5
    """Angle-rate error that costs one unit, rad/s (deg/s in a file)."""
    force_scale: float = 100.0
    """Deviation of an actuator force from gravity compensation that costs one unit, N."""
    acceleration_scale: float = 20.0
    """Pose acceleration that costs one unit (regularisation), m/s^2 and rad/s^2."""
    axis_weights: tuple[float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    """Relative tracking weight of x, y, z, roll, pitch, yaw (and of their rates): the priority
    of each axis when the reference asks for more than the limits allow."""
    terminal_factor: float = 5.0
    """Weight of the last stage's tracking error relative to the others."""
    slack_penalty: float = 1.0e4
    """Exact-penalty weight per unit of scaled slack (linear term)."""
    slack_quadratic: float = 1.0e2
    """Quadratic weight per unit of scaled slack squared (keeps the QP strictly convex)."""
    stroke_slack_scale: float = 1e-4
    """Stroke violation worth one unit of slack, m."""
    eps_slack_scale: float = 1e-4
    """sigma * det(E) violation worth one unit of slack, m^3."""
    alpha_slack_scale: float = 1e-3
    """Pressure-angle excess |V_Ai|^2 cos^2(alpha_KP) - 1 worth one unit of slack."""
    speed_slack_scale: float = 1e-3
    """Actuator speed violation worth one unit of slack, m/s."""
    reach_slack_scale: float = 1e-5
    """Reach-margin violation (l^2 - g^2) worth one unit of slack, m^2."""
    stroke_backoff: float = 1e-4
    """The NMPC keeps the sliders this far inside the stroke, m (the servo and the linearisation
    add a few um on top of the plan)."""
    eps_backoff: float = 1e-4
    """The NMPC asks sigma det(E) >= eps* + eps_backoff, m^3."""
    alpha_backoff: float = 0.003491
    """The NMPC asks alpha_i <= alpha_KP - alpha_backoff, rad (deg in a file: 0.2 deg)."""
    max_iter: int = 200
    """OSQP iteration limit per NMPC step (warm started)."""
    eps_abs: float = 2e-3
    """OSQP absolute tolerance, in the QP's scaled units (variables in their cost units, rows
    divided by their largest entry). With the rows rescaled at every step, 1e-3 tracks as well
    as 1e-4 in fewer ADMM iterations; 2e-3 converges in 5 on figure8 (with a check every 5),
    where 1e-3 needed 6 (with a check every 6; docs/controller.md)."""
    eps_rel: float = 2e-3
    """OSQP relative tolerance."""
    failure_limit: int = 5
    """Consecutive solver failures after which the loop makes a controlled stop; before that the
    shifted previous plan is used."""
    ipopt_tol: float = 1e-8
    """IPOPT's convergence tolerance (the reference solver)."""
    ipopt_max_iter: int = 200
    """IPOPT iteration limit per NMPC step."""

    _WHERE: ClassVar[str] = "mpc"
    _SPECS: ClassVar[dict[str, _Spec]] = {
        "horizon": _Spec("int", "", "", lo=2, hi=200),
        "rate": _Spec(None, "Hz", "Hz", lo=1.0, hi=1000.0),
        "position_scale": _Spec("length", "m", "m", lo=0.0, lo_open=True),
        "angle_scale": _Spec("angle", "deg", "rad", lo=0.0, lo_open=True),
        "velocity_scale": _Spec("velocity", "m/s", "m/s", lo=0.0, lo_open=True),
        "rate_scale": _Spec(None, "deg/s", "rad/s", factor=_DEG, lo=0.0, lo_open=True),
        "force_scale": _Spec("force", "N", "N", lo=0.0, lo_open=True),
        "acceleration_scale": _Spec(None, "m/s^2", "m/s^2", lo=0.0, lo_open=True),
        "axis_weights": _Spec("ratio", "", "", lo=0.0, length=6),
        "terminal_factor": _Spec("ratio", "", "", lo=0.0, lo_open=True),
        "slack_penalty": _Spec(None, "", "", lo=0.0, lo_open=True),
        "slack_quadratic": _Spec(None, "", "", lo=0.0, lo_open=True),
        "stroke_slack_scale": _Spec("length", "m", "m", lo=0.0, lo_open=True),
        "eps_slack_scale": _Spec("volume", "m^3", "m^3", lo=0.0, lo_open=True),
        "alpha_slack_scale": _Spec(None, "", "", lo=0.0, lo_open=True),
        "speed_slack_scale": _Spec("velocity", "m/s", "m/s", lo=0.0, lo_open=True),
        "reach_slack_scale": _Spec(None, "m^2", "m^2", lo=0.0, lo_open=True),
        "stroke_backoff": _Spec("length", "m", "m", lo=0.0),
        "eps_backoff": _Spec("volume", "m^3", "m^3", lo=0.0),
        "alpha_backoff": _Spec("angle", "deg", "rad", lo=0.0),
        "max_iter": _Spec("int", "", "", lo=1),
        "eps_abs": _Spec(None, "", "", lo=0.0, lo_open=True),
        "eps_rel": _Spec(None, "", "", lo=0.0),
        "failure_limit": _Spec("int", "", "", lo=1),
        "ipopt_tol": _Spec(None, "", "", lo=0.0, lo_open=True),
        "ipopt_max_iter": _Spec("int", "", "", lo=1),
    }

    @property
    def step(self) -> float:
        """Length of one shooting interval, s."""
        return 1.0 / self.rate
