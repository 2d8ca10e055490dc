"""Geometry of the 6-PUS manipulator: design parameters H1..H4 and the joint layout (Fig. 2a).

Conventions (docs/conventions.md §3): joint k = 0..5 (leg k+1 of the paper) lies at the angle
``120 deg * (k // 2) - psi/2`` for even k and ``120 deg * (k // 2) + psi/2`` for odd k on a
circle of radius R. The platform uses (R_p, psi_p), the base (R_b, psi_b). Rails are vertical
through B_i = (x_Bi, y_Bi, 0); the slider C_i = (x_Bi, y_Bi, theta_i). A general
:class:`Geometry` (a machine file's ``[geometry.legs]``) gives each rail its origin b_i (the
slider's joint at theta = 0) and direction u_i: C_i = b_i + theta_i u_i.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .exceptions import InputError

N_LEGS = 6


def joint_layout(radius: float, psi: float) -> np.ndarray:
    """The six joint centres of Fig. 2a on a circle of ``radius`` (m); ``psi`` in rad.

    Returns a (6, 3) array with z = 0, row k = joint of leg k+1.
    """
    k = np.arange(N_LEGS)
    angle = np.deg2rad(120.0) * (k // 2) + np.where(k % 2 == 0, -0.5, 0.5) * psi
    return np.column_stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(N_LEGS)])


@dataclass(frozen=True)
class Design:
    """The design of Section 3: H1 = l, H2 = psi_p, H3 = psi_b, H4 = R_p / R_b."""

    l: float
    """Link length A_i C_i, m (H1)."""
    psi_p: float
    """Angle between the two platform joints of a pair, rad (H2)."""
    psi_b: float
    """Angle between the two base rails of a pair, rad (H3)."""
    R_p: float
    """Radius of the platform joint circle, m."""
    R_b: float
    """Radius of the base rail circle, m (fixed in a study)."""

    def __post_init__(self) -> None:
        for name in ("l", "R_p", "R_b"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"design {name} = {value!r}: expected a finite length > 0 m")
        for name in ("psi_p", "psi_b"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value < 2 * math.pi / 3):
                raise InputError(
                    f"design {name} = {math.degrees(value)!r} deg: expected 0 <= {name} < 120 deg"
                )

    @property
    def H(self) -> tuple[float, float, float, float]:
        """(H1, H2, H3, H4) = (l, psi_p, psi_b, R_p / R_b)."""
        return (self.l, self.psi_p, self.psi_b, self.R_p / self.R_b)

    @property
    def ratio(self) -> float:
        """H4 = R_p / R_b."""
        return self.R_p / self.R_b

    @classmethod
    def from_H(cls, l: float, psi_p: float, psi_b: float, ratio: float, R_b: float) -> Design:
        """Build a design from (H1..H4) and the base radius."""
        return cls(l=l, psi_p=psi_p, psi_b=psi_b, R_p=ratio * R_b, R_b=R_b)

    def geometry(self) -> Geometry:
        """Joint positions of this design (equal link lengths)."""
        return Geometry(
            a=joint_layout(self.R_p, self.psi_p),
            b=joint_layout(self.R_b, self.psi_b),
            l=np.full(N_LEGS, self.l),
        )


@dataclass(frozen=True, eq=False)
class Geometry:
    """Joint positions: the general form every model function is built from.

    A design gives equal link lengths and planar joint circles; the paper's Section 4 example
    gives its own points and per-leg lengths. Both are a ``Geometry``.
    """

    a: np.ndarray
    """(6, 3) platform joint centres A_i in the platform frame, m."""
    b: np.ndarray
    """(6, 3) rail foot points B_i in the base frame (z = 0), m."""
    l: np.ndarray
    """(6,) link lengths A_i C_i, m."""
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """(3,) centre of mass of the platform in the platform frame, m."""
    u: np.ndarray | None = None
    """(6, 3) unit rail directions in the base frame (None: vertical, +z); normalised here, a zero
    row refused. The slider of leg i is at C_i = b_i + theta_i u_i."""

    def __post_init__(self) -> None:
        u = np.tile([0.0, 0.0, 1.0], (N_LEGS, 1)) if self.u is None else np.asarray(self.u, dtype=float)
        if u.shape != (N_LEGS, 3):
            raise InputError(f"geometry u: expected shape (6, 3), got {u.shape}")
        norm = np.linalg.norm(u, axis=1)
        for i, n in enumerate(norm):
            if not (np.isfinite(n) and n > 1e-12):
                raise InputError(f"geometry u[{i}] (rail of leg {i + 1}) = {u[i].tolist()}: expected a non-zero direction")
        object.__setattr__(self, "u", u / norm[:, None])
        for name, shape in (("a", (6, 3)), ("b", (6, 3)), ("l", (6,)), ("com", (3,)), ("u", (6, 3))):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise InputError(f"geometry {name}: expected shape {shape}, got {value.shape}")
            bad = np.argwhere(~np.isfinite(value))
            if bad.size:
                raise InputError(f"geometry {name}{list(bad[0])} = {value[tuple(bad[0])]}: not finite")
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        for i, li in enumerate(self.l):
            if li <= 0:
                raise InputError(f"geometry l[{i}] (leg {i + 1}) = {li}: expected > 0 m")

    @property
    def vertical_rails(self) -> bool:
        """Every rail vertical (+z) with its origin in the base plane z = 0: the symmetric machine's
        layout, for which the model keeps the expressions of Eqs. 1-4 (theta_i = z_Ai - h_i)."""
        return bool(np.all(self.u == np.array([0.0, 0.0, 1.0])) and np.all(self.b[:, 2] == 0))


def joint_layout_sx(radius: ca.SX, psi: ca.SX) -> ca.SX:
    """:func:`joint_layout` with symbolic radius and angle: SX (6, 3)."""
    rows = []
    for k in range(N_LEGS):
        angle = math.radians(120.0) * (k // 2) + (-0.5 if k % 2 == 0 else 0.5) * psi
        rows.append(ca.horzcat(radius * ca.cos(angle), radius * ca.sin(angle), 0))
    return ca.vertcat(*rows)


@dataclass(frozen=True, eq=False)
class SymbolicGeometry:
    """A :class:`Geometry` whose joints are CasADi expressions (for design-parametric functions)."""

    a: ca.SX
    """(6, 3) platform joints in the platform frame."""
    b: ca.SX
    """(6, 3) rail foot points (z = 0)."""
    l: ca.SX
    """(6,) link lengths."""
    vertical_rails = True
    """Rails vertical through (b_x, b_y, 0) (the layout of Fig. 2a)."""

    @classmethod
    def from_design(cls, l: ca.SX, psi_p: ca.SX, psi_b: ca.SX, R_p: ca.SX, R_b: ca.SX) -> SymbolicGeometry:
        """The joint layout of Fig. 2a for symbolic design parameters."""
        return cls(a=joint_layout_sx(R_p, psi_p), b=joint_layout_sx(R_b, psi_b), l=ca.repmat(l, N_LEGS, 1))
