"""Singularity-aware, minimum-time, jerk-limited platform trajectories (CasADi + IPOPT).

The platform moves through the waypoints q_0, q_1, ..., q_{K-1}, at rest (q̇ = q̈ = 0) at
every one of them. Each segment k (q_k -> q_{k+1}) is one optimal control problem, solved in
sequence:

    minimise     T  (+ a tiny regularisation of the jerk)
    over         T in [T_MIN, T_MAX],  x_j = (q_j, q̇_j, q̈_j) at the nodes j = 0..N,
                 piecewise-constant jerk u_j = q⃛ on the N intervals of length h = T / N
    subject to   x_{j+1} = exact triple integration of u_j over h
                 q_0 = q_k, q_N = q_{k+1}, q̇ = q̈ = 0 at both ends
                 at every node (tightened, see below):
                   reach margin l² - g_i² > 0, stroke_min <= θ_i <= stroke_max,
                   σ·det(E) >= ε*, |V_Ai|² cos²(α_KP) - 1 <= 0 (α_i <= α_KP),
                   e_zi >= e_z_min, |θ̇_i| <= velocity, |θ̈_i| <= acceleration,
                 and at both ends of every interval |θ⃛_i| <= jerk (the jerk of q jumps at
                 the nodes, so each interval is checked with its own u_j).

θ̇, θ̈, θ⃛ are the time derivatives of θ(q(t)) along the trajectory, built symbolically by
chained directional derivatives (``casadi.jtimes``) of the model's IK:

    θ̇ = J_θ(q) q̇,   θ̈ = d/dt θ̇ (in the direction (q̇, q̈)),   θ⃛ = d/dt θ̈ (direction (q̇, q̈, q⃛)).

σ·det(E) >= ε* is a hard constraint at every node, which also keeps the solver away from
det(E) = 0, where the smooth pressure-angle form divides by zero. Because the constraints hold
at the nodes only, the limits are tightened by :data:`MARGINS` so that the densely sampled
trajectory also satisfies them; a geometric bound is relaxed back towards the true limit only
as far as a waypoint itself needs (a waypoint that lies inside the margin stays reachable).
Callers still validate every sample.

The initial guess is the straight line between the waypoints with the minimum-jerk timing law
s(τ) = 10τ³ - 15τ⁴ + 6τ⁵ and a duration from the actuator limits along that line.

Sampling: each segment's optimal duration is rounded *up* to a whole number of sample periods
and the segment is time-scaled onto it (slower by less than one sample period; the path is the
same, so the geometric limits are unchanged and the actuator rates only decrease). Every
waypoint therefore falls on a sample, the spacing is exactly 1/sample_rate everywhere, and the
last sample lands on the total duration. Before sampling, the jerk sequence is corrected by a
minimum-norm least-squares step so that the exact integration from the first waypoint ends
exactly at the next waypoint at rest (IPOPT only satisfies the equality constraints to its
tolerance); the sampled q, q̇, q̈ are then exactly consistent, piecewise-cubic in q.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hexapod.models import Model
from hexapod.models.exceptions import InputError

T_MIN = 0.05
"""Shortest segment duration the solver may choose, s."""
T_MAX = 60.0
"""Longest segment duration the solver may choose, s."""

MARGINS = {
    "actuator": 0.03,
    "eps_star": 0.03,
    "alpha_kp_deg": 0.5,
    "e_z": 0.01,
    "stroke": 0.001,
    "reach": 1e-6,
}
"""How much the node constraints are tightened.

``actuator``: relative, on the velocity, acceleration and jerk limits; ``eps_star``: relative,
on ε*; ``alpha_kp_deg``: degrees below α_KP; ``e_z``: added to e_z_min; ``stroke``: metres
inside each end of the stroke; ``reach``: lower bound on the reach margin l² - g², m².
"""

JERK_REGULARISATION = 1e-4
"""Weight of the mean squared normalised jerk in the objective, relative to T."""

IPOPT_OPTIONS = {
    "print_level": 0,
    "max_iter": 500,
    "tol": 1e-8,
    "acceptable_tol": 1e-5,
    "mu_strategy": "adaptive",
}
"""IPOPT options (``print_time`` is off and ``expand`` on in the nlpsol options)."""

U_BOUND = 50.0
"""Bound on |q⃛| as a multiple of the actuator jerk limit (never active at a solution)."""

SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class OptimalResult:
    """A sampled optimal trajectory (SI units, pose q = (x, y, z, roll, pitch, yaw))."""

    t: np.ndarray
    """(N,) sample times from 0, spacing 1/sample_rate; the last sample is the total duration."""
    q: np.ndarray
    """(N, 6) platform pose."""
    dq: np.ndarray
    """(N, 6) pose rates."""
    ddq: np.ndarray
    """(N, 6) second derivatives."""
    dddq: np.ndarray
    """(N, 6) jerk (piecewise constant; at a node the jerk of the interval that starts there)."""
    segment: np.ndarray
    """(N,) int: index of the waypoint segment (0 = first to second waypoint)."""
    durations: tuple[float, ...]
    """Per segment, s: the optimal duration rounded up to whole sample periods."""
    success: bool
    """IPOPT reported Solve_Succeeded or Solved_To_Acceptable_Level for every segment."""
    message: str
    """IPOPT's return status of each segment, with its optimal duration."""
    iterations: int
    """IPOPT iterations, summed over the segments."""


# -- symbolic pieces ---------------------------------------------------------------------------------
def _theta_derivatives(model: Model) -> ca.Function:
    """(q, dq, ddq, dddq) -> (θ̇, θ̈, θ⃛) along q(t), by chained directional derivatives."""
    q, dq, ddq, dddq = (ca.SX.sym(n, 6) for n in ("q", "dq", "ddq", "dddq"))
    theta = model.sym.ik(q)[0]
    d1 = ca.jtimes(theta, q, dq)
    x2, v2 = ca.vertcat(q, dq), ca.vertcat(dq, ddq)
    d2 = ca.jtimes(d1, x2, v2)
    x3, v3 = ca.vertcat(q, dq, ddq), ca.vertcat(dq, ddq, dddq)
    d3 = ca.jtimes(d2, x3, v3)
    return ca.Function(
        "theta_derivatives", [q, dq, ddq, dddq], [d1, d2, d3], ["q", "dq", "ddq", "dddq"], ["dtheta", "ddtheta", "dddtheta"]
    )


def _geometry_function(model: Model) -> ca.Function:
    """q -> (reach_margin, theta, sigma*det_E, alpha_excess, e_z), the pose constraints."""
    q = ca.SX.sym("q", 6)
    theta, reach = model.sym.ik(q)
    _, det, e_z = model.sym.wrench(q)
    _, excess = model.sym.pressure(q)
    return ca.Function(
        "pose_constraints",
        [q],
        [reach, theta, model.sigma * det, excess, e_z],
        ["q"],
        ["reach_margin", "theta", "sigma_det_E", "alpha_excess", "e_z"],
    )


def _step(h, q, dq, ddq, u):
    """Exact integration of the triple integrator over h with constant jerk u."""
    return (
        q + h * dq + h**2 / 2 * ddq + h**3 / 6 * u,
        dq + h * ddq + h**2 / 2 * u,
        ddq + h * u,
    )


# -- argument checks --------------------------------------------------------------------------------
def _check_arguments(waypoints, sample_rate, intervals) -> tuple[np.ndarray, float, int]:
    try:
        w = np.asarray(waypoints, dtype=float)
    except (TypeError, ValueError) as err:
        raise InputError(f"waypoints: not numeric ({err})") from err
    if w.ndim != 2 or w.shape[1] != 6 or w.shape[0] < 2:
        raise InputError(f"waypoints: expected shape (K >= 2, 6) of poses (x, y, z, roll, pitch, yaw), got {w.shape}")
    if not np.all(np.isfinite(w)):
        k, j = (int(i) for i in np.argwhere(~np.isfinite(w))[0])
        raise InputError(f"waypoints[{k}][{j}] = {w[k, j]}: not finite")
    if isinstance(sample_rate, bool) or not isinstance(sample_rate, (int, float, np.integer, np.floating)):
        raise InputError(f"sample_rate = {sample_rate!r}: expected a positive number (Hz)")
    sample_rate = float(sample_rate)
    if not math.isfinite(sample_rate) or sample_rate <= 0:
        raise InputError(f"sample_rate = {sample_rate!r}: expected a finite value > 0 (Hz)")
    if isinstance(intervals, bool) or not isinstance(intervals, (int, np.integer)) or intervals < 2:
        raise InputError(f"intervals = {intervals!r}: expected an integer >= 2")
    for k in range(w.shape[0] - 1):
        if np.array_equal(w[k], w[k + 1]):
            raise InputError(f"waypoints[{k}] and waypoints[{k + 1}] are the same pose: nothing to plan")
    return w, sample_rate, int(intervals)


def _check_waypoints_feasible(model: Model, w: np.ndarray) -> None:
    """Raise InputError naming the first waypoint, quantity, leg, value and limit that is broken."""
    lim = model.machine.limits
    res = model.num.analysis(w)
    for k in range(w.shape[0]):
        reach = res["reach_margin"][k]
        if np.any(reach <= 0):
            i = int(np.argmin(reach))
            raise InputError(f"waypoints[{k}]: leg {i + 1} cannot reach (l² - g² = {reach[i]:.4g} m² <= 0)")
        th = res["theta"][k]
        for i in range(6):
            if th[i] < lim.stroke_min or th[i] > lim.stroke_max:
                raise InputError(
                    f"waypoints[{k}]: theta[{i + 1}] = {th[i]:.6g} m outside the stroke "
                    f"[{lim.stroke_min:g}, {lim.stroke_max:g}] m"
                )
        sdet = model.sigma * float(res["det_E"][k])
        if sdet < lim.eps_star:
            raise InputError(f"waypoints[{k}]: sigma*det(E) = {sdet:.4g} m³ < eps_star = {lim.eps_star:g} m³")
        al = res["alpha"][k]
        if np.any(al > lim.alpha_kp):
            i = int(np.argmax(al))
            raise InputError(
                f"waypoints[{k}]: alpha[{i + 1}] = {np.degrees(al[i]):.3f} deg > alpha_KP = "
                f"{np.degrees(lim.alpha_kp):.3f} deg"
            )
        ez = res["e_z"][k]
        if np.any(ez < lim.e_z_min):
            i = int(np.argmin(ez))
            raise InputError(f"waypoints[{k}]: e_z[{i + 1}] = {ez[i]:.4g} < e_z_min = {lim.e_z_min:g}")


# -- the segment problem ------------------------------------------------------------------------------
class _SegmentProblem:
    """The OCP of one segment with N intervals, built once and solved for every segment."""

    NODE_GROUPS = (
        ("reach", 6), ("theta", 6), ("sigma_det_E", 1), ("alpha_excess", 6), ("e_z", 6),
        ("dtheta", 6), ("ddtheta", 6),
    )

    def __init__(self, model: Model, intervals: int, lifted: bool = True):
        self.model = model
        self.N = N = intervals
        self.lifted = lifted
        lim = model.machine.limits
        self.scale = np.array([lim.velocity, lim.acceleration, lim.jerk])  # normalise dq, ddq, u
        sv, sa, sj = (float(s) for s in self.scale)
        geo = _geometry_function(model)
        der = _theta_derivatives(model)
        self.geo_num = geo
        self.der_num = der
        c2 = math.cos(lim.alpha_kp) ** 2

        # one node: pose constraints, actuator rates and the pieces of the actuator jerk
        q, v, a, u = (ca.SX.sym(n, 6) for n in ("q", "v", "a", "u"))
        W = ca.SX.sym("W", 6, 6)
        theta, reach = model.sym.ik(q)
        E, det, e_z = model.sym.wrench(q)
        if lifted:
            # W = E^-1 as variables with E W = I: V_Ai = W_v,i + W_w,i x A_i, no adjugate
            P_A = model.sym.platform_points(q)
            excess = ca.vertcat(*[
                c2 * ca.sumsqr(W[0:3, i] + ca.cross(W[3:6, i], P_A[i, :].T)) - 1 for i in range(6)
            ])
            lift = ca.vec(ca.mtimes(E, W) - ca.DM.eye(6))
        else:
            excess = model.sym.pressure(q)[1]
            lift = ca.SX(0, 1)
        d1, d2, r3 = der(q, sv * v, sa * a, ca.SX.zeros(6))
        J = model.sym.jacobian_theta(q)
        node = ca.Function(
            "node", [q, v, a, W],
            [ca.vertcat(reach, theta, model.sigma * det, excess, e_z, d1 / sv, d2 / sa), lift, J, r3 / sj],
        )
        self.node_fn = node

        Tv = ca.SX.sym("T")
        Q = ca.SX.sym("Q", 6, N + 1)
        V = ca.SX.sym("V", 6, N + 1)  # dq / velocity
        A = ca.SX.sym("A", 6, N + 1)  # ddq / acceleration
        U = ca.SX.sym("U", 6, N)  # u / jerk
        Wl = [ca.SX.sym(f"W{j}", 6, 6) for j in range(N - 1)] if lifted else []
        P = ca.SX.sym("P", 2)  # T_ref, jerk regularisation weight
        h = Tv / N

        g, self._groups = [], []

        def add(name, expr):
            expr = ca.vec(expr)
            self._groups.append((name, expr.numel()))
            g.append(expr)

        W0 = ca.SX.zeros(6, 6)
        for j in range(N + 1):
            if j < N:  # dynamics: exact integration, in normalised units
                qn, dqn, ddqn = _step(h, Q[:, j], sv * V[:, j], sa * A[:, j], sj * U[:, j])
                add("dyn_q", Q[:, j + 1] - qn)
                add("dyn_v", V[:, j + 1] - dqn / sv)
                add("dyn_a", A[:, j + 1] - ddqn / sa)
            interior = 0 < j < N
            cons, lift_j, Jj, rj = node(Q[:, j], V[:, j], A[:, j], Wl[j - 1] if (interior and lifted) else W0)
            if interior:  # the end nodes are fixed poses at rest
                add("node", cons)
                if lifted:
                    add("lift", lift_j)
            # actuator jerk, linear in the pose jerk: J(q) u + r(q, dq, ddq), on both sides of the node
            if j > 0:
                add("dddtheta", ca.mtimes(Jj, U[:, j - 1]) + rj)
            if j < N:
                add("dddtheta", ca.mtimes(Jj, U[:, j]) + rj)

        x = ca.vertcat(Tv, ca.vec(Q), ca.vec(V), ca.vec(A), ca.vec(U), *[ca.vec(w) for w in Wl])
        T_ref, weight = P[0], P[1]
        f = Tv / T_ref + weight * ca.sumsqr(U) / (6 * N)
        nlp = {"x": x, "f": f, "g": ca.vertcat(*g), "p": P}
        opts = {"ipopt": dict(IPOPT_OPTIONS), "print_time": False, "expand": True}
        self.solver = ca.nlpsol("hexapod_optimal_segment", "ipopt", nlp, opts)
        self.nx = x.numel()
        self.ng = sum(n for _, n in self._groups)
        self._offsets = {"U": 1 + 18 * (N + 1), "W": 1 + 18 * (N + 1) + 6 * N}

    # -- bounds --------------------------------------------------------------------------------
    def _bounds(self, qa: np.ndarray, qb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        lim = self.model.machine.limits
        N = self.N
        # the waypoints' own values: a tightened bound is relaxed as far as a waypoint needs
        ends = [self.geo_num(qa), self.geo_num(qb)]
        end = {
            name: [np.asarray(e[k]).ravel() for e in ends]
            for k, name in enumerate(("reach", "theta", "sigma_det_E", "alpha_excess", "e_z"))
        }
        cos2 = math.cos(lim.alpha_kp) ** 2
        alpha_tight = max(lim.alpha_kp - math.radians(MARGINS["alpha_kp_deg"]), 0.0)
        excess_tight = cos2 / math.cos(alpha_tight) ** 2 - 1.0  # alpha <= alpha_tight  <=>  excess <= this
        stroke_lo = lim.stroke_min + MARGINS["stroke"]
        stroke_hi = lim.stroke_max - MARGINS["stroke"]
        theta_lo = np.minimum(stroke_lo, np.maximum(np.minimum(*end["theta"]), lim.stroke_min))
        theta_hi = np.maximum(stroke_hi, np.minimum(np.maximum(*end["theta"]), lim.stroke_max))
        sdet_lo = min(lim.eps_star * (1 + MARGINS["eps_star"]), max(min(float(v[0]) for v in end["sigma_det_E"]), lim.eps_star))
        excess_hi = np.maximum(excess_tight, np.minimum(np.maximum(*end["alpha_excess"]), 0.0))
        ez_lo = np.minimum(lim.e_z_min + MARGINS["e_z"], np.maximum(np.minimum(*end["e_z"]), lim.e_z_min))
        rate = 1.0 - MARGINS["actuator"]
        inf = np.inf
        per = {
            "dyn_q": (np.zeros(6), np.zeros(6)),
            "dyn_v": (np.zeros(6), np.zeros(6)),
            "dyn_a": (np.zeros(6), np.zeros(6)),
            "reach": (np.full(6, MARGINS["reach"]), np.full(6, inf)),
            "theta": (theta_lo, theta_hi),
            "sigma_det_E": (np.array([sdet_lo]), np.array([inf])),
            "alpha_excess": (np.full(6, -inf), excess_hi),
            "e_z": (ez_lo, np.full(6, inf)),
            "dtheta": (np.full(6, -rate), np.full(6, rate)),
            "ddtheta": (np.full(6, -rate), np.full(6, rate)),
            "dddtheta": (np.full(6, -rate), np.full(6, rate)),
        }
        per["lift"] = (np.zeros(36), np.zeros(36))
        per["node"] = (
            np.concatenate([per[name][0] for name, _ in self.NODE_GROUPS]),
            np.concatenate([per[name][1] for name, _ in self.NODE_GROUPS]),
        )
        lbg = np.concatenate([per[name][0] for name, _ in self._groups])
        ubg = np.concatenate([per[name][1] for name, _ in self._groups])

        lbq = np.full((6, N + 1), -inf)
        ubq = np.full((6, N + 1), inf)
        lbq[:, 0] = ubq[:, 0] = qa
        lbq[:, N] = ubq[:, N] = qb
        lbva = np.full((6, N + 1), -inf)
        ubva = np.full((6, N + 1), inf)
        lbva[:, [0, N]] = ubva[:, [0, N]] = 0.0
        # |q⃛| <= U_BOUND * jerk limit: far from active, keeps the jerk bounded in the first iterations
        ub_u = np.full(6 * N, U_BOUND)
        n_w = self.nx - self._offsets["W"]
        lbx = np.concatenate([[T_MIN], lbq.ravel("F"), lbva.ravel("F"), lbva.ravel("F"), -ub_u, np.full(n_w, -inf)])
        ubx = np.concatenate([[T_MAX], ubq.ravel("F"), ubva.ravel("F"), ubva.ravel("F"), ub_u, np.full(n_w, inf)])
        return lbx, ubx, lbg, ubg

    # -- initial guess -------------------------------------------------------------------------
    def _guess(self, qa: np.ndarray, qb: np.ndarray) -> tuple[np.ndarray, float]:
        """Straight line with the minimum-jerk timing law; duration from the limits along it."""
        N = self.N
        lim = self.model.machine.limits
        dq = qb - qa
        # worst actuator speed per unit path parameter along the line, and the curvature term
        s = np.linspace(0.0, 1.0, 41)
        d1 = np.zeros((s.size, 6))
        d2 = np.zeros((s.size, 6))
        for k, sk in enumerate(s):
            qk = qa + sk * dq
            a1, a2, _ = self.der_num(qk, dq, np.zeros(6), np.zeros(6))
            d1[k] = np.abs(np.asarray(a1).ravel())
            d2[k] = np.abs(np.asarray(a2).ravel())
        D1 = float(np.nanmax(d1)) if np.all(np.isfinite(d1)) else float(np.linalg.norm(dq))
        D2 = float(np.nanmax(d2)) if np.all(np.isfinite(d2)) else 0.0
        # minimum-jerk law: max s' = 1.875/T, max s'' = 5.7735/T², max s''' = 60/T³
        T = max(
            1.875 * D1 / lim.velocity,
            math.sqrt((5.7735 * D1 + 1.875**2 * D2) / lim.acceleration),
            (60.0 * D1 / lim.jerk) ** (1 / 3),
            T_MIN,
        )
        T = min(1.2 * T, T_MAX)
        tau = np.linspace(0.0, 1.0, N + 1)
        sig = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T
        dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / T**2
        tm = 0.5 * (tau[:-1] + tau[1:])
        ddds = (60 - 360 * tm + 360 * tm**2) / T**3
        sv, sa, sj = self.scale
        Q = qa[:, None] + dq[:, None] * sig[None, :]
        V = dq[:, None] * ds[None, :] / sv
        A = dq[:, None] * dds[None, :] / sa
        U = dq[:, None] * ddds[None, :] / sj
        parts = [[T], Q.ravel("F"), V.ravel("F"), A.ravel("F"), U.ravel("F")]
        if self.lifted:
            E = self.model.num.wrench(np.ascontiguousarray(Q[:, 1:N].T))["E"]
            parts += [np.linalg.pinv(Ej).ravel("F") for Ej in E]
        return np.concatenate(parts), T

    def solve(self, qa: np.ndarray, qb: np.ndarray) -> tuple[float, np.ndarray, str, int, bool]:
        """(T, jerk (N, 6) in SI, status, iterations, success) of the segment qa -> qb."""
        lbx, ubx, lbg, ubg = self._bounds(qa, qb)
        x0, T_ref = self._guess(qa, qb)
        p = np.array([T_ref, JERK_REGULARISATION])
        sol = self.solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=p)
        stats = self.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", 0))
        x = np.asarray(sol["x"]).ravel()
        T = float(x[0])
        N = self.N
        off = self._offsets["U"]
        U = x[off : off + 6 * N].reshape(N, 6) * self.scale[2]
        ok = status in SUCCESS_STATUSES and bool(np.all(np.isfinite(x)))
        return T, U, status, iters, ok


# -- sampling -------------------------------------------------------------------------------------
def _integrate(qa: np.ndarray, U: np.ndarray, h: float) -> np.ndarray:
    """Node states (N+1, 3, 6) of the triple integrator from rest at qa with jerks U (N, 6)."""
    N = U.shape[0]
    X = np.zeros((N + 1, 3, 6))
    X[0, 0] = qa
    for j in range(N):
        X[j + 1] = _step(h, X[j, 0], X[j, 1], X[j, 2], U[j])
    return X


def _close_segment(qa: np.ndarray, qb: np.ndarray, U: np.ndarray, h: float) -> np.ndarray:
    """Minimum-norm correction of the jerks so that the exact integration ends at rest at qb."""
    N = U.shape[0]
    # end state (q, dq, ddq) is linear in each coordinate's jerk sequence: Gamma (3, N)
    Gamma = np.zeros((3, N))
    for j in range(N):
        r = N - 1 - j  # whole intervals after interval j
        # state after interval j from zero with unit jerk, then r free intervals
        q1, v1, a1 = h**3 / 6, h**2 / 2, h
        tr = r * h
        Gamma[:, j] = (q1 + tr * v1 + tr**2 / 2 * a1, v1 + tr * a1, a1)
    X = _integrate(qa, U, h)
    resid = np.stack([qb - X[N, 0], -X[N, 1], -X[N, 2]])  # (3, 6)
    dU = np.linalg.lstsq(Gamma, resid, rcond=None)[0]  # (N, 6)
    return U + dU


def _sample_segment(qa: np.ndarray, U: np.ndarray, T: float, n_samples: int, sample_rate: float):
    """Samples j = 0..n_samples at t = j / sample_rate of the segment time-scaled onto n_samples periods."""
    N = U.shape[0]
    h = T / N
    X = _integrate(qa, U, h)
    T_s = n_samples / sample_rate
    c = T / T_s  # <= 1: time scaling
    t_opt = np.arange(n_samples + 1) / sample_rate * c
    j = np.minimum(np.floor(t_opt / h).astype(int), N - 1)
    s = (t_opt - j * h)[:, None]
    q0, v0, a0, u = X[j, 0], X[j, 1], X[j, 2], U[j]
    q = q0 + s * v0 + s**2 / 2 * a0 + s**3 / 6 * u
    dq = v0 + s * a0 + s**2 / 2 * u
    ddq = a0 + s * u
    q[-1] = X[N, 0]
    dq[-1] = X[N, 1]
    ddq[-1] = X[N, 2]
    return q, dq * c, ddq * c**2, u * c**3


def optimal_trajectory(model: Model, waypoints: np.ndarray, sample_rate: float, intervals: int = 40) -> OptimalResult:
    """Minimum-time, jerk-limited, singularity-aware trajectory through ``waypoints`` (K, 6), SI.

    Rest-to-rest at every waypoint. ``intervals`` is the number N of constant-jerk intervals per
    segment (the constraints are imposed at the N + 1 nodes; raise it for long or tight moves).
    Raises :class:`~hexapod.models.exceptions.InputError` (a ``ValueError``) for bad arguments,
    including a waypoint that itself breaks a limit; a solver failure is reported in the result
    (``success`` False, IPOPT's status in ``message``), never raised.
    """
    w, sample_rate, N = _check_arguments(waypoints, sample_rate, intervals)
    _check_waypoints_feasible(model, w)
    problem = _SegmentProblem(model, N)

    ts, qs, dqs, ddqs, dddqs, segs = [], [], [], [], [], []
    durations, messages = [], []
    iterations, success = 0, True
    t0 = 0
    for k in range(w.shape[0] - 1):
        qa, qb = w[k], w[k + 1]
        start = time.perf_counter()
        T, U, status, iters, ok = problem.solve(qa, qb)
        elapsed = time.perf_counter() - start
        iterations += iters
        success = success and ok
        if not (np.isfinite(T) and np.all(np.isfinite(U))):
            # nothing usable: fall back to the initial guess so that the arrays stay well defined
            x0, T = problem._guess(qa, qb)
            off = problem._offsets["U"]
            U = x0[off : off + 6 * N].reshape(N, 6) * problem.scale[2]
        T = float(np.clip(T, T_MIN, T_MAX))
        U = _close_segment(qa, qb, U, T / N)
        n = max(1, math.ceil(T * sample_rate - 1e-9))
        q, dq, ddq, dddq = _sample_segment(qa, U, T, n, sample_rate)
        first = 0 if k == 0 else 1  # the waypoint sample between two segments appears once
        q[0], q[-1] = qa, qb
        ts.append((t0 + np.arange(first, n + 1)) / sample_rate)
        qs.append(q[first:])
        dqs.append(dq[first:])
        ddqs.append(ddq[first:])
        dddqs.append(dddq[first:])
        segs.append(np.full(n + 1 - first, k, dtype=int))
        t0 += n
        durations.append(n / sample_rate)
        messages.append(f"segment {k}: {status} after {iters} iterations, T* = {T:.6g} s ({elapsed:.2f} s)")
    return OptimalResult(
        t=np.concatenate(ts),
        q=np.concatenate(qs),
        dq=np.concatenate(dqs),
        ddq=np.concatenate(ddqs),
        dddq=np.concatenate(dddqs),
        segment=np.concatenate(segs),
        durations=tuple(durations),
        success=success,
        message="; ".join(messages),
        iterations=iterations,
    )
