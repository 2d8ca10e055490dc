"""Singularity-aware, minimum-time, jerk-limited platform trajectories (CasADi + IPOPT).

The platform moves through the waypoints q_0, q_1, ..., q_{K-1}, at rest (q̇ = q̈ = 0) at
every one of them. Each segment k (q_k -> q_{k+1}) is one optimal control problem, solved in
sequence:

    minimise     T / T_guess + w · mean(u²)          (w = JERK_REGULARISATION, tiny)
    over         T in [T_MIN, T_MAX], x_j = (q_j, q̇_j, q̈_j) at the nodes j = 0..N,
                 piecewise-constant jerk u_j = q⃛ on the N intervals of length h = T / N
    subject to   x_{j+1} = exact triple integration of u_j over h
                 q_0 = q_k, q_N = q_{k+1}, q̇ = q̈ = 0 at both ends
                 at every interior node (tightened, see below):
                   reach margin l² - g_i² > 0, stroke_min <= θ_i <= stroke_max,
                   σ·det(E) >= ε*, |V_Ai|² cos²(α_KP) - 1 <= 0 (α_i <= α_KP),
                   e_zi >= e_z_min, |θ̇_i| <= velocity, |θ̈_i| <= acceleration;
                 on both sides of every node |θ⃛_i| <= jerk (q⃛ jumps at the nodes, so each
                 interval's jerk is checked at both of its ends);
                 at the middle of every interval stroke, |θ̇_i| and |θ̈_i| again.

θ̇, θ̈, θ⃛ are the time derivatives of θ(q(t)) along the trajectory, built symbolically by
chained directional derivatives (``casadi.jtimes``) of the model's IK:

    θ̇ = J_θ(q) q̇,   θ̈ = d/dt θ̇ (direction (q̇, q̈)),   θ⃛ = d/dt θ̈ (direction (q̇, q̈, q⃛)),

and θ⃛ = J_θ(q) q⃛ + r(q, q̇, q̈) is linear in q⃛, so one node evaluation serves both intervals.
The interval midpoints are there because θ̈ is not linear between the nodes: without them the
densely sampled trajectory exceeded the acceleration limit between nodes that kept it
(docs/planner.md).

σ·det(E) >= ε* is a hard constraint at every node, which also keeps the solver away from
det(E) = 0. The pressure-angle constraint is the model's smooth form (``model.sym.pressure``'s
alpha_excess) written on a lifted W_j = E(q_j)^-1 with E W_j = I as equality constraints: the
same function where it matters, without the adjugate and the division by det(E)² (the
adjugate form's Hessian alone is 62k operations per node; the lifted one a few hundred).

The limits are tightened by :data:`MARGINS` so that the densely sampled trajectory also
satisfies them between the nodes; a geometric bound is relaxed back towards the true limit
only as far as a waypoint itself needs. Callers still validate every sample.

Derivatives: every constraint block (one interval's dynamics, one node, one midpoint) is a
small SX function whose Jacobian and Hessian are built once and evaluated at all nodes with
``Function.map`` (two threads), then scattered into the NLP's sparse Jacobian and Hessian,
handed to IPOPT as ``jac_g`` and ``hess_lag``. CasADi's own AD of the whole problem (SX, or MX
with ``expand=True``) builds several times slower, and MX without expansion solves several times
slower (docs/planner.md).
A built problem is cached per (model, intervals).

Initial guess: the straight line between the waypoints with the minimum-jerk timing law
s(τ) = 10τ³ - 15τ⁴ + 6τ⁵ and a duration from the actuator limits along that line (through the
home pose instead if the line leaves the reachable set, where IK is undefined).

Sampling: each segment's optimal duration is rounded *up* to a whole number of sample periods
and the segment is time-scaled onto it (slower by less than one sample period: the path is the
same, so the geometric limits are unchanged and the actuator rates only decrease). Every
waypoint therefore falls on a sample, the spacing is exactly 1/sample_rate everywhere, and the
last sample is the total duration. Before sampling, the jerk sequence is corrected by a
minimum-norm least-squares step so that the exact integration from the first waypoint ends
exactly at rest at the next one (IPOPT satisfies the equality constraints only to its
tolerance); the sampled q (piecewise cubic), q̇, q̈ and q⃛ are then exactly consistent.
"""

from __future__ import annotations

import math
import os
import time
import weakref
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hexapod.models import POSE_NAMES, Model
from hexapod.models.exceptions import InputError
from hexapod.models.limits import describe, pose_violations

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

JERK_REGULARISATION = 1e-3
"""Weight of the mean squared normalised jerk in the objective (T is normalised by its guess).

A smaller weight needs more IPOPT iterations and barely changes the optimal duration
(docs/planner.md)."""

IPOPT_OPTIONS = {
    "print_level": 0,
    "sb": "yes",
    "max_iter": 500,
    "tol": 1e-8,
    "acceptable_tol": 1e-5,
    "mu_strategy": "adaptive",
}
"""IPOPT options (``sb`` suppresses the banner; ``print_time`` is off in the nlpsol options)."""

U_BOUND = 50.0
"""Bound on |q⃛| as a multiple of the actuator jerk limit: keeps the first iterations sane, not
active at any solution seen."""

PARALLEL = min(2, os.cpu_count() or 1)
"""Threads for the per-node evaluations (``Function.map``); 1 = serial."""

CSE = True
"""Common-subexpression elimination (``casadi.cse``) of every block and its derivatives: a longer
build, less time per IPOPT iteration (docs/planner.md)."""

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
    """(N, 6) jerk, piecewise constant: at a jump, the value after it (at the end of a segment, before it)."""
    segment: np.ndarray
    """(N,) int: index of the waypoint segment (0 = first to second waypoint); the sample at an
    intermediate waypoint belongs to the segment that ends there."""
    durations: tuple[float, ...]
    """Per segment, s: the optimal duration rounded up to whole sample periods (t[-1] = their sum)."""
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
        "theta_derivatives",
        [q, dq, ddq, dddq],
        [d1, d2, d3],
        ["q", "dq", "ddq", "dddq"],
        ["dtheta", "ddtheta", "dddtheta"],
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


def _lifted_excess(model: Model, q: ca.SX, W: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(alpha_excess, vec(E W - I)): the pressure-angle constraint on a lifted W = E^-1.

    Column i of W is the twist Omega_i (Eq. 18); V_Ai = v + omega x A_i (Eq. 19);
    alpha_excess_i = |V_Ai|² cos²(alpha_KP) - 1, the model's smooth form of Eq. 21. Where
    E W = I this equals ``model.sym.pressure``'s alpha_excess, without the adjugate and the
    division by det(E)², so its Hessian is a small fraction of the size.
    """
    c2 = math.cos(model.machine.limits.alpha_kp) ** 2
    E = model.sym.wrench(q)[0]
    A = model.sym.platform_points(q)
    excess = ca.vertcat(*[c2 * ca.sumsqr(W[0:3, i] + ca.cross(W[3:6, i], A[i, :].T)) - 1 for i in range(6)])
    return excess, ca.vec(ca.mtimes(E, W) - ca.DM.eye(6))


def _step(h, q, dq, ddq, u):
    """Exact integration of the triple integrator over h with constant jerk u."""
    return (
        q + h * dq + h**2 / 2 * ddq + h**3 / 6 * u,
        dq + h * ddq + h**2 / 2 * u,
        ddq + h * u,
    )


class _Block:
    """A constraint block c(z), instantiated on K selections z_k = x[idx_k] of the decision vector.

    The block's Jacobian and the upper triangle of the Hessian of λᵀc are built once, on its
    own small SX graph, and evaluated at every instance through ``Function.map``. CasADi's AD
    of the whole NLP graph (or ``expand`` of it) spends seconds rebuilding, node by node, the
    same block-sparse derivatives; the numbers are identical.
    """

    def __init__(self, name: str, inputs: list[ca.SX], outputs: list[ca.SX], idx: list[np.ndarray]):
        z = ca.vertcat(*[ca.vec(i) for i in inputs])
        c = ca.vertcat(*[ca.vec(o) for o in outputs])
        if CSE:
            c = ca.cse(c)
        idx_arr = np.array(idx, dtype=int)  # (K, n)
        # order z like x, so that the block's upper triangle of the Hessian is the global one
        order = np.argsort(idx_arr[0], kind="stable")
        self.idx = idx_arr[:, order]
        if np.any(np.diff(self.idx, axis=1) <= 0):
            raise AssertionError(f"block {name}: the instances do not share one variable order")
        self.name = name
        self.K, self.n_in = self.idx.shape
        self.n_out = c.numel()
        z = z[order.tolist()]
        lam = ca.SX.sym("lam", self.n_out)
        self.f = ca.Function(name, [z], [c])
        jac = ca.jacobian(c, z)
        hess = ca.triu(ca.hessian(ca.dot(lam, c), z)[0])
        if CSE:
            jac, hess = ca.cse(jac), ca.cse(hess)
        self.jac = ca.Function(f"jac_{name}", [z], [jac])
        self.hess = ca.Function(f"hess_{name}", [z, lam], [hess])


class _Assembler:
    """Blocks -> g(x), its sparse Jacobian and the upper triangle of the Lagrangian's Hessian (MX)."""

    def __init__(self, x: ca.MX, parallel: int = 1):
        self.x = x
        self.blocks: list[tuple[_Block, int]] = []
        self.rows = 0
        self.groups: list[tuple[str, int]] = []
        self.parallel = parallel

    def add(self, block: _Block, groups: list[tuple[str, int]]) -> None:
        """Append the rows of every instance of ``block``; ``groups`` names one instance's rows."""
        if sum(n for _, n in groups) != block.n_out:
            raise AssertionError(f"block {block.name}: the row groups do not match its outputs")
        self.blocks.append((block, self.rows))
        self.rows += block.n_out * block.K
        self.groups.extend(list(groups) * block.K)

    def _map(self, f: ca.Function, K: int) -> ca.Function:
        if self.parallel > 1 and K > 1:
            return f.map(K, "thread", self.parallel)
        return f.map(K)

    @staticmethod
    def _scatter(nz: ca.MX, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> ca.MX:
        """Sparse matrix of ``shape`` whose (rows[t], cols[t]) entry is the sum of the nz[t]."""
        key = cols.astype(np.int64) * shape[0] + rows
        unique, where = np.unique(key, return_inverse=True)
        sp = ca.Sparsity.triplet(
            shape[0], shape[1], (unique % shape[0]).astype(int).tolist(), (unique // shape[0]).astype(int).tolist()
        )
        if unique.size == key.size:
            perm = np.empty(key.size, dtype=int)
            perm[where] = np.arange(key.size)
            values = nz[perm.tolist()]
        else:
            S = ca.DM(ca.Sparsity.triplet(unique.size, key.size, where.tolist(), list(range(key.size))), 1.0)
            values = ca.mtimes(S, nz)
        return ca.sparsity_cast(values, sp)

    def build(self, lam_g: ca.MX, extra: tuple[ca.MX, np.ndarray]) -> tuple[ca.MX, ca.MX, ca.MX]:
        """(g, dg/dx, triu of the Hessian of λᵀg plus the diagonal ``extra`` = (values, indices))."""
        n = self.x.numel()
        g_parts, j_nz, j_r, j_c, h_nz, h_r, h_c = [], [], [], [], [], [], []
        for block, r0 in self.blocks:
            K, m = block.K, block.n_out
            Z = ca.reshape(self.x[block.idx.ravel().tolist()], block.n_in, K)
            g_parts.append(ca.vec(self._map(block.f, K)(Z)))
            # Jacobian: instance k's nonzeros are contiguous and in the block's own order
            rows, cols = (np.asarray(v, dtype=int) for v in block.jac.sparsity_out(0).get_triplet())
            if rows.size:
                j_nz.append(self._map(block.jac, K)(Z).nz[:])
                j_r.append((r0 + m * np.arange(K)[:, None] + rows[None, :]).ravel())
                j_c.append(block.idx[:, cols].ravel())
            rows, cols = (np.asarray(v, dtype=int) for v in block.hess.sparsity_out(0).get_triplet())
            if rows.size:
                L = ca.reshape(lam_g[r0 : r0 + m * K], m, K)
                h_nz.append(self._map(block.hess, K)(Z, L).nz[:])
                h_r.append(block.idx[:, rows].ravel())
                h_c.append(block.idx[:, cols].ravel())
        values, where = extra
        h_nz.append(values)
        h_r.append(np.asarray(where, dtype=int))
        h_c.append(np.asarray(where, dtype=int))
        J = self._scatter(ca.vertcat(*j_nz), np.concatenate(j_r), np.concatenate(j_c), (self.rows, n))
        H = self._scatter(ca.vertcat(*h_nz), np.concatenate(h_r), np.concatenate(h_c), (n, n))
        return ca.vertcat(*g_parts), J, H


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
        raise InputError(f"waypoints[{k}][{j}] ({POSE_NAMES[j]}) = {w[k, j]}: not finite")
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
    """Raise InputError naming the first waypoint, leg, quantity, value and limit that is broken."""
    lim = model.machine.limits
    for k, violations in enumerate(pose_violations(model.num.analysis(w), lim, model.sigma)):
        if violations:
            raise InputError(f"waypoints[{k}]: {describe(violations[0], lim)}")


# -- the segment problem ------------------------------------------------------------------------------
class _SegmentProblem:
    """The OCP of one segment with N intervals: built once, solved for every segment.

    Decision variables x = (T, q_0..q_N, v_0..v_N, a_0..a_N, u_0..u_{N-1}, W_1..W_{N-1}) with
    v = q̇ / velocity, a = q̈ / acceleration and u = q⃛ / jerk (normalised by the actuator
    limits), and W_j = E(q_j)^-1 at the interior nodes (the lifted pressure-angle constraint).
    """

    NODE_GROUPS = (
        ("reach", 6),
        ("theta", 6),
        ("sigma_det_E", 1),
        ("alpha_excess", 6),
        ("e_z", 6),
        ("dtheta", 6),
        ("ddtheta", 6),
        ("lift", 36),
        ("dddtheta", 6),
        ("dddtheta", 6),
    )

    def __init__(self, model: Model, intervals: int):
        self.model = model
        self.N = N = intervals
        lim = model.machine.limits
        self.scale = np.array([lim.velocity, lim.acceleration, lim.jerk])
        sv, sa, sj = (float(s) for s in self.scale)
        self.geo_num = _geometry_function(model)
        der = self.der_num = _theta_derivatives(model)

        # -- layout -----------------------------------------------------------------------------
        self.i_u = 1 + 18 * (N + 1)
        self.i_w = self.i_u + 6 * N
        self.nx = self.i_w + 36 * (N - 1)
        six = np.arange(6)

        def iq(j):
            return 1 + 6 * j + six

        def iv(j):
            return 1 + 6 * (N + 1) + 6 * j + six

        def ia(j):
            return 1 + 12 * (N + 1) + 6 * j + six

        def iu(j):
            return self.i_u + 6 * j + six

        def iw(j):
            return self.i_w + 36 * (j - 1) + np.arange(36)

        self._iq, self._iv, self._ia = iq, iv, ia

        # -- blocks: one interval's dynamics, one node's constraints ------------------------------
        T = ca.SX.sym("T")
        q0, v0, a0, u0, q1, v1, a1, u1 = (ca.SX.sym(n, 6) for n in ("q0", "v0", "a0", "u0", "q1", "v1", "a1", "u1"))
        W = ca.SX.sym("W", 6, 6)
        qn, dqn, ddqn = _step(T / N, q0, sv * v0, sa * a0, sj * u0)
        dyn = _Block(
            "dynamics",
            [T, q0, v0, a0, u0, q1, v1, a1],
            [q1 - qn, v1 - dqn / sv, a1 - ddqn / sa],
            [np.concatenate([[0], iq(j), iv(j), ia(j), iu(j), iq(j + 1), iv(j + 1), ia(j + 1)]) for j in range(N)],
        )

        theta, reach = model.sym.ik(q0)
        _, det, e_z = model.sym.wrench(q0)
        excess, lift = _lifted_excess(model, q0, W)
        d1, d2, r3 = der(q0, sv * v0, sa * a0, ca.SX.zeros(6))
        J = model.sym.jacobian_theta(q0)

        def jerk(u):  # normalised actuator jerk, linear in the pose jerk: J(q) q⃛ + r(q, q̇, q̈)
            return ca.mtimes(J, u) + r3 / sj

        # at node j: u0 = jerk of the interval before it, u1 = jerk of the interval after it
        node = _Block(
            "node",
            [q0, v0, a0, W, u0, u1],
            [reach, theta, model.sigma * det, excess, e_z, d1 / sv, d2 / sa, lift, jerk(u0), jerk(u1)],
            [np.concatenate([iq(j), iv(j), ia(j), iw(j), iu(j - 1), iu(j)]) for j in range(1, N)],
        )
        # the actuator rates and the stroke also at the middle of every interval: with the pose
        # jerk constant on an interval, θ̈ still bulges between the nodes where θ⃛ changes sign
        qm, dqm, ddqm = _step(T / (2 * N), q0, sv * v0, sa * a0, sj * u0)
        d1m, d2m, _ = der(qm, dqm, ddqm, ca.SX.zeros(6))
        middle = _Block(
            "interval_middle",
            [T, q0, v0, a0, u0],
            [model.sym.ik(qm)[0], d1m / sv, d2m / sa],
            [np.concatenate([[0], iq(j), iv(j), ia(j), iu(j)]) for j in range(N)],
        )
        first = _Block("first_node", [q0, v0, a0, u1], [jerk(u1)], [np.concatenate([iq(0), iv(0), ia(0), iu(0)])])
        last = _Block("last_node", [q0, v0, a0, u0], [jerk(u0)], [np.concatenate([iq(N), iv(N), ia(N), iu(N - 1)])])

        # -- assembly ---------------------------------------------------------------------------
        x = ca.MX.sym("x", self.nx)
        asm = _Assembler(x, parallel=PARALLEL)
        asm.add(dyn, [("dyn", 18)])
        asm.add(middle, [("theta", 6), ("dtheta", 6), ("ddtheta", 6)])
        asm.add(first, [("dddtheta", 6)])
        asm.add(node, list(self.NODE_GROUPS))
        asm.add(last, [("dddtheta", 6)])
        self._groups = asm.groups
        self.ng = asm.rows

        # objective T / T_ref + weight * mean(u²): its Hessian is diagonal in u
        P = ca.MX.sym("p", 2)  # T_ref, weight
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", self.ng)
        f = x[0] / P[0] + P[1] * ca.sumsqr(x[self.i_u : self.i_w]) / (6 * N)
        h_u = lam_f * (2 * P[1] / (6 * N)) * ca.MX.ones(6 * N)
        g, Jg, H = asm.build(lam_g, (h_u, np.arange(self.i_u, self.i_w)))
        jac_g = ca.Function("nlp_jac_g", [x, P], [g, Jg], ["x", "p"], ["g", "jac_g_x"])
        hess_lag = ca.Function("nlp_hess_l", [x, P, lam_f, lam_g], [H], ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        opts = {
            "ipopt": dict(IPOPT_OPTIONS),
            "print_time": False,
            "show_eval_warnings": False,  # IPOPT steps back where IK is undefined; no need to print it
            "jac_g": jac_g,
            "hess_lag": hess_lag,
        }
        self.solver = ca.nlpsol("hexapod_optimal_segment", "ipopt", {"x": x, "f": f, "g": g, "p": P}, opts)

    # -- bounds ---------------------------------------------------------------------------------
    def bounds(self, qa: np.ndarray, qb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lbx, ubx, lbg, ubg) of the segment qa -> qb, tightened by :data:`MARGINS`."""
        lim = self.model.machine.limits
        N = self.N
        # a tightened bound is relaxed as far as a waypoint itself needs, never beyond the limit
        ends = [self.geo_num(qa), self.geo_num(qb)]
        end = {
            name: [np.asarray(e[k]).ravel() for e in ends]
            for k, name in enumerate(("reach", "theta", "sigma_det_E", "alpha_excess", "e_z"))
        }
        cos2 = math.cos(lim.alpha_kp) ** 2
        alpha_tight = max(lim.alpha_kp - math.radians(MARGINS["alpha_kp_deg"]), 0.0)
        excess_tight = cos2 / math.cos(alpha_tight) ** 2 - 1.0  # alpha <= alpha_tight <=> excess <= this
        theta_lo = np.minimum(lim.stroke_min + MARGINS["stroke"], np.maximum(np.minimum(*end["theta"]), lim.stroke_min))
        theta_hi = np.maximum(lim.stroke_max - MARGINS["stroke"], np.minimum(np.maximum(*end["theta"]), lim.stroke_max))
        sdet_end = min(float(v[0]) for v in end["sigma_det_E"])
        sdet_lo = min(lim.eps_star * (1 + MARGINS["eps_star"]), max(sdet_end, lim.eps_star))
        excess_hi = np.maximum(excess_tight, np.minimum(np.maximum(*end["alpha_excess"]), 0.0))
        ez_lo = np.minimum(lim.e_z_min + MARGINS["e_z"], np.maximum(np.minimum(*end["e_z"]), lim.e_z_min))
        rate = 1.0 - MARGINS["actuator"]
        inf = np.inf
        per = {
            "dyn": (np.zeros(18), np.zeros(18)),
            "lift": (np.zeros(36), np.zeros(36)),
            "reach": (np.full(6, MARGINS["reach"]), np.full(6, inf)),
            "theta": (theta_lo, theta_hi),
            "sigma_det_E": (np.array([sdet_lo]), np.array([inf])),
            "alpha_excess": (np.full(6, -inf), excess_hi),
            "e_z": (ez_lo, np.full(6, inf)),
            "dtheta": (np.full(6, -rate), np.full(6, rate)),
            "ddtheta": (np.full(6, -rate), np.full(6, rate)),
            "dddtheta": (np.full(6, -rate), np.full(6, rate)),
        }
        lbg = np.concatenate([per[name][0] for name, _ in self._groups])
        ubg = np.concatenate([per[name][1] for name, _ in self._groups])

        lbx = np.full(self.nx, -inf)
        ubx = np.full(self.nx, inf)
        lbx[0], ubx[0] = T_MIN, T_MAX
        for j, qj in ((0, qa), (N, qb)):  # at the waypoints, at rest
            lbx[self._iq(j)] = ubx[self._iq(j)] = qj
            lbx[self._iv(j)] = ubx[self._iv(j)] = 0.0
            lbx[self._ia(j)] = ubx[self._ia(j)] = 0.0
        # |q⃛| <= U_BOUND * jerk limit (see U_BOUND)
        lbx[self.i_u : self.i_w] = -U_BOUND
        ubx[self.i_u : self.i_w] = U_BOUND
        return lbx, ubx, lbg, ubg

    # -- initial guess --------------------------------------------------------------------------
    def guess(self, qa: np.ndarray, qb: np.ndarray) -> tuple[np.ndarray, float]:
        """Straight line with the minimum-jerk timing law, duration from the limits along it."""
        N = self.N
        lim = self.model.machine.limits
        dq = qb - qa
        # actuator rates per unit path parameter along the line: dθ/ds and d²θ/ds²
        d1 = np.zeros((41, 6))
        d2 = np.zeros((41, 6))
        for k, sk in enumerate(np.linspace(0.0, 1.0, 41)):
            a1, a2, _ = self.der_num(qa + sk * dq, dq, np.zeros(6), np.zeros(6))
            d1[k] = np.abs(np.asarray(a1).ravel())
            d2[k] = np.abs(np.asarray(a2).ravel())
        D1 = float(np.max(d1)) if np.all(np.isfinite(d1)) else float(np.linalg.norm(dq))
        D2 = float(np.max(d2)) if np.all(np.isfinite(d2)) else 0.0
        # minimum-jerk law peaks: ds/dt = 1.875/T, d2s/dt2 = 5.7735/T², d3s/dt3 = 60/T³
        T = max(
            1.875 * D1 / lim.velocity,
            math.sqrt((5.7735 * D1 + 1.875**2 * D2) / lim.acceleration),
            (60.0 * D1 / lim.jerk) ** (1 / 3),
        )
        T = float(np.clip(1.2 * T, T_MIN, T_MAX))
        tau = np.linspace(0.0, 1.0, N + 1)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T
        dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / T**2
        tm = 0.5 * (tau[:-1] + tau[1:])
        ddds = (60 - 360 * tm + 360 * tm**2) / T**3
        sv, sa, sj = self.scale
        Q = qa[:, None] + dq[:, None] * s[None, :]
        V = dq[:, None] * ds[None, :] / sv
        A = dq[:, None] * dds[None, :] / sa
        U = dq[:, None] * ddds[None, :] / sj
        if not self._evaluable(Q[:, 1:N].T):
            # the line leaves the reachable set: IPOPT cannot start where IK is undefined, so go
            # through the home pose instead (a -> home -> b, each half with the same timing law)
            home = self.model.machine.home
            half = N // 2
            tau1 = np.linspace(0.0, 1.0, half + 1)
            tau2 = np.linspace(0.0, 1.0, N - half + 1)[1:]
            s1 = 10 * tau1**3 - 15 * tau1**4 + 6 * tau1**5
            s2 = 10 * tau2**3 - 15 * tau2**4 + 6 * tau2**5
            Q = np.hstack([qa[:, None] + (home - qa)[:, None] * s1, home[:, None] + (qb - home)[:, None] * s2])
            V, A, U = np.zeros_like(V), np.zeros_like(A), np.zeros_like(U)
        E = self.model.num.wrench(np.ascontiguousarray(Q[:, 1:N].T))["E"].reshape(-1, 6, 6)
        E_a = self.model.num.wrench(qa)["E"]
        W = [np.linalg.pinv(Ej if np.all(np.isfinite(Ej)) else E_a).ravel("F") for Ej in E]
        return np.concatenate([[T], Q.ravel("F"), V.ravel("F"), A.ravel("F"), U.ravel("F"), *W]), T

    def _evaluable(self, poses: np.ndarray) -> bool:
        """Every leg reaches at every pose (IK, E and their derivatives are defined)."""
        margin = self.model.num.ik(np.ascontiguousarray(poses))["reach_margin"]
        return bool(np.all(margin > 0))

    def jerks(self, x: np.ndarray) -> np.ndarray:
        """The pose jerk (N, 6), SI, in a decision vector."""
        return x[self.i_u : self.i_w].reshape(self.N, 6) * self.scale[2]

    def solve(self, qa: np.ndarray, qb: np.ndarray) -> tuple[float, np.ndarray, str, int, bool]:
        """(T, jerk (N, 6) SI, IPOPT status, iterations, success) of the segment qa -> qb."""
        lbx, ubx, lbg, ubg = self.bounds(qa, qb)
        x0, T_ref = self.guess(qa, qb)
        sol = self.solver(x0=x0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, p=[T_ref, JERK_REGULARISATION])
        stats = self.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", 0))
        x = np.asarray(sol["x"]).ravel()
        ok = status in SUCCESS_STATUSES and bool(np.all(np.isfinite(x)))
        return float(x[0]), self.jerks(x), status, iters, ok


_PROBLEMS: weakref.WeakKeyDictionary[Model, dict[int, _SegmentProblem]] = weakref.WeakKeyDictionary()


def _segment_problem(model: Model, intervals: int) -> _SegmentProblem:
    """The segment OCP of (model, intervals), built on first use and kept while the model lives."""
    per_model = _PROBLEMS.setdefault(model, {})
    if intervals not in per_model:
        per_model[intervals] = _SegmentProblem(model, intervals)
    return per_model[intervals]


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
    problem = _segment_problem(model, N)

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
            x0, T = problem.guess(qa, qb)
            U = problem.jerks(x0)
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
