"""The sweep kernel: criteria N_p, N_c, D_e of one design over a pose grid, exactly and fast.

Built from the same symbolic model as everything else (``hexapod.models`` builders with a
symbolic geometry), compiled once and cached on disk. It exploits the structure of the grid
while staying exact:

- Vertical rails: a platform translation dz moves every A_i and C_i by the same dz, so the
  link directions e_i do not change and the moments change as for a shift of the moment origin.
  det(E) and the pressure angles therefore do not depend on z (tested). The kernel evaluates
  them once per (x, y, orientation), at z = 0.
- theta_i(z) = z + c_i with c_i = theta_i at z = 0, so the stroke holds on the whole interval
  stroke_min - min c_i <= z <= stroke_max - max c_i: one comparison per z value, no IK.
- Rotations are shared by every position and every design: R is computed once per orientation
  (numpy) and passed to the kernel, which never evaluates a sine.
- Every ε of the study comes out of the same evaluation.

Definitions (the issue's, exact): a pose is feasible when every leg reaches, every theta_i is
inside the stroke, |det(E)| >= ε and, only if ``alpha_max`` is given, every alpha_i <=
alpha_max. N_p = number of grid positions (x, y, z) with at least one feasible orientation;
N_c = feasible poses / N_p; D_e = mean |det(E)| over the feasible poses; N_p = 0 gives
N_c = D_e = 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from hexapod.models import Design, joint_layout
from hexapod.models.codegen import CompiledFunction
from hexapod.models.geometry import N_LEGS, SymbolicGeometry
from hexapod.models.kinematics import leg_heights, platform_points, rotation_matrix_np, slider_points
from hexapod.models.pressure import pressure_angles
from hexapod.models.screws import det_and_adjugate, determinant, wrench_rows

GEOMETRY_SIZE = 6 * 3 + 6 * 3 + 1  # a (6x3), b (6x3), l


def kernel_function(with_alpha: bool) -> ca.Function:
    """casadi.Function (geometry[37], xy[2], R[9] column-major) -> (min margin, c_min, c_max, det[, alpha_max])."""
    g = ca.SX.sym("geometry", GEOMETRY_SIZE)
    xy = ca.SX.sym("xy", 2)
    Rv = ca.SX.sym("R", 9)
    geom = SymbolicGeometry(
        a=ca.reshape(g[0:18], 3, 6).T, b=ca.reshape(g[18:36], 3, 6).T, l=ca.repmat(g[36], N_LEGS, 1)
    )
    q = ca.vertcat(xy, 0, 0, 0, 0)
    A = platform_points(q, geom, R=ca.reshape(Rv, 3, 3))
    c, margin = leg_heights(A, geom)  # theta_i at z = 0
    rows = wrench_rows(A, slider_points(c, geom), geom.l)
    outs = [ca.mmin(ca.vertcat(*margin)), ca.mmin(ca.vertcat(*c)), ca.mmax(ca.vertcat(*c))]
    names = ["min_margin", "c_min", "c_max", "det_E"]
    if with_alpha:
        det, adj = det_and_adjugate(rows)
        outs += [det, ca.mmax(ca.vertcat(*pressure_angles(rows, adj, A)))]
        names.append("alpha_max")
    else:
        outs.append(determinant(rows))
    name = "sweep_kernel_alpha" if with_alpha else "sweep_kernel"
    return ca.Function(name, [g, xy, Rv], outs, ["geometry", "xy", "R"], names)


MAX_MASK_HEIGHTS = 52  # heights per bit mask: 2^j stays exact in a double


def mask_kernel_function(with_alpha: bool, n_z: int, n_eps: int) -> ca.Function:
    """The kernel with the whole feasibility test inside: (geometry, xy, R, params) -> (|det E|, masks).

    params = (stroke_min, stroke_max, alpha_max, z_1..z_nz, eps_1..eps_ne). mask_e is the bit
    mask over the heights z_j at which the pose is feasible for eps_e: bit j set when every leg
    reaches, z_j + min c_i >= stroke_min, z_j + max c_i <= stroke_max, |det E| >= eps_e (and
    alpha_max <= alpha limit if ``with_alpha``). The comparisons are the same floating-point
    operations as the numpy form of :func:`evaluate_design`, so the results are identical.
    """
    if not 1 <= n_z <= MAX_MASK_HEIGHTS:
        raise ValueError(f"n_z = {n_z}: expected 1 <= n_z <= {MAX_MASK_HEIGHTS}")
    base = kernel_function(with_alpha)
    g, xy, Rv = ca.SX.sym("geometry", GEOMETRY_SIZE), ca.SX.sym("xy", 2), ca.SX.sym("R", 9)
    p = ca.SX.sym("params", 3 + n_z + n_eps)
    outs = base(g, xy, Rv)
    margin, c_min, c_max, det = outs[:4]
    ok = margin > 0
    if with_alpha:
        ok = ok * (outs[4] <= p[2])
    abs_det = ca.fabs(det)
    heights = 0
    for j in range(n_z):
        z = p[3 + j]
        heights = heights + (2.0**j) * ((z + c_min) >= p[0]) * ((z + c_max) <= p[1])
    masks = [ok * (abs_det >= p[3 + n_z + k]) * heights for k in range(n_eps)]
    name = f"sweep_mask{'_alpha' if with_alpha else ''}_{n_z}_{n_eps}"
    return ca.Function(name, [g, xy, Rv, p], [abs_det, *masks], ["geometry", "xy", "R", "params"],
                       ["abs_det", *[f"mask_{k}" for k in range(n_eps)]])


@lru_cache(maxsize=8)
def compiled_mask_kernel(with_alpha: bool, n_z: int, n_eps: int) -> CompiledFunction:
    return CompiledFunction(mask_kernel_function(with_alpha, n_z, n_eps))


@lru_cache(maxsize=2)
def compiled_kernel(with_alpha: bool) -> CompiledFunction:
    """The compiled kernel of this process (loaded from the on-disk cache after the first build)."""
    return CompiledFunction(kernel_function(with_alpha))


def geometry_vector(design: Design) -> np.ndarray:
    a = joint_layout(design.R_p, design.psi_p)
    b = joint_layout(design.R_b, design.psi_b)
    return np.concatenate([a.ravel(), b.ravel(), [design.l]])


@dataclass(frozen=True)
class PoseGrid:
    """The pose grid in the form the kernel uses."""

    xy: np.ndarray
    """(n_xy, 2) every (x, y), x outer."""
    z: np.ndarray
    """(n_z,) heights."""
    R: np.ndarray
    """(n_o, 9) column-major rotation matrices of every (roll, pitch, yaw), roll outer."""

    @classmethod
    def from_axes(cls, x, y, z, roll, pitch, yaw) -> PoseGrid:
        X, Y = np.meshgrid(x, y, indexing="ij")
        angles = np.array(np.meshgrid(roll, pitch, yaw, indexing="ij")).reshape(3, -1).T
        R = np.array([rotation_matrix_np(a).T.ravel() for a in angles])  # .T.ravel(): column-major
        return cls(xy=np.column_stack([X.ravel(), Y.ravel()]), z=np.asarray(z, float), R=R)

    @property
    def n_poses(self) -> int:
        return len(self.xy) * len(self.z) * len(self.R)


@dataclass(frozen=True)
class Criteria:
    N_p: int
    N_c: float
    D_e: float
    feasible: int
    """Number of feasible poses."""


def evaluate_design(
    design: Design,
    grid: PoseGrid,
    stroke: tuple[float, float],
    eps: tuple[float, ...],
    alpha_max: float | None,
) -> list[Criteria]:
    """(N_p, N_c, D_e) of one design for every ε, by the compiled kernel."""
    if len(grid.z) <= MAX_MASK_HEIGHTS:
        return _evaluate_masks(design, grid, stroke, eps, alpha_max)
    kernel = compiled_kernel(alpha_max is not None)
    n_o, n_xy = len(grid.R), len(grid.xy)
    outs = kernel.grid([geometry_vector(design), grid.xy, grid.R], [0, 0, 9], [0, 2, 0], n_o, n_xy)
    margin, c_min, c_max, det = (o.reshape(n_o, n_xy) for o in outs[:4])
    with np.errstate(invalid="ignore"):
        base = margin > 0
        if alpha_max is not None:
            base &= outs[4].reshape(n_o, n_xy) <= alpha_max
        z = grid.z
        # theta_i = z + c_i inside [stroke_min, stroke_max] for every leg
        in_stroke = ((z + c_min[..., None]) >= stroke[0]) & ((z + c_max[..., None]) <= stroke[1])  # (o, xy, z)
        abs_det = np.abs(det)
    results = []
    for e in eps:
        ok = base & (abs_det >= e)
        feas = in_stroke & ok[..., None]
        n_feasible = int(np.count_nonzero(feas))
        n_p = int(np.count_nonzero(np.any(feas, axis=0)))
        if n_p == 0:
            results.append(Criteria(0, 0.0, 0.0, 0))
            continue
        counts = np.count_nonzero(feas, axis=2)  # feasible heights per (o, xy)
        d_sum = float(np.sum(np.where(ok, abs_det, 0.0) * counts))
        results.append(Criteria(n_p, n_feasible / n_p, d_sum / n_feasible, n_feasible))
    return results


def _evaluate_masks(design, grid, stroke, eps, alpha_max) -> list[Criteria]:
    """The same criteria from the bit masks of :func:`mask_kernel_function` (no (o, xy, z) arrays)."""
    kernel = compiled_mask_kernel(alpha_max is not None, len(grid.z), len(eps))
    params = np.concatenate([[stroke[0], stroke[1], np.nan if alpha_max is None else alpha_max], grid.z, eps])
    n_o, n_xy = len(grid.R), len(grid.xy)
    outs = kernel.grid([geometry_vector(design), grid.xy, grid.R, params], [0, 0, 9, 0], [0, 2, 0, 0], n_o, n_xy)
    abs_det = outs[0].reshape(n_o, n_xy)
    results = []
    for k in range(len(eps)):
        mask = outs[1 + k].reshape(n_o, n_xy).astype(np.int64)
        counts = np.bitwise_count(mask)
        n_feasible = int(counts.sum())
        n_p = int(np.bitwise_count(np.bitwise_or.reduce(mask, axis=0)).sum())
        if n_p == 0:
            results.append(Criteria(0, 0.0, 0.0, 0))
            continue
        d_sum = float(np.sum(np.where(counts > 0, abs_det, 0.0) * counts))
        results.append(Criteria(n_p, n_feasible / n_p, d_sum / n_feasible, n_feasible))
    return results
