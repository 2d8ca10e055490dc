"""The model of one machine: every quantity as a ``casadi.Function`` and as a numpy callable.

>>> from hexapod.models import Model, load_machine
>>> model = Model(load_machine())
>>> model.sym.analysis            # casadi.Function: symbolic, differentiable
>>> model.num.analysis(q)         # dict of numpy arrays; q of shape (6,) or (N, 6)

``sym`` holds the symbolic functions (for optimizers); ``num`` evaluates the same functions
on one numpy point or a batch, through compiled C (:mod:`hexapod.models.codegen`) or CasADi's
virtual machine. Functions are built on first use.

Functions (inputs -> outputs; q = pose (x, y, z, roll, pitch, yaw), dq its rates):

========================== =========================== =========================================
name                       inputs                      outputs
========================== =========================== =========================================
platform_points            q                           A (6x3, row i = joint of leg i+1)
ik                         q                           theta (6), reach_margin (6)
wrench                     q                           E (6x6), det_E, e_z (6)
pressure                   q                           alpha (6), alpha_excess (6)
analysis                   q                           theta, reach_margin, det_E, alpha, e_z
jacobian_theta             q                           J_theta (6x6) = d theta / d q
actuator_rates             q, dq, ddq, dddq            theta, dtheta, ddtheta, dddtheta (6 each)
det_gradient_ik            q                           grad (6): sliders following IK
det_gradient_locked        q                           grad (6): sliders locked (paper's example)
decoupling                 q                           D (6x6), coupling_index
kinetic_energy_pose        q, dq                       T
kinetic_energy_actuator    q, dtheta                   T (Eq. 11)
potential_energy           q                           V
mass_matrix_pose           q                           M_q (6x6)
mass_matrix_actuator       q                           M_theta (6x6)
inverse_dynamics_pose      q, dq, ddq                  Q (6)
inverse_dynamics_actuator  q, dtheta, ddtheta          Q (6)
forward_dynamics           q, dq, Q                    ddq (6)
gravity_compensation       q                           Q (6)
========================== =========================== =========================================
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from . import decoupling, dynamics, fk, pressure, screws, singularity
from .codegen import CompiledFunction, densified, warn_no_compiler
from .exceptions import CompilerUnavailable, ForwardKinematicsError, InputError, PoseInputError
from .fk import FKResult
from .geometry import Geometry
from .kinematics import leg_heights, platform_points, rotation_matrix, slider_points, transmission
from .machine import Machine

POSE_NAMES = ("x", "y", "z", "roll", "pitch", "yaw")
"""The axes of a pose (m, m, m, rad, rad, rad) and, in ANGLE_NAMES, its angles (deg in files)."""
ANGLE_NAMES = frozenset(POSE_NAMES[3:])
BACKENDS = ("auto", "compiled", "vm")

def _rows_to_sx(rows: list[list[ca.SX]]) -> ca.SX:
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


class SymbolicModel:
    """Builds the ``casadi.Function`` of each quantity for one geometry and mass model."""

    def __init__(self, geometry: Geometry, mass, limits):
        self.geometry = geometry
        self.mass = mass
        self.limits = limits
        self._cache: dict[str, ca.Function] = {}
        self._builders: dict[str, Callable[[], ca.Function]] = {
            name[len("_build_"):]: getattr(self, name) for name in dir(self) if name.startswith("_build_")
        }

    @property
    def names(self) -> list[str]:
        return sorted(self._builders)

    def __getattr__(self, name: str) -> ca.Function:
        builders = self.__dict__.get("_builders", {})
        if name not in builders:
            raise AttributeError(f"no model function {name!r}; available: {', '.join(sorted(builders))}")
        if name not in self._cache:
            self._cache[name] = builders[name]()
        return self._cache[name]

    # -- shared pieces ---------------------------------------------------------------------
    def _pose(self):
        q = ca.SX.sym("q", 6)
        A = platform_points(q, self.geometry)
        theta, margin = leg_heights(A, self.geometry)
        C = slider_points(theta, self.geometry)
        rows = screws.wrench_rows(A, C, self.geometry.l)
        return q, A, theta, margin, rows

    # -- kinematics and screws -------------------------------------------------------------
    def _build_platform_points(self) -> ca.Function:
        q, A, *_ = self._pose()
        return ca.Function("platform_points", [q], [ca.horzcat(*A).T], ["q"], ["A"])

    def _build_ik(self) -> ca.Function:
        q, _, theta, margin, _ = self._pose()
        return ca.Function("ik", [q], [ca.vertcat(*theta), ca.vertcat(*margin)], ["q"], ["theta", "reach_margin"])

    def _build_wrench(self) -> ca.Function:
        q, _, _, _, rows = self._pose()
        det = screws.determinant(rows)
        e_z = ca.vertcat(*transmission(rows, self.geometry))
        return ca.Function("wrench", [q], [_rows_to_sx(rows), det, e_z], ["q"], ["E", "det_E", "e_z"])

    def _build_pressure(self) -> ca.Function:
        q, A, _, _, rows = self._pose()
        det, adj = screws.det_and_adjugate(rows)
        alpha = pressure.pressure_angles(rows, adj, A)
        excess = pressure.pressure_excess(det, adj, A, self.limits.alpha_kp)
        return ca.Function("pressure", [q], [ca.vertcat(*alpha), ca.vertcat(*excess)], ["q"], ["alpha", "alpha_excess"])

    def _build_analysis(self) -> ca.Function:
        q, A, theta, margin, rows = self._pose()
        det, adj = screws.det_and_adjugate(rows)
        alpha = pressure.pressure_angles(rows, adj, A)
        e_z = ca.vertcat(*transmission(rows, self.geometry))
        return ca.Function(
            "analysis",
            [q],
            [ca.vertcat(*theta), ca.vertcat(*margin), det, ca.vertcat(*alpha), e_z],
            ["q"],
            ["theta", "reach_margin", "det_E", "alpha", "e_z"],
        )

    def _build_actuator_rates(self) -> ca.Function:
        # theta along the cubic q(t) = q + dq t + ddq t^2/2 + dddq t^3/6: its first three time
        # derivatives at t = 0 are exactly those of theta along any path with these rates
        q, dq, ddq, dddq = (ca.SX.sym(n, 6) for n in ("q", "dq", "ddq", "dddq"))
        t = ca.SX.sym("t")
        qt = q + dq * t + ddq * (t**2 / 2) + dddq * (t**3 / 6)
        theta_t = self.ik(qt)[0]
        d1 = ca.jacobian(theta_t, t)
        d2 = ca.jacobian(d1, t)
        d3 = ca.jacobian(d2, t)
        outs = [ca.substitute(e, t, 0) for e in (theta_t, d1, d2, d3)]
        return ca.Function(
            "actuator_rates", [q, dq, ddq, dddq], outs,
            ["q", "dq", "ddq", "dddq"], ["theta", "dtheta", "ddtheta", "dddtheta"],
        )

    def _build_jacobian_theta(self) -> ca.Function:
        q, _, theta, _, _ = self._pose()
        return ca.Function("jacobian_theta", [q], [ca.jacobian(ca.vertcat(*theta), q)], ["q"], ["J_theta"])

    def _gradient(self, leg_model: str) -> ca.Function:
        q, A, *_ = self._pose()
        grad = singularity.det_gradient(A, self.geometry, leg_model)
        return ca.Function(f"det_gradient_{leg_model}", [q], [grad], ["q"], ["grad"])

    def _build_det_gradient_ik(self) -> ca.Function:
        return self._gradient("ik")

    def _build_det_gradient_locked(self) -> ca.Function:
        return self._gradient("locked")

    def _build_decoupling(self) -> ca.Function:
        q, _, _, _, rows = self._pose()
        rows_c = screws.shift_moment_origin(rows, dynamics.centre_of_mass(q, self.geometry))
        G = ca.diag(ca.vertcat(*transmission(rows, self.geometry)))
        R = rotation_matrix(q[3:6])
        J_sqrt = ca.mtimes(ca.mtimes(R, ca.diag(ca.sqrt(ca.DM(self.mass.J)))), R.T)
        D = decoupling.decoupling_matrix(rows_c, G, self.mass.m, J_sqrt)
        return ca.Function("decoupling", [q], [D, decoupling.coupling_index(D)], ["q"], ["D", "coupling_index"])

    # -- dynamics --------------------------------------------------------------------------
    def _build_kinetic_energy_pose(self) -> ca.Function:
        q, dq = ca.SX.sym("q", 6), ca.SX.sym("dq", 6)
        T = dynamics.kinetic_energy_pose(q, dq, self.geometry, self.mass)
        return ca.Function("kinetic_energy_pose", [q, dq], [T], ["q", "dq"], ["T"])

    def _build_kinetic_energy_actuator(self) -> ca.Function:
        q, w = ca.SX.sym("q", 6), ca.SX.sym("dtheta", 6)
        T = dynamics.kinetic_energy_actuator(q, w, self.geometry, self.mass)
        return ca.Function("kinetic_energy_actuator", [q, w], [T], ["q", "dtheta"], ["T"])

    def _build_potential_energy(self) -> ca.Function:
        q = ca.SX.sym("q", 6)
        return ca.Function("potential_energy", [q], [dynamics.potential_energy(q, self.geometry, self.mass)], ["q"], ["V"])

    def _build_mass_matrix_pose(self) -> ca.Function:
        q, dq = ca.SX.sym("q", 6), ca.SX.sym("dq", 6)
        M_q, _, _ = dynamics.pose_dynamics(q, dq, self.geometry, self.mass)
        return ca.Function("mass_matrix_pose", [q], [ca.densify(M_q)], ["q"], ["M_q"])

    def _build_mass_matrix_actuator(self) -> ca.Function:
        q = ca.SX.sym("q", 6)
        M = dynamics.actuator_mass_matrix(q, self.geometry, self.mass)
        return ca.Function("mass_matrix_actuator", [q], [ca.densify(M)], ["q"], ["M_theta"])

    def _build_inverse_dynamics_pose(self) -> ca.Function:
        q, dq, ddq = ca.SX.sym("q", 6), ca.SX.sym("dq", 6), ca.SX.sym("ddq", 6)
        M_q, h, J = dynamics.pose_dynamics(q, dq, self.geometry, self.mass)
        Q = ca.solve(J.T, ca.mtimes(M_q, ddq) + h)
        return ca.Function("inverse_dynamics_pose", [q, dq, ddq], [Q], ["q", "dq", "ddq"], ["Q"])

    def _build_inverse_dynamics_actuator(self) -> ca.Function:
        q, w, dw = ca.SX.sym("q", 6), ca.SX.sym("dtheta", 6), ca.SX.sym("ddtheta", 6)
        Q = dynamics.actuator_inverse_dynamics(q, w, dw, self.geometry, self.mass)
        return ca.Function("inverse_dynamics_actuator", [q, w, dw], [Q], ["q", "dtheta", "ddtheta"], ["Q"])

    def _build_pose_residual(self) -> ca.Function:
        q, dq, ddq, Q = (ca.SX.sym(n, 6) for n in ("q", "dq", "ddq", "Q"))
        r = dynamics.pose_residual(q, dq, ddq, Q, self.geometry, self.mass)
        return ca.Function("pose_residual", [q, dq, ddq, Q], [r], ["q", "dq", "ddq", "Q"], ["r"])

    def _build_forward_dynamics(self) -> ca.Function:
        q, dq, Q = ca.SX.sym("q", 6), ca.SX.sym("dq", 6), ca.SX.sym("Q", 6)
        M_q, h, J = dynamics.pose_dynamics(q, dq, self.geometry, self.mass)
        ddq = ca.solve(M_q, ca.mtimes(J.T, Q) - h)
        return ca.Function("forward_dynamics", [q, dq, Q], [ddq], ["q", "dq", "Q"], ["ddq"])

    def _build_gravity_compensation(self) -> ca.Function:
        q = ca.SX.sym("q", 6)
        # at rest, h(q, 0) = dV/dq, so J_theta^T Q = dV/dq
        V = dynamics.potential_energy(q, self.geometry, self.mass)
        J = self.jacobian_theta(q)
        return ca.Function("gravity_compensation", [q], [ca.solve(J.T, ca.gradient(V, q))], ["q"], ["Q"])


class NumericFunction:
    """A ``casadi.Function`` evaluated on numpy input: one point or a batch.

    Each input is given with its own shape (a 6-vector as (6,), a matrix as (r, c)) for one
    point, or with a leading batch axis ((N, 6), (N, r, c)); an input without the batch axis
    is shared by every point of the batch. Outputs have the batch axis when any input has it,
    and come back as a dict keyed by output name. Inputs are checked: wrong shapes and non-finite
    entries raise :class:`PoseInputError` naming the input, the index and the value.
    """

    VM_CHUNK = 256

    def __init__(self, f: ca.Function, backend: str = "auto", flags: tuple[str, ...] | None = None):
        if backend not in BACKENDS:
            raise ValueError(f"backend = {backend!r}: expected one of {BACKENDS}")
        self.function = f
        self.in_shapes = [self._shape(f.size_in(k)) for k in range(f.n_in())]
        self.out_shapes = [self._shape(f.size_out(k)) for k in range(f.n_out())]
        self.out_names = f.name_out()
        self.in_names = f.name_in()
        self._n_in = f.n_in()
        self._in_sizes = [int(np.prod(s)) for s in self.in_shapes]
        self._out_sizes = [int(np.prod(s)) for s in self.out_shapes]
        self._compiled: CompiledFunction | None = None
        self._vm_map: ca.Function | None = None
        self.backend = "vm"
        if backend in ("auto", "compiled"):
            try:
                dense = densified(f)
                self._compiled = CompiledFunction(dense, **({"flags": flags} if flags else {}))
                self.backend = "compiled"
            except CompilerUnavailable as err:
                if backend == "compiled":
                    raise
                warn_no_compiler(err)

    @staticmethod
    def _shape(size: tuple[int, int]) -> tuple[int, ...]:
        r, c = size
        return (r,) if c == 1 else (r, c)

    def _prepare(self, args: tuple[Any, ...]) -> tuple[list[np.ndarray], int | None]:
        if len(args) != self._n_in:
            f = self.function
            raise PoseInputError(
                f"{f.name()}: expected {f.n_in()} inputs ({', '.join(f.name_in())}), got {len(args)}"
            )
        batch: int | None = None
        flat = []
        for k, x in enumerate(args):
            shape = self.in_shapes[k]
            arr = x if type(x) is np.ndarray and x.dtype == np.float64 else self._as_array(k, x)
            if arr.shape == shape:
                n = None
            elif arr.ndim == len(shape) + 1 and arr.shape[1:] == shape:
                n = arr.shape[0]
                if batch is not None and n != batch:
                    raise PoseInputError(f"{self.in_names[k]}: batch of {n}, but an earlier input has {batch}")
                batch = n
            else:
                raise PoseInputError(
                    f"{self.in_names[k]}: expected shape {shape} or (N, {', '.join(map(str, shape))}), got {arr.shape}"
                )
            if not np.isfinite(arr).all():
                self._raise_not_finite(k, arr)
            flat.append(arr)
        return flat, batch

    def _as_array(self, k: int, x: Any) -> np.ndarray:
        try:
            return np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise PoseInputError(f"{self.in_names[k]}: not numeric ({err})") from err

    def _raise_not_finite(self, k: int, arr: np.ndarray) -> None:
        name, shape = self.in_names[k], self.in_shapes[k]
        idx = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        label = f" ({POSE_NAMES[idx[-1]]})" if name == "q" and shape == (6,) else ""
        raise PoseInputError(f"{name}{list(idx)}{label} = {arr[idx]}: not finite")

    def __call__(self, *args: Any) -> dict[str, np.ndarray]:
        flat, batch = self._prepare(args)
        n = 1 if batch is None else batch
        # CasADi's column-major layout, one row per point; an input without batch axis is
        # a single row that every point shares
        cols = []
        for arr, shape, size in zip(flat, self.in_shapes, self._in_sizes):
            rows = 1 if arr.shape == shape else n
            if len(shape) == 2:
                arr = np.ascontiguousarray(arr.reshape(rows, *shape).transpose(0, 2, 1))
            cols.append(arr.reshape(rows, size))
        if n == 0:
            outs = [np.empty((0, size)) for size in self._out_sizes]
        elif self._compiled is not None:
            outs = self._compiled(cols, n)
        else:
            outs = self._vm(cols, n)
        result = {}
        for name, y, shape in zip(self.out_names, outs, self.out_shapes):
            if len(shape) == 2:
                y = y.reshape(n, shape[1], shape[0]).transpose(0, 2, 1)
            elif shape == (1,):
                y = y.reshape(n)
            result[name] = y if batch is not None else y[0]
        return result

    def _vm(self, cols: list[np.ndarray], n: int) -> list[np.ndarray]:
        f = self.function
        cols = [c if c.shape[0] == n else np.broadcast_to(c, (n, c.shape[1])) for c in cols]
        if n == 1:
            res = f.call([ca.DM(c.reshape(f.size_in(k), order="F")) for k, c in enumerate(cols)])
            return [np.asarray(ca.densify(r)).reshape(1, -1, order="F") for r in res]
        if self._vm_map is None:
            self._vm_map = f.map(self.VM_CHUNK, "serial")
        chunk = self.VM_CHUNK
        outs = [np.empty((n, f.numel_out(k))) for k in range(f.n_out())]
        for start in range(0, n, chunk):
            stop = min(start + chunk, n)
            args = []
            for c in cols:
                block = c[start:stop]
                if stop - start < chunk:
                    block = np.vstack([block, np.repeat(block[-1:], chunk - (stop - start), axis=0)])
                args.append(ca.DM(block.T))
            res = self._vm_map.call(args)
            for k, r in enumerate(res):
                outs[k][start:stop] = _unmap(np.asarray(ca.densify(r)), f.size_out(k), chunk)[: stop - start]
        return outs


def _unmap(block: np.ndarray, size: tuple[int, int], chunk: int) -> np.ndarray:
    """(r, c*chunk) horizontally stacked outputs -> (chunk, r*c) column-major rows."""
    r, c = size
    return block.reshape(r, chunk, c).transpose(1, 2, 0).reshape(chunk, r * c)


class _Namespace:
    def __init__(self, getter: Callable[[str], Any], names: list[str]):
        self._getter = getter
        self._names = names

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        return self._getter(name)

    def __dir__(self) -> list[str]:
        return list(self._names)


class Model:
    """The machine's model: ``model.sym.<name>`` (casadi.Function), ``model.num.<name>`` (numpy)."""

    def __init__(self, machine: Machine, backend: str = "auto"):
        if backend not in BACKENDS:
            raise ValueError(f"backend = {backend!r}: expected one of {BACKENDS}")
        self.machine = machine
        self.backend = backend
        self.symbolic = SymbolicModel(machine.geometry, machine.mass, machine.limits)
        self._numeric: dict[str, NumericFunction] = {}
        self.sym = _Namespace(lambda n: getattr(self.symbolic, n), self.symbolic.names)
        self.num = _Namespace(self.numeric, self.symbolic.names)
        self._sigma: float | None = None
        self._fk_solver: ca.Function | None = None

    def numeric(self, name: str) -> NumericFunction:
        """The numpy callable of the model function ``name``."""
        if name not in self._numeric:
            self._numeric[name] = NumericFunction(getattr(self.symbolic, name), self.backend)
        return self._numeric[name]

    @property
    def sigma(self) -> float:
        """Assembly-mode sign: sign(det E) at the home pose."""
        if self._sigma is None:
            d = float(self.num.wrench(self.machine.home)["det_E"])
            self._sigma = 1.0 if d >= 0 else -1.0
        return self._sigma

    def singular_twists(self, q: np.ndarray, leg_model: str = "ik") -> tuple[np.ndarray, np.ndarray]:
        """(gradient, five twists inside singularity) at pose q (Eqs. 6-10)."""
        grad = self.numeric(f"det_gradient_{leg_model}")(q)["grad"]
        return grad, singularity.singular_twists(grad)

    def forward_kinematics(
        self, theta: np.ndarray, q0: np.ndarray | None = None, tol: float = 1e-12, max_iter: int = 50
    ) -> FKResult:
        """The pose of the nominal assembly mode with IK(q) = theta (:mod:`hexapod.models.fk`).

        Newton's method on IK(q) = theta from q0 (default home) first (CasADi's rootfinder: fast,
        and the answers the model gave before the mode check), kept when it converges to a pose
        of the nominal mode; otherwise damped Newton with a line search from q0; when that ends
        in another assembly mode, on the other branch of a leg or nowhere, the nominal mode is
        followed by continuation from home (theta moved from IK(home) to theta in steps, halved where
        Newton fails or sigma * det(E) changes sign). Raises :class:`ForwardKinematicsError`
        when neither gives a pose of the nominal mode, saying which mode Newton found if any.
        """
        theta = self._check_vector("theta", theta, "actuator positions (m)")
        start = self.machine.home if q0 is None else self._check_vector("q0", q0, "pose")
        limit = max(1e3 * tol, 1e-9)
        plain = self._plain_newton(theta, start, tol, max_iter, limit)
        if plain is not None:
            return plain
        run = fk.solve(self.machine.geometry, theta, start[None], tol, max_iter)
        direct = self._fk_result(theta, run.q[0], int(run.iterations[0]))
        if run.branch_ok[0] and direct.residual <= limit and direct.nominal:
            return direct
        path = self._fk_continuation(theta, tol, max_iter, limit)
        if path is not None:
            return path
        where = f"theta = {np.round(theta, 9).tolist()} m"
        if run.branch_ok[0] and direct.residual <= limit:
            others = [m for m in self.assembly_modes(theta) if m.nominal]
            elsewhere = (
                "; Model.assembly_modes finds no solution with sigma*det(E) > 0" if not others else
                "; Model.assembly_modes finds " + ", ".join(
                    f"q = {_pose_text(m.q)} (sigma*det(E) = {m.sigma_det_E:.4g} m^3)" for m in others)
                + " with sigma*det(E) > 0, not connected to home along the path"
            )
            raise ForwardKinematicsError(
                f"forward kinematics of {where} from q0 = {_pose_text(start)} converged to another assembly mode: "
                f"q = {_pose_text(direct.q)} with sigma*det(E) = {direct.sigma_det_E:.4g} m^3 <= 0 (the nominal mode "
                f"has sigma*det(E) > 0), and continuation from home crosses det(E) = 0 or fails{elsewhere}"
            )
        if direct.residual <= limit or run.converged[0]:
            raise ForwardKinematicsError(
                f"forward kinematics of {where} from q0 = {_pose_text(start)} converged to a pose with a slider above "
                f"its platform joint (the other branch of the leg, not a solution of the IK), and continuation "
                f"from home fails"
            )
        raise ForwardKinematicsError(
            f"forward kinematics did not converge for {where} from q0 = {_pose_text(start)} (loop-closure residual "
            f"{run.closure[0]:.3g} m after {int(run.iterations[0])} damped Newton iterations, limit {tol:.1g} m), "
            f"nor by continuation from home: no pose of the nominal assembly mode found"
        )

    def forward_kinematics_batch(
        self, theta: np.ndarray, q0: np.ndarray | None = None, tol: float = 1e-12, max_iter: int = 50
    ) -> fk.FKBatch:
        """Forward kinematics of each row of theta (N, 6), damped Newton from q0 ((6,) or (N, 6),
        default home) for all rows at once. No continuation and no exception for a row: each
        row reports whether it converged and whether it is in the nominal mode (``ok`` = both);
        :meth:`forward_kinematics` is the checked answer for one row."""
        th = np.array(theta, dtype=float)
        if th.ndim != 2 or th.shape[1] != 6 or not np.all(np.isfinite(th)):
            raise PoseInputError(f"theta: expected a finite (N, 6) array of actuator positions (m), got shape {th.shape}")
        start = self.machine.home if q0 is None else np.array(q0, dtype=float)
        start = np.broadcast_to(start, th.shape) if start.shape in ((6,), th.shape) else None
        if start is None or not np.all(np.isfinite(start)):
            raise PoseInputError(f"q0: expected a finite pose (6,) or one per row ({th.shape[0]}, 6)")
        geometry = self.machine.geometry
        run = fk.solve(geometry, th, start, tol, max_iter)
        ik_theta, _ = fk.ik(run.q, geometry)
        with np.errstate(invalid="ignore"):
            res = np.max(np.abs(ik_theta - th), axis=1)
        res = np.where(np.isfinite(res), res, np.inf)
        det = fk.det_E(run.q, th, geometry)
        converged = run.converged & run.branch_ok & (res <= max(1e3 * tol, 1e-9))
        return fk.FKBatch(q=run.q, residual=res, det_E=det, sigma_det_E=self.sigma * det,
                          nominal=self.sigma * det > 0, converged=converged, iterations=run.iterations)

    def assembly_modes(self, theta: np.ndarray, starts: int = 512, tol: float = 1e-12, max_iter: int = 80) -> list[FKResult]:
        """Every real pose with IK(q) = theta that damped Newton finds from a fixed set of starts.

        The starts are the home pose and ``starts`` points of an unscrambled Halton sequence over
        every orientation and the positions the legs can close (:func:`hexapod.models.fk.start_poses`),
        so the answer is deterministic. Nothing proves it complete: a mode whose basin of attraction
        holds none of the starts is missed (docs/model.md gives how it compares with random
        multi-start). Each mode carries det(E), sigma * det(E), whether it is nominal and the
        limits it breaks; the nominal ones come first, then by decreasing sigma * det(E).
        """
        theta = self._check_vector("theta", theta, "actuator positions (m)")
        if not (isinstance(starts, int) and starts >= 1):
            raise InputError(f"starts = {starts!r}: expected a whole number >= 1")
        geometry, limit = self.machine.geometry, max(1e3 * tol, 1e-9)
        q0 = np.vstack([self.machine.home[None], fk.start_poses(geometry, theta, starts)])
        run = fk.solve(geometry, theta, q0, tol, max_iter)
        good = np.flatnonzero(run.converged & run.branch_ok)
        q = run.q[good]
        th, _ = fk.ik(q, geometry)
        with np.errstate(invalid="ignore"):
            close = np.max(np.abs(th - theta), axis=1) <= limit
        q, iterations = q[close], run.iterations[good][close]
        if q.shape[0] == 0:
            return []
        keep = fk.distinct(q)
        found = [self._fk_result(theta, q[k], int(iterations[k])) for k in keep]
        from .limits import pose_violations

        violations = pose_violations(self.num.analysis(np.array([r.q for r in found])), self.machine.limits, self.sigma)
        out = [dataclasses.replace(r, violations=v) for r, v in zip(found, violations)]
        return sorted(out, key=lambda r: (not r.nominal, -r.sigma_det_E))

    @staticmethod
    def _check_vector(name: str, value: Any, what: str) -> np.ndarray:
        try:
            v = np.array(value, dtype=float)
        except (TypeError, ValueError) as err:
            raise PoseInputError(f"{name} = {value!r}: expected 6 finite {what}") from err
        if v.shape != (6,) or not np.all(np.isfinite(v)):
            raise PoseInputError(f"{name} = {v.tolist()}: expected 6 finite {what}")
        return v

    def _fk_result(self, theta: np.ndarray, q: np.ndarray, iterations: int) -> FKResult:
        geometry = self.machine.geometry
        th, _ = fk.ik(q[None], geometry)
        res = float(np.max(np.abs(th[0] - theta)))
        det = float(fk.det_E(q[None], theta[None], geometry)[0])
        sd = self.sigma * det
        return FKResult(q=q, residual=res if np.isfinite(res) else math.inf, det_E=det, sigma_det_E=sd,
                        nominal=bool(sd > 0), iterations=iterations)

    def _plain_newton(self, theta: np.ndarray, start: np.ndarray, tol: float, max_iter: int, limit: float) -> FKResult | None:
        """Newton's method on IK(q) - theta (CasADi's rootfinder) from start: the fast first try,
        whose answers are those the model gave before the mode check; kept only when it converges
        within the limit to a pose of the nominal mode."""
        if self._fk_solver is None:
            q, p = ca.SX.sym("q", 6), ca.SX.sym("theta", 6)
            rf = ca.Function("fk_residual", [q, p], [self.symbolic.ik(q)[0] - p])
            self._fk_solver = ca.rootfinder("fk", "newton", rf, {"abstol": tol, "max_iter": max_iter, "error_on_fail": False})
        try:
            sol = np.asarray(self._fk_solver(start, theta)).reshape(6)
        except RuntimeError:
            return None
        if not (self._fk_solver.stats().get("success", False) and np.all(np.isfinite(sol))):
            return None
        result = self._fk_result(theta, sol, int(self._fk_solver.stats().get("iter_count", 0)))
        return result if result.residual <= limit and result.nominal else None

    def _fk_continuation(self, theta: np.ndarray, tol: float, max_iter: int, limit: float) -> FKResult | None:
        """Follow the nominal mode from home along theta(s) = (1 - s) IK(home) + s theta."""
        geometry = self.machine.geometry
        q = np.array(self.machine.home, dtype=float)
        start = fk.ik(q[None], geometry)[0][0]
        s, ds, total = 0.0, 0.125, 0
        while s < 1.0:
            s_next = min(1.0, s + ds)
            target = start + s_next * (theta - start)
            run = fk.solve(geometry, target, q[None], tol, max_iter)
            total += int(run.iterations[0])
            sd = self.sigma * float(fk.det_E(run.q, target[None], geometry)[0])
            if run.converged[0] and run.branch_ok[0] and sd > 0:
                q, s = run.q[0], s_next
                ds = min(0.25, 2 * ds)
            else:
                ds /= 2
                if ds < 1.0 / 512:
                    return None
        result = self._fk_result(theta, q, total)
        return result if result.residual <= limit and result.nominal else None


def _pose_text(q: np.ndarray) -> str:
    """A pose in words: x y z in m, angles in deg."""
    return f"[{q[0]:.6g}, {q[1]:.6g}, {q[2]:.6g} m, {math.degrees(q[3]):.4g}, {math.degrees(q[4]):.4g}, {math.degrees(q[5]):.4g} deg]"


def decoupling_from_wrenches(E: np.ndarray, G: np.ndarray, m: float, J_base: np.ndarray) -> tuple[np.ndarray, float]:
    """D = M^(1/2) E^-1 G and the coupling index for a given E (about the centre of mass), G, m, J_base."""
    E = np.asarray(E, dtype=float)
    rows = [[ca.SX(float(E[i, j])) for j in range(6)] for i in range(6)]
    w, V = np.linalg.eigh(np.asarray(J_base, dtype=float))
    J_sqrt = ca.DM(V @ np.diag(np.sqrt(w)) @ V.T)
    D = decoupling.decoupling_matrix(rows, ca.DM(np.asarray(G, dtype=float)), m, J_sqrt)
    idx = decoupling.coupling_index(D)
    return np.array(ca.evalf(D)), float(ca.evalf(idx))
