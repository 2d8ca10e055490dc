"""The NMPC's optimal control problem, in one layout shared by both solution methods.

Multiple shooting over N intervals of length dt = 1 / rate. Decision variables, stage by stage::

    w = [x_0, Q_0,  x_1, s_1, Q_1,  ...,  x_N, s_N]

x_k = (q_k, dq_k) the state (pose and pose rates), Q_k the six actuator forces (the input),
s_k >= 0 seven slacks (one per constraint group
and side)
at stage k (:data:`SLACK_SLOTS`). The dynamics are the pose-space Lagrangian model in implicit form,

    M_q(q_k) a_k + h(q_k, dq_k) - J_theta(q_k)^T Q_k = 0,  a_k = (dq_{k+1} - dq_k) / dt   (6 rows)
    q_{k+1} = q_k + dt/2 (dq_k + dq_{k+1})                                              (6 rows, linear)

(:func:`hexapod.models.dynamics.pose_residual`, the same equations as the plant's forward
dynamics; the acceleration is constant over an interval, so the position update is exact for
it). The implicit form avoids inverting M_q inside the prediction: the linearisation needs the
Jacobian of the residual (13.6k instructions) rather than that of the forward dynamics (~100k). Stage constraints at k = 1..N, each softened by its group's slack
(``MPCSettings.*_slack_scale`` sets the slack's unit)::

    stroke   theta_min + b <= IK(q)_i + (s_lo - s_hi) * scale <= theta_max - b
    eps      sigma det(E(q)) + s_eps * scale >= eps* + b_eps
    alpha    |V_Ai|^2 cos^2(alpha_KP - b_alpha) - 1 - s_alpha * scale <= 0   (DESIGN.md section 2;
             V_Ai = column i of E^-1, so the row is a quotient by det^2)
    speed    -v_max <= (J_theta(q) dq)_i + (s_lo - s_hi) * scale <= v_max
    reach    l^2 - g_i^2 + s_reach * scale >= (l e_z_min)^2

and the hard bounds |Q_k,i| <= Q_max, s >= 0. The cost is quadratic with a constant Hessian:
tracking of (q, dq) at k = 1..N (the last stage weighted by ``terminal_factor``), force
deviation from gravity compensation, a small acceleration term (a band of the Hessian), and the exact penalty
rho * s + s^2 on the slacks.

:class:`OCP` holds the layout as index arrays: the constant part of the constraint matrix, the
places of the stage Jacobians' nonzeros in it (filled each step from one compiled call that
evaluates every stage), the cost, and the bounds. The real-time iteration (:mod:`.rti`) and
IPOPT (:mod:`.ipopt`) both take their problem from here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

from hexapod.models import Model
from hexapod.models import dynamics
from hexapod.models.codegen import FastFunction, cached_function
from hexapod.models.screws import det_and_adjugate

from .settings import MPCSettings

__all__ = ["OCP", "CONSTRAINT_GROUPS", "SLACK_SLOTS", "StageLayout"]

CONSTRAINT_GROUPS = ("stroke", "eps", "alpha", "speed", "reach")
"""The five soft constraint groups."""
SLACK_SLOTS = ("stroke_lo", "stroke_hi", "eps", "alpha", "speed_lo", "speed_hi", "reach")
"""The slacks s_k of one stage: a two-sided group has one per side, so each of its rows is a
single two-sided row (half the rows of a lower and an upper row with one slack; the KKT
factorisation is the largest part of an RTI step)."""

NX, NQ, NS = 12, 6, len(SLACK_SLOTS)
# the first and the last slack slot of each group (a one-sided group's one slot twice)
_GROUP_FIRST, _GROUP_SECOND = (
    np.array([[i for i, slot in enumerate(SLACK_SLOTS) if slot.split("_")[0] == g][end] for g in CONSTRAINT_GROUPS])
    for end in (0, -1))
NZ = 24  # stage point z = (q_k, dq_k, dq_{k+1}, Q_k): the residual's arguments
NC = 25  # c = (theta 6, sigma det 1, alpha excess 6, J_theta dq 6, reach margin 6)

#: -O1: the stage function compiles in ~10 s; -O2/-O3 run at the same speed (measured);
#: -ftree-vectorize pairs independent operations (the same floating-point operations, outputs
#: identical bit for bit): 2-3 % faster
STAGE_FLAGS = ("-O1", "-ftree-vectorize", "-fPIC", "-shared")


@dataclass(frozen=True)
class StageLayout:
    """Indices of one stage's variables in w (None where the stage has none)."""

    x: np.ndarray
    s: np.ndarray | None
    Q: np.ndarray | None


def _stage_expressions(model: Model, alpha_limit: float, dt: float):
    """SX: z = (q, dq, dq_next, Q) -> residual r (6) at a = (dq_next - dq) / dt and constraint
    values c (25) at (q, dq).

    The pressure-angle rows are |V_Ai|^2 cos^2(alpha_limit) - 1, from the model's excess at
    alpha_KP: |V|^2 = (excess + 1) / cos^2(alpha_KP).
    """
    sym = model.sym
    q, dq, dq_next, Q = (ca.SX.sym(n, 6) for n in ("q", "dq", "dq_next", "Q"))
    r = dynamics.pose_residual(q, dq, (dq_next - dq) / dt, Q, sym.geometry, sym.mass)
    theta, margin = sym.ik(q)
    _, det, _ = sym.wrench(q)
    _, excess = sym.pressure(q)
    ratio = (math.cos(alpha_limit) / math.cos(model.machine.limits.alpha_kp)) ** 2
    excess = (excess + 1.0) * ratio - 1.0
    speed = ca.mtimes(ca.jacobian(theta, q), dq)
    c = ca.vertcat(theta, model.sigma * det, excess, speed, margin)
    return ca.vertcat(q, dq, dq_next, Q), r, c


ALPHA_ROWS = slice(7, 13)
"""Rows of c holding the pressure-angle constraints."""


def _pressure_jacobian(model: Model, q: ca.SX, alpha_limit: float) -> ca.SX:
    """d(alpha rows of c)/dq (6 x 6) in closed form, without differentiating the adjugate.

    Row i is |V_i|^2 cos^2(alpha_limit) - 1 with V_i = v_i + w_i x A_i the velocity of A_i on
    the twist Omega_i = (v_i, w_i) = column i of X = E^-1. Since dX = -X dE X,

        dOmega_i/dq_j = -X (dE/dq_j) Omega_i,
        dV_i/dq_j     = dv_i + dw_i x A_i + w_i x dA_i/dq_j,
        d row_i/dq_j  = 2 cos^2(alpha_limit) V_i . dV_i/dq_j.

    X is adj(E) / det(E) (the model's cofactors, shared with the row values by CSE). Automatic
    differentiation through the cofactors was the largest part of the stage call; this is a
    fraction of it. Tested against finite differences.
    """
    c2 = math.cos(alpha_limit) ** 2
    E = model.sym.wrench(q)[0]
    A = model.sym.platform_points(q)  # (6, 3)
    rows = [[E[i, j] for j in range(6)] for i in range(6)]
    det, adj = det_and_adjugate(rows)
    X = ca.vertcat(*[ca.horzcat(*[adj[r][k] / det for k in range(6)]) for r in range(6)])
    dE = ca.jacobian(ca.vec(E), q)   # column j: vec(dE/dq_j), column-major
    dA = ca.jacobian(ca.vec(A), q)   # column j: vec(dA/dq_j) (leg index fastest)
    out = []
    V = [X[0:3, i] + ca.cross(X[3:6, i], A[i, :].T) for i in range(6)]
    dX = [-ca.mtimes(X, ca.mtimes(ca.reshape(dE[:, j], 6, 6), X)) for j in range(6)]
    for i in range(6):
        row = []
        for j in range(6):
            dA_ij = ca.vertcat(*[dA[i + 6 * k, j] for k in range(3)])
            dV = dX[j][0:3, i] + ca.cross(dX[j][3:6, i], A[i, :].T) + ca.cross(X[3:6, i], dA_ij)
            row.append(2.0 * c2 * ca.dot(V[i], dV))
        out.append(ca.horzcat(*row))
    return ca.vertcat(*out)


def _constraint_jacobian(model: Model, z: ca.SX, c: ca.SX, alpha_limit: float) -> ca.SX:
    """dc/d(q, dq) (25 x 12): automatic differentiation except the pressure-angle rows."""
    qv = z[0:12]
    J_alpha = ca.horzcat(_pressure_jacobian(model, z[0:6], alpha_limit), ca.SX(6, 6))
    return ca.vertcat(ca.jacobian(c[0:ALPHA_ROWS.start], qv), J_alpha, ca.jacobian(c[ALPHA_ROWS.stop:], qv))


class OCP:
    """The NMPC problem for one machine and one set of settings (see the module docstring)."""

    def __init__(self, model: Model, settings: MPCSettings | None = None, backend: str = "auto"):
        self.model = model
        self.settings = s = MPCSettings() if settings is None else settings
        self.machine = model.machine
        lim = self.machine.limits
        self.N = N = s.horizon
        self.dt = dt = s.step
        self.force_limit = float(lim.force)

        # -- variable layout --------------------------------------------------------------
        stages: list[StageLayout] = []
        n = 0
        for k in range(N + 1):
            x = np.arange(n, n + NX)
            n += NX
            sl = None
            if k >= 1:
                sl = np.arange(n, n + NS)
                n += NS
            Qi = None
            if k < N:
                Qi = np.arange(n, n + NQ)
                n += NQ
            stages.append(StageLayout(x, sl, Qi))
        self.stages = stages
        self.nw = n
        self.iq = np.array([st.x[:6] for st in stages])       # (N+1, 6)
        self.idq = np.array([st.x[6:] for st in stages])      # (N+1, 6)
        self.iQ = np.array([st.Q for st in stages[:N]])       # (N, 6)
        self.islack = np.array([st.s for st in stages[1:]])   # (N, 7)

        # -- the stage function: values and Jacobians of every stage in one call ----------
        # built from the stage expressions, or read back from the function cache (the machine,
        # the alpha limit and dt determine them): a cached OCP builds no expression at all
        alpha_limit = lim.alpha_kp - s.alpha_backoff
        parts = (self.machine, float(alpha_limit), float(dt))
        expressions: dict[str, ca.SX] = {}

        def sym() -> dict[str, ca.SX]:
            if not expressions:
                z, r, c = _stage_expressions(model, alpha_limit, dt)
                expressions.update(z=z, r=r, c=c, Jr=ca.jacobian(r, z), Jc=_constraint_jacobian(model, z, c, alpha_limit))
            return expressions

        def pattern() -> ca.Function:
            e = sym()
            return ca.Function("nmpc_pattern", [e["z"]], [e["Jr"], e["Jc"]], ["z"], ["Jr", "Jc"])

        def values() -> ca.Function:
            e = sym()
            return ca.Function("nmpc_stage_values", [e["z"]], [e["r"], e["c"]], ["z"], ["r", "c"], {"cse": True})

        sparsity, _ = cached_function("nmpc_pattern", pattern, *parts)
        self._Jr_rows, self._Jr_cols = (np.array(v) for v in sparsity.sparsity_out(0).get_triplet())
        self._Jc_rows, self._Jc_cols = (np.array(v) for v in sparsity.sparsity_out(1).get_triplet())
        self.stage_values, _ = cached_function("nmpc_stage_values", values, *parts)
        """SX z -> (r, c): what IPOPT differentiates itself."""
        # z indices of each stage in w (stage N has no residual: zeros in the call)
        self.z_index = np.full((N + 1, NZ), -1)
        for k, st in enumerate(stages):
            self.z_index[k, 0:12] = st.x
            if k < N:
                self.z_index[k, 12:18] = stages[k + 1].x[6:]
                self.z_index[k, 18:24] = st.Q
        z_stage, z_entry = np.nonzero(self.z_index >= 0)
        self._z_dst = z_stage * NZ + z_entry   # place in the call's input of each loaded entry
        self._z_src = self.z_index[z_stage, z_entry]

        # -- constraint rows ----------------------------------------------------------------
        group_scale = {g: getattr(s, f"{g}_slack_scale") for g in CONSTRAINT_GROUPS}
        self.slot_scale = np.array([group_scale[slot.split("_")[0]] for slot in SLACK_SLOTS])
        """Unit of each slack slot (the ``*_slack_scale`` of its group), SI."""
        self._build_rows(lim)

        # -- the compiled call: one output vector per stage, [Jr, Jc, lin_r, lin_c, constants]:
        # the matrix values and the bound shifts are each one gather from it (the constant
        # entries' few distinct values ride along, so that nothing is copied first)
        consts = np.unique(self._A_const)

        def stages() -> ca.Function:
            e = sym()
            z, r, c, Jr, Jc = e["z"], e["r"], e["c"], e["Jr"], e["Jc"]
            lin_r = ca.mtimes(Jr, z) - r   # the linearised row is Jr z = Jr z_bar - r(z_bar)
            lin_c = ca.mtimes(Jc, z[0:12]) - c
            stage = ca.Function(
                "nmpc_stage", [z], [ca.vertcat(Jr.nz[:], Jc.nz[:], lin_r, lin_c, ca.SX(ca.DM(consts))), r, c],
                ["z"], ["lin", "r", "c"], {"cse": True},
            )
            Z = ca.MX.sym("Z", NZ, N + 1)
            return ca.Function("nmpc_stages", [Z], stage.map(N + 1, "serial")(Z), ["Z"], stage.name_out())

        self._eval = FastFunction.cached("nmpc_stages", stages, (*parts, N, consts), STAGE_FLAGS, backend)
        self._Z = self._eval.inputs[0].reshape(-1)  # flat, stage k's z at [k * NZ, (k + 1) * NZ)
        self._call_sources(consts)

    # ------------------------------------------------------------------------------------------
    def _build_rows(self, lim) -> None:
        s, N, dt = self.settings, self.N, self.dt
        const_r, const_c, const_v = [], [], []      # constant entries
        var_r, var_c, var_src = [], [], []          # entries filled from the stage call
        lo, hi = [], []
        lin_rows, lin_src = [], []                  # rows whose bounds shift by a linearisation
        row = 0

        def add_const(r, c, v):
            const_r.append(r)
            const_c.append(c)
            const_v.append(v)

        # x_0 = x_hat
        for i in range(NX):
            add_const(row + i, self.stages[0].x[i], 1.0)
        self.rows_init = np.arange(row, row + NX)
        lo += [0.0] * NX
        hi += [0.0] * NX
        row += NX
        nnz_r, nnz_c = len(self._Jr_rows), len(self._Jc_rows)
        off_c = nnz_r * (N + 1)  # value sources: [Jr of all stages, Jc of all stages]
        inf = math.inf
        l_legs = np.broadcast_to(np.asarray(self.machine.geometry.l, dtype=float), (6,))
        margin_min = [float((li * lim.e_z_min) ** 2) for li in l_legs]
        # (c index, [(slack slot, sign)], lower, upper)
        slot = SLACK_SLOTS.index
        con_spec = []
        for i in range(6):
            con_spec.append((i, [(slot("stroke_lo"), +1.0), (slot("stroke_hi"), -1.0)],
                             lim.stroke_min + s.stroke_backoff, lim.stroke_max - s.stroke_backoff))
        con_spec.append((6, [(slot("eps"), +1.0)], lim.eps_star + s.eps_backoff, inf))
        for i in range(6):
            con_spec.append((7 + i, [(slot("alpha"), -1.0)], -inf, 0.0))
        for i in range(6):
            con_spec.append((13 + i, [(slot("speed_lo"), +1.0), (slot("speed_hi"), -1.0)], -lim.velocity, lim.velocity))
        for i in range(6):
            con_spec.append((19 + i, [(slot("reach"), +1.0)], margin_min[i], inf))
        self.con_spec = con_spec
        self.rows_con = []       # per stage k=1..N: the rows of con_spec
        self.rows_res = []
        for k in range(N):
            st, nxt = self.stages[k], self.stages[k + 1]
            # kinematic integration (constant rows): q_{k+1} = q_k + dt/2 (dq_k + dq_{k+1})
            for i in range(6):
                add_const(row + i, nxt.x[i], 1.0)
                add_const(row + i, st.x[i], -1.0)
                add_const(row + i, st.x[6 + i], -0.5 * dt)
                add_const(row + i, nxt.x[6 + i], -0.5 * dt)
            lo += [0.0] * 6
            hi += [0.0] * 6
            row += 6
            # dynamics residual: Jr z = lin_r
            zi = self.z_index[k]
            for j, (rr, cc) in enumerate(zip(self._Jr_rows, self._Jr_cols)):
                var_r.append(row + rr)
                var_c.append(zi[cc])
                var_src.append(k * nnz_r + j)
            self.rows_res.append(np.arange(row, row + 6))
            for i in range(6):
                lin_rows.append(row + i)
                lin_src.append(("r", k * 6 + i))
            lo += [0.0] * 6
            hi += [0.0] * 6
            row += 6
        for k in range(1, N + 1):
            st = self.stages[k]
            start = row
            # Jc entries by c index
            by_c: dict[int, list[tuple[int, int]]] = {}
            for j, (rr, cc) in enumerate(zip(self._Jc_rows, self._Jc_cols)):
                by_c.setdefault(int(rr), []).append((int(cc), j))
            for ci, terms, l_, u_ in con_spec:
                for cc, j in by_c.get(ci, []):
                    var_r.append(row)
                    var_c.append(st.x[cc])
                    var_src.append(off_c + k * nnz_c + j)
                for sl, sign in terms:
                    add_const(row, st.s[sl], sign * self.slot_scale[sl])
                lo.append(l_)
                hi.append(u_)
                lin_rows.append(row)
                lin_src.append(("c", k * NC + ci))
                row += 1
            self.rows_con.append(np.arange(start, row))
        # hard bounds: forces and slacks
        F = self.force_limit
        for k in range(N):
            for i in range(6):
                add_const(row, self.stages[k].Q[i], 1.0)
                lo.append(-F)
                hi.append(F)
                row += 1
        for k in range(1, N + 1):
            for i in range(NS):
                add_const(row, self.stages[k].s[i], 1.0)
                lo.append(0.0)
                hi.append(inf)
                row += 1
        self.m = row
        self.lo0, self.hi0 = np.array(lo), np.array(hi)
        # the sparse matrix and where each of its CSC entries comes from
        n_const = len(const_v)
        all_r = np.array(const_r + var_r)
        all_c = np.array(const_c + var_c)
        order = np.lexsort((all_r, all_c))   # CSC: by column, then row
        A = sp.csc_matrix((np.arange(1, len(all_r) + 1, dtype=float)[order], (all_r[order], all_c[order])),
                          shape=(self.m, self.nw))
        A.sort_indices()
        if A.nnz != len(all_r):
            raise RuntimeError("OCP layout: duplicate constraint entries")
        perm = (A.data - 1).astype(np.int64)    # CSC position -> entry number
        self.A_pattern = A
        # where each CSC entry's value comes from: a Jr or Jc entry of a stage (self._A_var:
        # stage, entry; Jc entries after the Jr ones), or a constant (self._A_const)
        is_const = perm < n_const
        self._A_is_const = is_const
        self._A_const = np.zeros(A.nnz)
        self._A_const[is_const] = np.array(const_v)[perm[is_const]]
        src = np.array(var_src, dtype=np.int64)[perm[~is_const] - n_const]
        k_r, j_r = np.divmod(src, nnz_r)
        k_c, j_c = np.divmod(src - off_c, nnz_c)
        is_r = src < off_c
        self._A_var = (np.where(is_r, k_r, k_c), np.where(is_r, j_r, nnz_r + j_c))
        self.lin_rows = np.array(lin_rows)
        """Rows whose entries and bounds come from the stage call (dynamics residuals, stage
        constraints), in the order of :meth:`linearised_values`' bound shifts."""
        # the same for their bounds: stage and entry of lin_r (6), then of lin_c (NC)
        places = [divmod(i, 6) if kind == "r" else divmod(i, NC) for kind, i in lin_src]
        self._b_var = (np.array([k for k, _ in places]),
                       np.array([nnz_r + nnz_c + (j if kind == "r" else 6 + j) for (kind, _), (_, j) in zip(lin_src, places)]))
        self._build_cost()

    def _call_sources(self, consts: np.ndarray) -> None:
        """Indices into the compiled call's output of every CSC entry and of every linearised
        row's bound shift (:meth:`linearised_values`). Stage k's block starts at k * L; the
        constants are taken from stage 0's."""
        nnz_r, nnz_c = len(self._Jr_rows), len(self._Jc_rows)
        L = nnz_r + nnz_c + 6 + NC + len(consts)
        if self._eval.flat_outputs[0].size != L * (self.N + 1):
            raise RuntimeError("OCP layout: the stage call's output is not [Jr, Jc, lin_r, lin_c, constants]")
        src = np.empty(self.A_pattern.nnz, dtype=np.int64)
        k, j = self._A_var
        src[~self._A_is_const] = k * L + j
        src[self._A_is_const] = nnz_r + nnz_c + 6 + NC + np.searchsorted(consts, self._A_const[self._A_is_const])
        self._A_src = src
        k, j = self._b_var
        self._b_src = k * L + j

    def _build_cost(self) -> None:
        s, N, dt = self.settings, self.N, self.dt
        P = np.zeros(self.nw)
        axis = np.asarray(s.axis_weights, dtype=float)
        wq = axis * np.r_[[1 / s.position_scale**2] * 3, [1 / s.angle_scale**2] * 3]
        wv = axis * np.r_[[1 / s.velocity_scale**2] * 3, [1 / s.rate_scale**2] * 3]
        for k in range(1, N + 1):
            f = s.terminal_factor if k == N else 1.0
            P[self.iq[k]] = f * wq
            P[self.idq[k]] = f * wv
        P[self.iQ.ravel()] = 1 / s.force_scale**2
        P[self.islack.ravel()] = 2 * s.slack_quadratic
        self.P_track = P
        """Diagonal of the tracking, force and slack weights (the part with references)."""
        self._minus_P_track = -P
        # acceleration regularisation |(dq_{k+1} - dq_k) / dt|^2 / scale^2: a band of P
        c = 1.0 / (dt * s.acceleration_scale) ** 2
        rows, cols, vals = list(range(self.nw)), list(range(self.nw)), list(P)
        for k in range(N):
            for i in range(6):
                u, v = int(self.idq[k][i]), int(self.idq[k + 1][i])
                rows += [u, v, u, v]
                cols += [u, v, v, u]
                vals += [c, c, -c, -c]
        self.P = sp.csc_matrix((vals, (rows, cols)), shape=(self.nw, self.nw))
        """The cost's constant Hessian (sparse, symmetric)."""
        self.P.sum_duplicates()
        self.q_slack = np.zeros(self.nw)
        self.q_slack[self.islack.ravel()] = s.slack_penalty
        # the shift of the previous solution by one interval (the last stage repeated)
        shift = np.arange(self.nw)
        for k in range(N):
            nxt = self.stages[min(k + 1, N)]
            shift[self.stages[k].x] = nxt.x
            if k >= 1:
                shift[self.stages[k].s] = self.stages[min(k + 1, N)].s
            shift[self.stages[k].Q] = self.stages[min(k + 1, N - 1)].Q
        self.shift_index = shift

    # ------------------------------------------------------------------------------------------
    def cost_vector(self, q_ref: np.ndarray, dq_ref: np.ndarray, Q_ref: np.ndarray) -> np.ndarray:
        """Linear cost term for references q_ref, dq_ref (N+1, 6) and Q_ref (N, 6) or (6,)."""
        w_ref = np.zeros(self.nw)
        w_ref[self.iq] = q_ref
        w_ref[self.idq] = dq_ref
        w_ref[self.iQ] = Q_ref
        w_ref *= self._minus_P_track
        w_ref += self.q_slack
        return w_ref

    def objective(self, w: np.ndarray, qvec: np.ndarray) -> float:
        """1/2 w^T P w + q^T w (the cost without its constant)."""
        return float(0.5 * np.dot(self.P @ w, w) + np.dot(qvec, w))

    def linearise(self, w_bar: np.ndarray, x_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Constraint matrix values (CSC order) and bounds of the QP linearised at w_bar."""
        Ax, b = self.linearised_values(w_bar)
        lo, hi = self.lo0.copy(), self.hi0.copy()
        lo[self.lin_rows] += b
        hi[self.lin_rows] += b
        lo[self.rows_init] = x_hat
        hi[self.rows_init] = x_hat
        return Ax, lo, hi

    def linearised_values(self, w_bar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Ax, b) of the QP linearised at w_bar: the constraint matrix values (CSC order of
        ``A_pattern``, a new array) and the shift b of the bounds of the rows ``lin_rows`` (their
        bounds are lo0 + b, hi0 + b; the other rows' are lo0, hi0, and x_hat on ``rows_init``)."""
        self._load_stages(w_bar)
        self._eval()
        out = self._eval.flat_outputs[0]
        return out.take(self._A_src), out.take(self._b_src)

    def _load_stages(self, w: np.ndarray) -> None:
        """The stage points z_k of w into the compiled call's input (absent entries stay 0)."""
        self._Z[self._z_dst] = w.take(self._z_src)

    def stage_residuals(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(r (N+1, 6), c (N+1, 25)) evaluated at w (for diagnostics and tests)."""
        self._load_stages(w)
        out = self._eval()
        return out[1].T.copy(), out[2].T.copy()

    def initial_guess(self, x_hat: np.ndarray, Q_hold: np.ndarray) -> np.ndarray:
        """w with every state at x_hat (at rest), the forces at Q_hold, no slack."""
        w = np.zeros(self.nw)
        w[self.iq] = x_hat[:6]
        w[self.idq] = x_hat[6:]
        w[self.iQ] = Q_hold
        return w

    def violation(self, w: np.ndarray, x_hat: np.ndarray) -> dict[str, float]:
        """Largest violation of the nonlinear OCP's equality and hard constraints at w."""
        r, c = self.stage_residuals(w)
        dyn = float(np.max(np.abs(r[: self.N])))
        q, dq = w[self.iq], w[self.idq]
        kin = float(np.max(np.abs(q[1:] - q[:-1] - 0.5 * self.dt * (dq[:-1] + dq[1:]))))
        init = float(np.max(np.abs(w[self.stages[0].x] - x_hat)))
        return {"dynamics": dyn, "kinematics": kin, "initial": init}

    def accelerations(self, w: np.ndarray) -> np.ndarray:
        """Pose accelerations a_k = (dq_{k+1} - dq_k) / dt of the plan, (N, 6)."""
        dq = w[self.idq]
        return (dq[1:] - dq[:-1]) / self.dt

    def first_slack(self, w: np.ndarray) -> np.ndarray:
        """Row 0 of :meth:`slacks` (stage 1's slack of each group), without the other stages."""
        return self._group_slacks(w[self.islack[0]])

    def slacks(self, w: np.ndarray) -> np.ndarray:
        """Slack of each group (N, 5) in SI units of its constraint (m, m^3, 1, m/s, m^2)."""
        return self._group_slacks(w[self.islack])

    def _group_slacks(self, s: np.ndarray) -> np.ndarray:
        """Slack slots (..., 7) -> groups (..., 5) in SI units: a two-sided group takes its larger side."""
        raw = np.maximum(s, 0.0) * self.slot_scale
        return np.maximum(raw.take(_GROUP_FIRST, axis=-1), raw.take(_GROUP_SECOND, axis=-1))

    # ------------------------------------------------------------------------------------------
    def nlp(self) -> dict:
        """The same problem as a CasADi NLP for IPOPT: {'x', 'p', 'f', 'g'} and bounds.

        Parameters p = (x_hat (12), cost vector (nw)); g: the same rows as the QP (dynamics,
        kinematics, stage constraints), nonlinear; the force and slack bounds and x_0 = x_hat are
        variable bounds.
        """
        N, dt = self.N, self.dt
        w = ca.MX.sym("w", self.nw)
        p = ca.MX.sym("p", self.nw)
        Zcols = []
        for k in range(N + 1):
            idx = self.z_index[k]
            parts = [w[int(i)] if i >= 0 else ca.MX(0) for i in idx]
            Zcols.append(ca.vertcat(*parts))
        Z = ca.horzcat(*Zcols)
        R, C = self.stage_values.map(N + 1, "serial")(Z)
        g, lbg, ubg = [], [], []
        for k in range(N):
            st, nxt = self.stages[k], self.stages[k + 1]
            q, dq = w[st.x[:6]], w[st.x[6:]]
            g.append(w[nxt.x[:6]] - q - 0.5 * dt * (dq + w[nxt.x[6:]]))
            g.append(R[:, k])
            lbg += [0.0] * 12
            ubg += [0.0] * 12
        for k in range(1, N + 1):
            st = self.stages[k]
            for ci, terms, l_, u_ in self.con_spec:
                g.append(C[ci, k] + sum(sign * self.slot_scale[sl] * w[int(st.s[sl])] for sl, sign in terms))
                lbg.append(l_)
                ubg.append(u_)
        f = 0.5 * ca.dot(ca.mtimes(ca.DM(self.P), w), w) + ca.dot(p, w)
        lbx = np.full(self.nw, -np.inf)
        ubx = np.full(self.nw, np.inf)
        lbx[self.iQ.ravel()] = -self.force_limit
        ubx[self.iQ.ravel()] = self.force_limit
        lbx[self.islack.ravel()] = 0.0
        return {"x": w, "p": p, "f": f, "g": ca.vertcat(*g), "lbg": np.array(lbg), "ubg": np.array(ubg),
                "lbx": lbx, "ubx": ubx}
