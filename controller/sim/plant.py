"""The simulated machine: the model's pose-space Lagrangian dynamics, integrated at the drive cycle.

>>> plant = Plant(machine, PlantSettings(encoder_noise=1e-6), rng=np.random.default_rng(1))
>>> status = plant.step(Q)          # one RK4 step of machine.drive_cycle, forces held
>>> theta = plant.measure()         # encoder reading of the six drives, m

State x = (q, dq) in pose space (q = x, y, z, roll, pitch, yaw). One step integrates

    ddq = forward_dynamics(q, dq, Q_sat + ripple) + M_q(q)^-1 (J_c(q)^T F + [0; W(angles)^T M])

with the classical fourth-order Runge-Kutta method over ``dt`` (one RK4 step per
``integration_step``, the drive cycle by default), the forces and the wrench held over the step:

- ``Q_sat = clip(Q, -limits.force, +limits.force)``: the drives saturate; ``PlantStatus`` reports
  which actuators did. ``ripple`` is the optional Gaussian force ripple of
  :class:`~hexapod.controller.settings.PlantSettings` (not saturated).
- (F, M): the external wrench on the platform, force F at the centre of mass p_c and moment M,
  both in the base frame, from ``disturbance(t)`` or the settings' step wrench. Its generalized
  force in pose coordinates follows from virtual work, F . dp_c + M . dphi with
  dp_c = J_c dq (J_c = d p_c / d q, by CasADi) and dphi = W(angles) d(angles), W from
  :func:`hexapod.models.kinematics.angular_velocity_map`.
- Model mismatch: the plant is built from a copy of the machine whose platform mass (and
  inertia) are scaled; :attr:`Plant.model` is that model, the controller keeps the nominal one.

The whole step (four stages, the wrench term and the IK of the new pose) is one CasADi function
compiled to C and evaluated by :class:`FastFunction` with preallocated buffers: one foreign
call per plant step. ``measure()`` returns IK(q) plus Gaussian noise, quantised to whole
encoder counts (what the drives report), so every reading is ``counts * encoder_resolution``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hexapod.models import Machine, Model
from hexapod.models.codegen import FastFunction
from hexapod.models.dynamics import centre_of_mass
from hexapod.models.exceptions import HexapodError, InputError
from hexapod.models.kinematics import angular_velocity_map

from ..settings import PlantSettings
from .servo import finite_vector

__all__ = ["Plant", "PlantError", "PlantStatus", "disturbance_wrench_function"]

#: optimisation flags of the generated plant step: -O1 and -O2 compile it equally fast and run it
#: equally fast; -O0 runs the right-hand side several times slower
PLANT_FLAGS = ("-O2", "-fPIC", "-shared")

Disturbance = Callable[[float], tuple[np.ndarray, np.ndarray]]
"""t -> (force (3,), moment (3,)): external wrench on the platform, base frame, N and N*m."""


class PlantError(HexapodError, RuntimeError):
    """The simulated machine left the region where its model is defined (a leg lost its reach)."""


def disturbance_wrench_function(machine: Machine) -> ca.Function:
    """g(q, w) = J_c(q)^T F + [0; W(angles)^T M], w = (F, M): generalized force of a wrench.

    F acts at the platform's centre of mass, F and M in the base frame; g is in pose
    coordinates (N for x, y, z; N*m for roll, pitch, yaw).
    """
    q, w = ca.SX.sym("q", 6), ca.SX.sym("wrench", 6)
    J_c = ca.jacobian(centre_of_mass(q, machine.geometry), q)
    W = angular_velocity_map(q[3:6])
    g = ca.mtimes(J_c.T, w[0:3]) + ca.vertcat(ca.SX.zeros(3), ca.mtimes(W.T, w[3:6]))
    return ca.Function("disturbance_wrench", [q, w], [g], ["q", "wrench"], ["g"])


def _mismatched(machine: Machine, settings: PlantSettings) -> Machine:
    if settings.mass_scale == 1.0 and settings.inertia_scale == 1.0:
        return machine
    mass = dataclasses.replace(
        machine.mass,
        m=machine.mass.m * settings.mass_scale,
        J=tuple(J * settings.inertia_scale for J in machine.mass.J),
    )
    return dataclasses.replace(machine, mass=mass, name=f"{machine.name} (plant mismatch)")


def _plant_step_function(model: Model, machine: Machine) -> ca.Function:
    """(x, Q, wrench, h) -> (x_next, theta_next, check): one RK4 step, one CasADi function.

    The right-hand side is an SX function (common subexpressions eliminated), called four times
    from an MX graph, so the generated C holds it once.
    """
    q, dq, Q, w = (ca.SX.sym(n, 6) for n in ("q", "dq", "Q", "wrench"))
    g = disturbance_wrench_function(machine)(q, w)
    ddq = model.sym.forward_dynamics(q, dq, Q) + ca.solve(model.sym.mass_matrix_pose(q), g)
    rhs = ca.Function("plant_rhs", [q, dq, Q, w], [ddq], {"cse": True})
    x, Qm, wm, h = ca.MX.sym("x", 12), ca.MX.sym("Q", 6), ca.MX.sym("wrench", 6), ca.MX.sym("h")

    def f(s: ca.MX) -> ca.MX:
        return ca.vertcat(s[6:12], rhs(s[0:6], s[6:12], Qm, wm))

    k1 = f(x)
    k2 = f(x + (h / 2) * k1)
    k3 = f(x + (h / 2) * k2)
    k4 = f(x + h * k3)
    x_next = x + (h / 6) * (k1 + 2 * k2 + 2 * k3 + k4)
    theta = model.sym.ik(x_next[0:6])[0]
    check = ca.sum1(x_next) + ca.sum1(theta)  # NaN or inf when anything is
    return ca.Function(
        "plant_rk4_step", [x, Qm, wm, h], [x_next, theta, check], ["x", "Q", "wrench", "h"], ["x_next", "theta", "check"]
    )


@dataclass(frozen=True, eq=False)
class PlantStatus:
    """Outcome of one :meth:`Plant.step`."""

    t: float
    """Plant time after the step, s."""
    Q_applied: np.ndarray
    """Forces the drives applied (the command, saturated), N; the ripple is not included."""
    saturated: np.ndarray
    """(6,) bool: actuator i was asked for more than limits.force."""

    @property
    def any_saturated(self) -> bool:
        return bool(self.saturated.any())


class Plant:
    """The simulated 6-PUS machine (state (q, dq), time t); one :meth:`step` per drive cycle."""

    def __init__(
        self,
        machine: Machine,
        settings: PlantSettings | None = None,
        *,
        rng: np.random.Generator | None = None,
        disturbance: Disturbance | None = None,
        q0: np.ndarray | None = None,
        dq0: np.ndarray | None = None,
        backend: str = "auto",
    ):
        self.settings = PlantSettings() if settings is None else settings
        s = self.settings
        if (s.encoder_noise > 0 or s.force_noise > 0) and rng is None:
            key = "encoder_noise" if s.encoder_noise > 0 else "force_noise"
            raise InputError(
                f"plant.{key} = {getattr(s, key):g}: a noisy plant needs a seeded generator, "
                "pass rng=np.random.default_rng(seed)"
            )
        self.machine = _mismatched(machine, s)
        """The machine the plant simulates (the nominal one unless a mismatch is set)."""
        self.model = Model(self.machine, backend=backend)
        """The plant's own model (mismatched when the settings say so)."""
        self.rng = rng
        self.disturbance = disturbance
        """t -> (F, M), or None: the settings' step wrench (if any)."""
        self.h_max = machine.drive_cycle if s.integration_step is None else s.integration_step
        self.force_limit = float(machine.limits.force)
        self.saturation_steps = 0
        """Number of steps in which at least one drive saturated."""
        self._step_fn = FastFunction.cached("plant_rk4_step", lambda: _plant_step_function(self.model, self.machine),
                                            (self.model.machine, self.machine), PLANT_FLAGS, backend)
        self._x_in, self._Q_in, self._w_in, self._h_in = self._step_fn.inputs
        self._x_out, self._theta_out, self._check_out = self._step_fn.outputs
        self._has_wrench = disturbance is not None or self.settings.has_disturbance
        self._x = np.zeros(12)
        self._theta = np.zeros(6)
        self._wrench = np.zeros(6)
        self.t = 0.0
        """Plant time, s."""
        self.reset(machine.home if q0 is None else q0, dq0)

    # -- state -------------------------------------------------------------------------------
    @property
    def q(self) -> np.ndarray:
        """Platform pose (x, y, z, roll, pitch, yaw), SI (a copy)."""
        return self._x[0:6].copy()

    @property
    def dq(self) -> np.ndarray:
        """Pose rates, SI (a copy)."""
        return self._x[6:12].copy()

    @property
    def x(self) -> np.ndarray:
        """State (q, dq) (a copy)."""
        return self._x.copy()

    @property
    def theta(self) -> np.ndarray:
        """True actuator positions IK(q), m (a copy)."""
        return self._theta.copy()

    def reset(self, q: np.ndarray, dq: np.ndarray | None = None, t: float = 0.0) -> None:
        """Put the machine at pose q with rates dq (default at rest) at time t."""
        q = finite_vector("q", q).copy()
        dq = np.zeros(6) if dq is None else finite_vector("dq", dq).copy()
        # a step of length 0 evaluates IK(q) with the compiled step: no other function to build
        self._x_in[0:6], self._x_in[6:12], self._Q_in[:], self._w_in[:], self._h_in[0] = q, dq, 0.0, 0.0, 0.0
        self._step_fn()
        if not np.all(np.isfinite(self._theta_out)):
            leg = int(np.argmax(~np.isfinite(self._theta_out)))
            raise InputError(f"q = {q.tolist()}: leg {leg + 1} cannot reach this pose")
        self._x[0:6], self._x[6:12], self._theta[:] = q, dq, self._theta_out
        self.t = float(t)

    # -- the step ----------------------------------------------------------------------------
    def wrench(self, t: float) -> np.ndarray:
        """External wrench (F, M) on the platform at time t, (6,)."""
        if self.disturbance is not None:
            F, M = self.disturbance(t)
            self._wrench[0:3], self._wrench[3:6] = F, M
        elif self.settings.has_disturbance:
            F, M = self.settings.disturbance_at(t)
            self._wrench[0:3], self._wrench[3:6] = F, M
        else:
            self._wrench[:] = 0.0
        return self._wrench

    def step(self, Q: np.ndarray, dt: float | None = None) -> PlantStatus:
        """Apply actuator forces Q (N) for dt (default: the drive cycle); advance the state.

        Q is saturated at +-limits.force (reported in the status). The forces and the external
        wrench are held over each RK4 step; a dt longer than the integration step is split into
        equal RK4 steps. Raises :class:`InputError` for a non-finite Q or dt <= 0, and
        :class:`PlantError` when the step leaves the model's domain (the state is then kept).
        """
        Q = np.asarray(Q, dtype=float)
        if Q.shape != (6,):
            raise InputError(f"Q: expected 6 actuator forces (N), got shape {Q.shape}")
        values = Q.tolist()  # six floats: plain Python is faster than numpy at this size
        if not all(map(math.isfinite, values)):
            i = next(k for k, v in enumerate(values) if not math.isfinite(v))
            raise InputError(f"Q[{i}] = {values[i]}: actuator force not finite")
        if dt is None:
            dt = self.machine.drive_cycle
        elif not (dt > 0 and math.isfinite(dt)):
            raise InputError(f"dt = {dt!r}: expected a time step > 0 s")
        lim = self.force_limit
        saturated = np.array([v > lim or v < -lim for v in values])
        if saturated.any():
            self.saturation_steps += 1
            values = [min(max(v, -lim), lim) for v in values]
        Q_sat = np.array(values)
        n = 1 if dt <= self.h_max * (1 + 1e-9) else math.ceil(dt / self.h_max - 1e-9)
        h = dt / n
        self._h_in[0] = h
        noise = self.settings.force_noise
        for _ in range(n):
            self._x_in[:] = self._x
            self._Q_in[:] = Q_sat
            if noise > 0:
                self._Q_in += self.rng.normal(0.0, noise, 6)
            if self._has_wrench:
                self._w_in[:] = self.wrench(self.t)
            self._step_fn()
            if not math.isfinite(self._check_out[0]):
                raise PlantError(self._blow_up_message())
            self._x[:] = self._x_out
            self._theta[:] = self._theta_out
            self.t += h
        return PlantStatus(t=self.t, Q_applied=Q_sat, saturated=saturated)

    def _blow_up_message(self) -> str:
        q = self._x[0:6]
        margin = self.model.num.ik(q)["reach_margin"]
        leg = int(np.argmin(margin))
        return (
            f"plant at t = {self.t:.6f} s: the step from q = {np.round(q, 6).tolist()} left the "
            f"model's domain (leg {leg + 1}: reach margin l^2 - g^2 = {margin[leg]:.3g} m^2 before "
            "the step; the machine would have crashed)"
        )

    # -- the encoders ------------------------------------------------------------------------
    def measure(self) -> np.ndarray:
        """Encoder reading of the six drives at the current state, m: IK(q) + noise, in counts."""
        s = self.settings
        theta = self._theta.copy()
        if s.encoder_noise > 0:
            theta += self.rng.normal(0.0, s.encoder_noise, 6)
        if s.encoder_resolution > 0:
            theta = np.round(theta / s.encoder_resolution) * s.encoder_resolution
        return theta

    def counts(self, theta: np.ndarray) -> np.ndarray:
        """Whole encoder counts of a reading (int64)."""
        if self.settings.encoder_resolution <= 0:
            raise InputError("plant.encoder_resolution = 0: readings are not quantised, there are no counts")
        return np.rint(np.asarray(theta) / self.settings.encoder_resolution).astype(np.int64)
