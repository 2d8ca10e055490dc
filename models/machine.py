"""The machine description: geometry, stroke, dynamics and limits, loaded from TOML.

The reference machine of docs/conventions.md §6 ships inside the package as
``machines/reference.toml``; :func:`load_machine` reads it by default and reads a user's file
otherwise. Unknown keys, missing keys, values in the wrong unit and impossible geometry are
rejected with :class:`~hexapod.models.exceptions.MachineFileError` naming the key, the value
and what was expected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .exceptions import MachineFileError
from .fileio import read_toml
from .geometry import N_LEGS, Design, Geometry
from .units import to_si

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


# schema: section -> key -> (kind, default unit, shape) ; shape None = scalar, int = vector length
_SCHEMA: dict[str, dict[str, tuple[str, str, int | None]]] = {
    "geometry": {
        "R_b": ("length", "m", None),
        "R_p": ("length", "m", None),
        "psi_b": ("angle", "deg", None),
        "psi_p": ("angle", "deg", None),
        "l": ("length", "m", None),
        "com": ("length", "m", 3),
    },
    "stroke": {"min": ("length", "m", None), "max": ("length", "m", None)},
    "dynamics": {
        "m": ("mass", "kg", None),
        "J": ("inertia", "kg*m^2", 3),
        "m_s": ("mass", "kg", None),
        "gravity": ("acceleration", "m/s^2", 3),
    },
    "limits": {
        "velocity": ("velocity", "m/s", None),
        "acceleration": ("acceleration", "m/s^2", None),
        "jerk": ("jerk", "m/s^3", None),
        "force": ("force", "N", None),
        "eps_star": ("volume", "m^3", None),
        "alpha_kp": ("angle", "deg", None),
        "e_z_min": ("ratio", "", None),
    },
    "home": {"pose": ("pose", "", 6)},
    "drive": {"cycle": ("time", "s", None)},
}
_OPTIONAL = {("geometry", "com"), ("dynamics", "gravity"), ("drive", "cycle")}


def reference_machine_path() -> Path:
    """Path of the shipped reference machine file."""
    return Path(str(resources.files(__package__).joinpath("machines", "reference.toml")))


def load_machine(source: str | Path | None = None) -> Machine:
    """Load a machine: ``None`` or ``"reference"`` gives the shipped reference machine."""
    if source is None or str(source) == REFERENCE:
        path = reference_machine_path()
    else:
        path = Path(source)
    data = read_toml(path, "machine file", MachineFileError)
    try:
        return machine_from_dict(data)
    except MachineFileError as err:
        raise MachineFileError(f"machine file {str(path)!r}: {err}") from err


def _convert(key: str, value: Any, kind: str, unit: str, shape: int | None) -> Any:
    if shape is None:
        return to_si(key, value, kind, unit, MachineFileError)
    if not isinstance(value, list) or len(value) != shape:
        raise MachineFileError(f"{key} = {value!r}: expected a list of {shape} numbers")
    if kind == "pose":  # x y z in m, angles in deg
        return [
            to_si(f"{key}[{i}]", v, "length" if i < 3 else "angle", "m" if i < 3 else "deg", MachineFileError)
            for i, v in enumerate(value)
        ]
    return [to_si(f"{key}[{i}]", v, kind, unit, MachineFileError) for i, v in enumerate(value)]


def machine_from_dict(data: dict[str, Any]) -> Machine:
    """Validate a parsed machine TOML document and build the :class:`Machine`."""
    unknown = sorted(set(data) - set(_SCHEMA) - {"name"})
    if unknown:
        raise MachineFileError(
            f"unknown key {unknown[0]!r}: expected one of name, {', '.join(_SCHEMA)}"
        )
    name = data.get("name", "custom")
    if not isinstance(name, str):
        raise MachineFileError(f"name = {name!r}: expected a string")
    values: dict[str, dict[str, Any]] = {}
    for section, keys in _SCHEMA.items():
        table = data.get(section)
        if table is None:
            if all((section, k) in _OPTIONAL for k in keys):
                table = {}
            else:
                raise MachineFileError(f"missing section [{section}]")
        if not isinstance(table, dict):
            raise MachineFileError(f"{section} = {table!r}: expected a table [{section}]")
        extra = sorted(set(table) - set(keys))
        if extra:
            raise MachineFileError(
                f"unknown key {section}.{extra[0]}: expected one of {', '.join(keys)}"
            )
        values[section] = {}
        for key, (kind, unit, shape) in keys.items():
            if key not in table:
                if (section, key) in _OPTIONAL:
                    continue
                raise MachineFileError(f"missing key {section}.{key} ({kind}, {unit or 'no unit'})")
            values[section][key] = _convert(f"{section}.{key}", table[key], kind, unit, shape)

    g, s, d, lim = values["geometry"], values["stroke"], values["dynamics"], values["limits"]
    for key in ("R_b", "R_p", "l"):
        if g[key] <= 0:
            raise MachineFileError(f"geometry.{key} = {g[key]!r} m: expected a length > 0 m")
    for key in ("psi_b", "psi_p"):
        if not 0 <= g[key] < math.radians(120):
            raise MachineFileError(
                f"geometry.{key} = {math.degrees(g[key]):g} deg: expected 0 <= {key} < 120 deg"
            )
    if s["min"] >= s["max"]:
        raise MachineFileError(
            f"stroke.min = {s['min']!r} m, stroke.max = {s['max']!r} m: expected min < max"
        )
    if s["min"] < 0:
        raise MachineFileError(f"stroke.min = {s['min']!r} m: expected >= 0 m (slider above the rail foot)")
    if d["m"] <= 0:
        raise MachineFileError(f"dynamics.m = {d['m']!r} kg: expected > 0 kg")
    if d["m_s"] < 0:
        raise MachineFileError(f"dynamics.m_s = {d['m_s']!r} kg: expected >= 0 kg")
    for i, Ji in enumerate(d["J"]):
        if Ji <= 0:
            raise MachineFileError(f"dynamics.J[{i}] = {Ji!r} kg*m^2: expected > 0 kg*m^2")
    J = d["J"]
    for i in range(3):  # triangle inequality of principal moments
        if J[i] > J[(i + 1) % 3] + J[(i + 2) % 3] + 1e-15:
            raise MachineFileError(
                f"dynamics.J[{i}] = {J[i]!r} kg*m^2: exceeds the sum of the other two "
                f"({J[(i + 1) % 3] + J[(i + 2) % 3]!r}); no rigid body has these moments"
            )
    for key in ("velocity", "acceleration", "jerk", "force"):
        if lim[key] <= 0:
            raise MachineFileError(f"limits.{key} = {lim[key]!r}: expected > 0")
    if lim["eps_star"] < 0:
        raise MachineFileError(f"limits.eps_star = {lim['eps_star']!r} m^3: expected >= 0 m^3")
    if not 0 < lim["alpha_kp"] < math.pi / 2:
        raise MachineFileError(
            f"limits.alpha_kp = {math.degrees(lim['alpha_kp']):g} deg: expected 0 < alpha_kp < 90 deg"
        )
    if not 0 <= lim["e_z_min"] < 1:
        raise MachineFileError(f"limits.e_z_min = {lim['e_z_min']!r}: expected 0 <= e_z_min < 1")
    cycle = values["drive"].get("cycle", 0.001)
    if cycle <= 0:
        raise MachineFileError(f"drive.cycle = {cycle!r} s: expected > 0 s")

    design = Design(l=g["l"], psi_p=g["psi_p"], psi_b=g["psi_b"], R_p=g["R_p"], R_b=g["R_b"])
    geometry = design.geometry()
    geometry = Geometry(a=geometry.a, b=geometry.b, l=geometry.l, com=np.array(g.get("com", [0.0] * 3)))
    machine = Machine(
        name=name,
        design=design,
        geometry=geometry,
        mass=MassProperties(
            m=d["m"], J=tuple(J), m_s=d["m_s"], gravity=tuple(d.get("gravity", (0.0, 0.0, -9.81)))
        ),
        limits=Limits(
            stroke_min=s["min"],
            stroke_max=s["max"],
            velocity=lim["velocity"],
            acceleration=lim["acceleration"],
            jerk=lim["jerk"],
            force=lim["force"],
            eps_star=lim["eps_star"],
            alpha_kp=lim["alpha_kp"],
            e_z_min=lim["e_z_min"],
        ),
        home=np.array(values["home"]["pose"], dtype=float),
        drive_cycle=cycle,
    )
    _check_home(machine)
    return machine


def _check_home(machine: Machine) -> None:
    """The home pose must be reachable and inside the stroke (a plain numpy check, no CasADi)."""
    from .kinematics import rotation_matrix_np

    q = machine.home
    A = q[:3] + machine.geometry.a @ rotation_matrix_np(q[3:]).T
    g2 = np.sum((A[:, :2] - machine.geometry.b[:, :2]) ** 2, axis=1)
    margin = machine.geometry.l**2 - g2
    lim = machine.limits
    for i in range(N_LEGS):
        if margin[i] <= 0:
            raise MachineFileError(
                f"home.pose: leg {i + 1} cannot reach (l^2 - g^2 = {margin[i]:.6g} m^2, expected > 0)"
            )
        theta = A[i, 2] - np.sqrt(margin[i])
        if not lim.stroke_min <= theta <= lim.stroke_max:
            raise MachineFileError(
                f"home.pose: leg {i + 1} at theta = {theta:.6g} m, outside the stroke "
                f"[{lim.stroke_min:g}, {lim.stroke_max:g}] m"
            )
