"""A minimal controller with the interface the HIL loop needs: estimator, ruckig, gravity
feed-forward, no NMPC.

>>> loop = PoseLoop(model, theta0, moves=[(0.0, home), (0.2, pose_a)])
>>> cmd = loop.step(t, theta_or_None, Q_applied)

It exists to test the HIL machinery independently of the NMPC (the tests and the fault matrix)
and to measure the HIL's own cost per cycle (``benchmarks/bench_hil.py``). At each move time the
target becomes the IK of that pose; :class:`~hexapod.controller.SetpointGenerator` (ruckig
online) takes the setpoints there under the velocity, acceleration and jerk limits, inside the
stroke; the force feed-forward is the gravity compensation at the estimated pose; the
:class:`~hexapod.controller.Estimator` fuses the readings (``None`` = a bridged cycle: the
estimator only predicts). Its log rows have the columns of
:data:`hexapod.controller.loop.LOG_COLUMNS`, with the current move's pose as the reference.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from hexapod.controller import Estimator, EstimatorSettings, SetpointGenerator
from hexapod.controller.loop import LOG_COLUMNS, Command, estimate
from hexapod.controller.mpc import MPCStatus
from hexapod.models import Model
from hexapod.models.codegen import FastFunction
from hexapod.models.exceptions import InputError

__all__ = ["PoseLoop"]


def _helpers(model: Model) -> ca.Function:
    q, th = ca.SX.sym("q", 6), ca.SX.sym("theta", 6)
    _, _, det, alpha, _ = model.sym.analysis(q)
    g = model.sym.gravity_compensation(q)
    return ca.Function("hil_pose_loop", [q, th], [g, det, ca.mmax(alpha)], ["q", "theta"], ["Q", "det_E", "alpha_max"])


class PoseLoop:
    """Point-to-point moves through the estimator and ruckig (see the module docstring)."""

    columns = LOG_COLUMNS

    def __init__(self, model: Model, theta0: np.ndarray, moves: Sequence[tuple[float, np.ndarray]],
                 estimator: EstimatorSettings | None = None, backend: str = "auto"):
        if not moves:
            raise InputError("moves: expected at least one (time, pose)")
        self.model = model
        self.machine = model.machine
        self.cycle = float(self.machine.drive_cycle)
        self.moves = sorted(((float(t), np.asarray(q, dtype=float)) for t, q in moves), key=lambda m: m[0])
        self.estimator = Estimator(model, estimator, theta0=theta0, backend=backend)
        self.setpoints = SetpointGenerator(self.machine.limits, self.cycle, theta0)
        self._fn = FastFunction(_helpers(model), backend=backend)
        self._next = 0
        self._ref = self.moves[0][1]
        self.stopping = False
        self.stop_reason: str | None = None
        self.stop_time: float | None = None
        self.bridged = 0

    def stop(self, t: float, reason: str) -> None:
        if not self.stopping:
            self.stopping, self.stop_reason, self.stop_time = True, reason, float(t)
            self.setpoints.stop()

    @property
    def estimator_rejections(self) -> int:
        return int(self.estimator.rejections)

    def figures(self) -> dict[str, Any]:
        return {"estimator_rejections": self.estimator_rejections, "bridged_cycles": int(self.bridged)}

    def step(self, t: float, theta_measured: np.ndarray | None, Q_applied: np.ndarray) -> Command:
        if estimate(self.estimator, theta_measured, Q_applied):
            self.bridged += 1
        while not self.stopping and self._next < len(self.moves) and self.moves[self._next][0] <= t + 1e-12:
            q = self.moves[self._next][1]
            theta_t = self.model.num.ik(q)["theta"]
            self.setpoints.set_target(theta_t)
            self._ref = q
            self._next += 1
        fn = self._fn
        fn.inputs[0][:] = self.estimator.q
        fn()
        sp = self.setpoints.step()
        return Command(sp.theta, sp.dtheta, fn.outputs[0].copy(), self.stopping, None)

    def log_row(self, t: float, plant_q: np.ndarray | None, theta: np.ndarray, Q: np.ndarray, cmd: Command) -> list[float]:
        q_true = self.estimator.q if plant_q is None else plant_q
        fn = self._fn
        fn.inputs[0][:] = q_true
        fn()
        det, amax = float(fn.outputs[1][0]), float(fn.outputs[2][0])
        plant = [math.nan] * 6 if plant_q is None else list(plant_q)
        status = int(MPCStatus.STOPPED if self.stopping else MPCStatus.SOLVED)
        return [t] + list(self._ref) + plant + list(self.estimator.q) + list(theta) + list(Q) + [det, amax, status, math.nan, 0.0]
