"""The machine description: geometry, stroke, dynamics and limits, loaded from TOML.

The reference machine of docs/conventions.md §6 ships inside the package as
``machines/reference.toml``; :func:`load_machine` reads it by default and reads a user's file
otherwise, through :mod:`hexapod.models.schema` (its keys: :data:`MACHINE_KEYS`). Unknown
keys, missing keys, values in the wrong unit and impossible geometry are rejected with
:class:`~hexapod.models.exceptions.InputError` naming the file, the key, the value and what
was expected.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .exceptions import InputError
from .geometry import Design, Geometry
from .schema import Key, Table, load_file, read_table

REFERENCE = "reference"


@dataclass(frozen=True)
class MassProperties:
    """Inertial data for the Lagrangian dynamics (Eqs. 11-13)."""

    m: float
    """Platform mass, kg."""
    J: tuple[float, float, float]
    """Principal moments of inertia in the platform frame, kg m^2."""
    m_s: float
    """Mass of one slider, kg (moves with dtheta_i/dt)."""
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    """Gravity in the base frame, m/s^2."""
    rod_mass: float = 0.0
    """Mass of one rod, kg: a uniform slender rod between its slider joint C_i and its platform
    joint A_i (kinetic energy m/6 (|v_A|^2 + v_A.v_C + |v_C|^2), exact; weight at the midpoint)."""
    reflected_mass: tuple[float, ...] = (0.0,) * 6
    """Per actuator, kg: the motor's and screw's inertia seen at the slider (kinetic only, no weight)."""
    coulomb: tuple[float, ...] = (0.0,) * 6
    """Per actuator, N: Coulomb friction of the rail, smoothed as coulomb * tanh(dtheta / coulomb_width)."""
    viscous: tuple[float, ...] = (0.0,) * 6
    """Per actuator, N*s/m: viscous friction of the rail, viscous * dtheta."""
    coulomb_width: float = 1e-3
    """Slider speed, m/s, over which the smooth Coulomb force rises to tanh(1) = 76 % of its value."""

    def __post_init__(self) -> None:
        for name in ("reflected_mass", "coulomb", "viscous"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 6:
                raise InputError(f"{name}: expected 6 values (one per actuator), got {len(value)}")
            for i, v in enumerate(value):
                if not (math.isfinite(v) and v >= 0):
                    raise InputError(f"{name}[{i}] (actuator {i + 1}) = {v!r}: expected a finite value >= 0")
            object.__setattr__(self, name, value)
        if not (math.isfinite(self.rod_mass) and self.rod_mass >= 0):
            raise InputError(f"rod_mass = {self.rod_mass!r} kg: expected a finite mass >= 0 kg")
        if not (math.isfinite(self.coulomb_width) and self.coulomb_width > 0):
            raise InputError(f"coulomb_width = {self.coulomb_width!r} m/s: expected a finite speed > 0 m/s")

    @property
    def has_friction(self) -> bool:
        return any(self.coulomb) or any(self.viscous)


@dataclass(frozen=True)
class Limits:
    """Drive and kinematic limits, SI."""

    stroke_min: float
    """Lowest slider position theta_i, m."""
    stroke_max: float
    """Highest slider position theta_i, m."""
    velocity: float
    """|dtheta_i/dt| limit, m/s."""
    acceleration: float
    """|d2theta_i/dt2| limit, m/s^2."""
    jerk: float
    """|d3theta_i/dt3| limit, m/s^3."""
    force: float
    """|Q_i| limit, N."""
    eps_star: float
    """Singularity margin: sigma * det(E) >= eps_star, m^3."""
    alpha_kp: float
    """Pressure angle limit alpha_i <= alpha_kp, rad (Eq. 21)."""
    e_z_min: float
    """Lowest vertical component e_zi of a link direction (transmission to the slider)."""


@dataclass(frozen=True, eq=False)
class Machine:
    """A complete machine: what every command needs to know about the hardware."""

    name: str
    design: Design
    geometry: Geometry
    mass: MassProperties
    limits: Limits
    home: np.ndarray
    """Home pose (x, y, z, roll, pitch, yaw), SI."""
    drive_cycle: float
    """Drive cycle, s."""

    def with_geometry(self, geometry: Geometry, name: str | None = None) -> Machine:
        """The same machine with other joint positions (used for the paper's worked example).

        The design, the home pose and the limits are kept as they are and not re-checked
        against the new joints.
        """
        return Machine(
            name=name or self.name,
            design=self.design,
            geometry=geometry,
            mass=self.mass,
            limits=self.limits,
            home=self.home,
            drive_cycle=self.drive_cycle,
        )


_DEG = math.pi / 180.0
_POSITIVE = {"lo": 0.0, "lo_open": True, "required": True}
LIMIT_KEYS: dict[str, Key | Table] = {
    "velocity": Key("velocity", "m/s", lo=0.0, lo_open=True),
    "acceleration": Key("acceleration", "m/s^2", lo=0.0, lo_open=True),
    "jerk": Key("jerk", "m/s^3", lo=0.0, lo_open=True),
    "force": Key("force", "N", lo=0.0, lo_open=True),
    "eps_star": Key("volume", "m^3", lo=0.0),
    "alpha_kp": Key("angle", "deg", lo=0.0, lo_open=True, hi=90 * _DEG, hi_open=True),
    "e_z_min": Key("ratio", lo=0.0, hi=1.0, hi_open=True),
}
"""The [limits] keys: required in a machine file, overrides in a scenario's [limits]."""
_PSI = Key("angle", "deg", lo=0.0, hi=120 * _DEG, hi_open=True, required=True)
LEG_KEYS: dict[str, Key | Table] = {
    "rail_origin": Key("length", "m", length=6),
    "rail_direction": Key("ratio", length=6),
    "platform_joint": Key("length", "m", length=6),
    "l": Key("length", "m", length=6, **{k: v for k, v in _POSITIVE.items() if k != "required"}),
}
"""[geometry.legs]: per leg, rows of 3 numbers (the first three) or a number (l); each defaults to
the value of the symmetric keys."""


def _read_rows(name: str, key: Key, raw: Any) -> Any:
    """A [geometry.legs] value: six rows of three numbers (``l``: six numbers)."""
    if name.endswith(".l"):
        return key.read(name, raw)
    if not isinstance(raw, list) or len(raw) != 6:
        raise InputError(f"{name} = {raw!r}: expected 6 rows (one per leg) of 3 numbers" + (f" in {key.unit}" if key.unit else ""))
    row = dataclasses.replace(key, length=3)
    rows = np.array([row.read(f"{name}[{i}]", r) for i, r in enumerate(raw)], dtype=float)
    if name.endswith("rail_direction"):
        for i, r in enumerate(rows):
            if not np.linalg.norm(r) > 1e-12:
                raise InputError(f"{name}[{i}] = {raw[i]!r}: rail of leg {i + 1} has no direction (expected a non-zero vector)")
    return rows
MACHINE_KEYS: dict[str, Key | Table] = {
    "name": Key("str"),
    "geometry": Table({
        "R_b": Key("length", "m", **_POSITIVE), "R_p": Key("length", "m", **_POSITIVE),
        "psi_b": _PSI, "psi_p": _PSI, "l": Key("length", "m", **_POSITIVE),
        "com": Key("length", "m", length=3),
        "legs": Table(LEG_KEYS),
    }, required=True),
    "stroke": Table({"min": Key("length", "m", lo=0.0, required=True), "max": Key("length", "m", required=True)},
                    required=True),
    "dynamics": Table({
        "m": Key("mass", "kg", **_POSITIVE), "J": Key("inertia", "kg*m^2", length=3, **_POSITIVE),
        "m_s": Key("mass", "kg", lo=0.0, required=True), "gravity": Key("acceleration", "m/s^2", length=3),
        "rod_mass": Key("mass", "kg", lo=0.0),
    }, required=True),
    "friction": Table({
        "coulomb": Key("force", "N", lo=0.0, length=6), "viscous": Key("damping", "N*s/m", lo=0.0, length=6),
        "width": Key("velocity", "m/s", lo=0.0, lo_open=True),
    }),
    "limits": Table({
        **{k: dataclasses.replace(v, required=k != "eps_star") for k, v in LIMIT_KEYS.items()},
        "eps_star_rel": Key("ratio", lo=0.0, lo_open=True, hi=1.0, hi_open=True),
    }, required=True),
    "home": Table({"pose": Key("pose", length=6, required=True)}, required=True),
    "drive": Table({"cycle": Key("time", "s", lo=0.0, lo_open=True), "reflected_mass": Key("mass", "kg", lo=0.0, length=6)}),
}
"""Every key of a machine file (``docs/files.md``)."""


def reference_machine_path() -> Path:
    """Path of the shipped reference machine file."""
    return Path(str(resources.files(__package__).joinpath("machines", "reference.toml")))


def load_machine(source: str | Path | None = None) -> Machine:
    """Load a machine: ``None`` or ``"reference"`` gives the shipped reference machine."""
    path = reference_machine_path() if source is None or str(source) == REFERENCE else Path(source)
    return load_file(path, lambda data, _: machine_from_dict(data))


def machine_path(value: Any, base: Path | None, key: str = "machine") -> Path | None:
    """The machine a file names with ``machine = "reference"`` or a path (the one place this
    is resolved): None for the reference machine, else the path, relative to the naming file's
    folder ``base`` (None: the working directory) unless it is absolute."""
    if not isinstance(value, str):
        raise InputError(f'{key} = {value!r}: expected "reference" or a path to a machine file')
    if value == REFERENCE:
        return None
    path = Path(value)
    return path if base is None or path.is_absolute() else base / path


def machine_from_dict(data: dict[str, Any]) -> Machine:
    """Validate a parsed machine TOML document and build the :class:`Machine`."""
    top = read_table(data, MACHINE_KEYS)
    g, s, d, lim = (read_table(top[k], MACHINE_KEYS[k].keys, k) for k in ("geometry", "stroke", "dynamics", "limits"))
    if ("eps_star" in lim) == ("eps_star_rel" in lim):
        raise InputError("limits.eps_star, limits.eps_star_rel: expected exactly one (m^3, or relative to |det(E)| at the home pose)"
                         + (f"; got eps_star = {lim['eps_star']!r} and eps_star_rel = {lim['eps_star_rel']!r}" if "eps_star" in lim else ""))
    home = read_table(top["home"], MACHINE_KEYS["home"].keys, "home")
    drive = read_table(top.get("drive", {}), MACHINE_KEYS["drive"].keys, "drive")
    friction = read_table(top.get("friction", {}), MACHINE_KEYS["friction"].keys, "friction")
    cycle = drive.get("cycle", 0.001)
    if s["min"] >= s["max"]:
        raise InputError(f"stroke.min = {s['min']!r} m, stroke.max = {s['max']!r} m: expected min < max")
    J = d["J"]
    for i in range(3):  # triangle inequality of principal moments
        if J[i] > J[(i + 1) % 3] + J[(i + 2) % 3] + 1e-15:
            raise InputError(
                f"dynamics.J[{i}] = {J[i]!r} kg*m^2: exceeds the sum of the other two "
                f"({J[(i + 1) % 3] + J[(i + 2) % 3]!r}); no rigid body has these moments"
            )
    design = Design(l=g["l"], psi_p=g["psi_p"], psi_b=g["psi_b"], R_p=g["R_p"], R_b=g["R_b"])
    geometry = design.geometry()
    com = np.array(g.get("com", [0.0] * 3))
    if "legs" in g:
        legs = read_table(g["legs"], LEG_KEYS, "geometry.legs", read=_read_rows)
        geometry = Geometry(
            a=legs.get("platform_joint", geometry.a), b=legs.get("rail_origin", geometry.b),
            l=np.array(legs.get("l", geometry.l)), com=com, u=legs.get("rail_direction"),
        )
    else:
        geometry = Geometry(a=geometry.a, b=geometry.b, l=geometry.l, com=com)
    machine = Machine(
        name=top.get("name", "custom"),
        design=design,
        geometry=geometry,
        mass=MassProperties(
            m=d["m"], J=J, m_s=d["m_s"], gravity=d.get("gravity", (0.0, 0.0, -9.81)), rod_mass=d.get("rod_mass", 0.0),
            reflected_mass=tuple(drive.get("reflected_mass", (0.0,) * 6)),
            coulomb=tuple(friction.get("coulomb", (0.0,) * 6)), viscous=tuple(friction.get("viscous", (0.0,) * 6)),
            coulomb_width=friction.get("width", 1e-3),
        ),
        limits=Limits(stroke_min=s["min"], stroke_max=s["max"], **{k: v for k, v in lim.items() if k != "eps_star_rel"},
                      **({"eps_star": math.nan} if "eps_star" not in lim else {})),
        home=np.array(home["pose"], dtype=float),
        drive_cycle=cycle,
    )
    det = _check_home(machine)
    if "eps_star_rel" in lim:
        machine = dataclasses.replace(machine, limits=dataclasses.replace(machine.limits, eps_star=lim["eps_star_rel"] * abs(det)))
    _check_home_transmission(machine, det)
    return machine


def _check_home(machine: Machine) -> float:
    """The home pose must be reachable and inside the stroke (a plain numpy check, no CasADi);
    returns det(E) there."""
    from .fk import det_E, ik
    from .limits import POSE_CHECKS, describe, pose_violations

    theta, margin = ik(machine.home[None], machine.geometry)
    res = {"reach_margin": margin, "theta": theta}
    violations = pose_violations(res, machine.limits, checks=POSE_CHECKS[:3])[0]
    if violations:
        raise InputError(f"home.pose: {describe(violations[0], machine.limits)}")
    return float(det_E(machine.home[None], theta, machine.geometry)[0])


def _check_home_transmission(machine: Machine, det: float) -> None:
    """The home pose must be clear of singularity (|det(E)| >= eps_star, so that sigma, the sign of
    det(E) there, is not round-off), inside alpha_KP and above e_z_min: numpy, no CasADi."""
    from .fk import closure, ik

    lim, q = machine.limits, machine.home
    if not abs(det) >= lim.eps_star or det == 0:
        raise InputError(
            f"home.pose: |det(E)| = {abs(det):.4g} m^3 < eps_star = {lim.eps_star:.4g} m^3: the home pose is (nearly) "
            f"singular, so the assembly mode sigma = sign(det(E)) there is not defined")
    theta, _ = ik(q[None], machine.geometry)
    _, _, d = closure(q[None], theta, machine.geometry, jacobian=False)
    e = d[0] / machine.geometry.l[:, None]
    origin, u = np.asarray(machine.geometry.b), np.asarray(machine.geometry.u)
    C = origin + theta[0][:, None] * u
    E = np.hstack([e, np.cross(C, e)])
    A = C + d[0]
    Omega = np.linalg.inv(E)  # column i: the twist (v_O, omega) reciprocal to the other five wrenches
    for i in range(6):
        v, w = Omega[:3, i], Omega[3:, i]
        V = v + np.cross(w, A[i])
        alpha = math.acos(min(1.0, abs(V @ e[i]) / np.linalg.norm(V)))
        if alpha > lim.alpha_kp:
            raise InputError(f"home.pose: leg {i + 1} pressure angle alpha = {math.degrees(alpha):.3f} deg > "
                             f"alpha_kp = {math.degrees(lim.alpha_kp):.3f} deg")
        t = float(e[i] @ u[i])
        if t < lim.e_z_min:
            raise InputError(f"home.pose: leg {i + 1} e_z = {t:.4g} < e_z_min = {lim.e_z_min:g}")
