"""Workspace maps: which platform positions satisfy every limit, and by how much.

A map evaluates the compiled analysis function on a grid of (x, y) at a fixed height and
orientation and classifies each point against the machine's limits (:mod:`hexapod.models.limits`: reach,
stroke, sigma * det(E) >= eps_star, alpha_i <= alpha_KP, e_z >= e_z_min).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .exceptions import InputError
from .limits import BY_KEY, QUANTITIES, first_broken
from .model import Model


@dataclass(frozen=True)
class WorkspaceMap:
    x: np.ndarray
    """(nx,) grid of x, m."""
    y: np.ndarray
    """(ny,) grid of y, m."""
    orientation: np.ndarray
    """(roll, pitch, yaw) of every pose, rad."""
    z: float
    """Height of the platform origin, m."""
    reachable: np.ndarray
    """(ny, nx) every leg reaches."""
    feasible: np.ndarray
    """(ny, nx) every limit holds."""
    limit: np.ndarray
    """(ny, nx) index in LIMIT_CODES of the first broken limit (0 = feasible)."""
    sigma_det_E: np.ndarray
    """(ny, nx) sigma * det(E), m^3 (NaN where unreachable)."""
    alpha_max: np.ndarray
    """(ny, nx) largest pressure angle, rad (NaN where unreachable)."""
    theta_min: np.ndarray
    """(ny, nx) lowest slider, m (NaN where a leg cannot reach)."""
    theta_max: np.ndarray
    """(ny, nx) highest slider, m."""


LIMIT_CODES = ("feasible", *QUANTITIES)
"""Codes of a map's ``limit``: index 0 = every limit holds, else the first broken limit in this order."""


def workspace_map(
    model: Model,
    x: np.ndarray,
    y: np.ndarray,
    z: float,
    orientation: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> WorkspaceMap:
    """Evaluate every limit on the grid x * y at height z and the given orientation (rad)."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    for name, v in (("x", x), ("y", y)):
        if v.ndim != 1 or v.size == 0 or not np.all(np.isfinite(v)):
            raise InputError(f"workspace grid {name}: expected a non-empty 1-D array of finite values")
    if not np.isfinite(z):
        raise InputError(f"workspace z = {z!r}: expected a finite height (m)")
    X, Y = np.meshgrid(x, y)
    Q = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z), np.tile(np.asarray(orientation, float), (X.size, 1))])
    res = model.num.analysis(Q)
    code, shape = first_broken(res, model.machine.limits, model.sigma), X.shape
    sdet, alpha = (BY_KEY[k].value(res, model.sigma) for k in ("sigma_det_E", "alpha"))  # NaN where unreachable
    return WorkspaceMap(
        x=x,
        y=y,
        orientation=np.asarray(orientation, float),
        z=float(z),
        reachable=(code != 1).reshape(shape),
        feasible=(code == 0).reshape(shape),
        limit=code.reshape(shape),
        sigma_det_E=sdet.reshape(shape),
        alpha_max=np.max(alpha, axis=-1).reshape(shape),
        theta_min=np.min(res["theta"], axis=-1).reshape(shape),
        theta_max=np.max(res["theta"], axis=-1).reshape(shape),
    )
