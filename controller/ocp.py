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
    alpha    |V_Ai|^2 cos^2(alpha_KP - b_alpha) - 1 - s_alpha * scale <= 0   (docs/conventions.md §5;
             V_Ai = column i of E^-1, so the row is a quotient by det^2)
    speed    -v_max + b_v <= (J_theta(q) dq)_i + (s_lo - s_hi) * scale <= v_max - b_v
    reach    l^2 - g_i^2 + s_reach * scale >= (l e_z_min)^2

and the hard bounds |Q_k,i| <= Q_max, s >= 0. The cost is quadratic with a constant Hessian:
tracking of (q, dq) at k = 1..N (the last stage weighted by ``terminal_factor``), force
deviation from gravity compensation, a small acceleration term (a band of the Hessian), and the exact penalty
rho * s + s^2 on the slacks.

:class:`OCP` holds the layout as index arrays: the constant part of the constraint matrix, the
places of the stage Jacobians' nonzeros in it (filled each step from one compiled call that
evaluates every stage), the cost, and the bounds. The real-time iteration
(:class:`~hexapod.controller.mpc.RTISolver`) and IPOPT (:class:`~hexapod.controller.mpc.IpoptSolver`)
both take their problem from here.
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


def _slack_terms() -> tuple[tuple[tuple[int, float], ...], ...]:
    """(slack slot, sign) of each constraint value c_i's row: a two-sided row has one slack per side."""
    slot = SLACK_SLOTS.index
    two = lambda g: ((slot(f"{g}_lo"), +1.0), (slot(f"{g}_hi"), -1.0))  # noqa: E731
    return ((two("stroke"),) * 6 + (((slot("eps"), +1.0),),) + (((slot("alpha"), -1.0),),) * 6
            + (two("speed"),) * 6 + (((slot("reach"), +1.0),),) * 6)


SLACK_TERMS = _slack_terms()
"""Per constraint value c_i (the order of :func:`_stage_expressions`' c): its row's slack slots and signs."""
_TERM_START = np.r_[0, np.cumsum([len(t) for t in SLACK_TERMS])[:-1]]
N_TERMS = sum(len(t) for t in SLACK_TERMS)
"""Slack entries in one stage's constraint rows."""
# the first and the last slack slot of each group (a one-sided group's one slot twice)
_GROUP_FIRST, _GROUP_SECOND = (
    np.array([[i for i, slot in enumerate(SLACK_SLOTS) if slot.split("_")[0] == g][end] for g in CONSTRAINT_GROUPS])
    for end in (0, -1))
NZ = 24  # stage point z = (q_k, dq_k, dq_{k+1}, Q_k): the residual's arguments
NC = 25  # c = (theta 6, sigma det 1, alpha excess 6, J_theta dq 6, reach margin 6)
_CONST, _JR, _JC, _SLACK = range(4)

#: -O1: -O2/-O3 run the stage function no faster and compile longer;
#: -ftree-vectorize pairs independent operations; -fno-semantic-interposition
#: -finline-small-functions: CasADi's helpers (casadi_fabs, casadi_fmax, casadi_sq) are inlined
#: instead of called through the PLT, which made the row scaling's fabs and fmax the largest cost
#: of the call after the Jacobians; -march=native with -ffp-contract=off: this processor's
#: instruction set, the same floating-point operations (no fused multiply-add, no reordering:
#: outputs identical bit for bit to a generic build). The library's cache key names the processor.
STAGE_FLAGS = ("-O1", "-march=native", "-ffp-contract=off", "-ftree-vectorize", "-fno-semantic-interposition",
               "-finline-small-functions", "-fPIC", "-shared")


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

        # -- the stage functions ------------------------------------------------------------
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

        def linearisation() -> ca.Function:
            e = sym()
            return ca.Function("nmpc_linearisation", [e["z"]], [e["Jr"], e["Jc"], e["r"], e["c"]],
                               ["z"], ["Jr", "Jc", "r", "c"], {"cse": True})

        def values() -> ca.Function:
            e = sym()
            return ca.Function("nmpc_stage_values", [e["z"]], [e["r"], e["c"]], ["z"], ["r", "c"], {"cse": True})

        self.stage_linearisation, _ = cached_function("nmpc_linearisation", linearisation, *parts)
        """SX z -> (Jr, Jc, r, c) of one stage, unscaled: the diagnostic path of
        :meth:`linearised_values`, evaluated by CasADi's virtual machine (the RTI uses the
        compiled, scaled call of :meth:`qp_values`)."""
        self._Jr_rows, self._Jr_cols = (np.array(v) for v in self.stage_linearisation.sparsity_out(0).get_triplet())
        self._Jc_rows, self._Jc_cols = (np.array(v) for v in self.stage_linearisation.sparsity_out(1).get_triplet())
        self.stage_values, _ = cached_function("nmpc_stage_values", values, *parts)
        """SX z -> (r, c): what IPOPT differentiates itself."""
        self._stage_values_map: ca.Function | None = None   # over the N + 1 stages, on first use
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

        # -- constraint rows and cost -------------------------------------------------------
        group_scale = {g: getattr(s, f"{g}_slack_scale") for g in CONSTRAINT_GROUPS}
        self.slot_scale = np.array([group_scale[slot.split("_")[0]] for slot in SLACK_SLOTS])
        """Unit of each slack slot (the ``*_slack_scale`` of its group), SI."""
        self._build_rows(lim)
        self._build_cost()
        self.D = self._column_units()
        """Unit of each variable (w = D w~), the one its cost weight gives it (1 mm, 1 deg,
        100 N, ...): the QP of :meth:`qp_values` is in these units."""
        self._build_scaled_call(sym, parts, backend)

    # ------------------------------------------------------------------------------------------
    def _column_units(self) -> np.ndarray:
        """D: 1 / sqrt(weight) of every weighted variable, 1 elsewhere; x_0 (fixed to the estimate,
        unweighted) in stage 1's units. Without these units the weights spread over 1e10 and ADMM
        stalls (200 iterations, 'solved inaccurate')."""
        D = np.ones(self.nw)
        weighted = self.P_track > 0
        D[weighted] = 1.0 / np.sqrt(self.P_track[weighted])
        D[self.stages[0].x] = D[self.stages[1].x]
        return D

    def _build_rows(self, lim) -> None:
        """The constraint rows: their entries (where each value comes from), bounds and groups."""
        s, N, dt = self.settings, self.N, self.dt
        # every entry: row, column and source: (CONST, -, -, value), (JR / JC, stage, nonzero of
        # the stage's Jr / Jc), (SLACK, stage, slack entry of the stage's rows, value)
        ent_r, ent_c, ent_kind, ent_stage, ent_index, ent_value = [], [], [], [], [], []
        lo, hi = [], []
        lin_rows, lin_kind, lin_stage, lin_index = [], [], [], []   # rows filled by a linearisation

        def add(r, c, kind, stage=0, index=0, value=0.0):
            ent_r.append(r)
            ent_c.append(c)
            ent_kind.append(kind)
            ent_stage.append(stage)
            ent_index.append(index)
            ent_value.append(value)

        row = 0
        # x_0 = x_hat
        for i in range(NX):
            add(row + i, self.stages[0].x[i], _CONST, value=1.0)
        self.rows_init = np.arange(row, row + NX)
        lo += [0.0] * NX
        hi += [0.0] * NX
        row += NX
        inf = math.inf
        l_legs = np.broadcast_to(np.asarray(self.machine.geometry.l, dtype=float), (6,))
        margin_min = [float((li * lim.e_z_min) ** 2) for li in l_legs]
        bounds = ([(lim.stroke_min + s.stroke_backoff, lim.stroke_max - s.stroke_backoff)] * 6
                  + [(lim.eps_star + s.eps_backoff, inf)] + [(-inf, 0.0)] * 6
                  + [(-(lim.velocity - s.speed_backoff), lim.velocity - s.speed_backoff)] * 6 + [(m, inf) for m in margin_min])
        self.con_spec = [(ci, list(SLACK_TERMS[ci]), l_, u_) for ci, (l_, u_) in enumerate(bounds)]
        """(c index, [(slack slot, sign)], lower, upper) of each stage constraint row."""
        self.rows_con = []       # per stage k=1..N: the rows of con_spec
        self.rows_res = []
        for k in range(N):
            st, nxt = self.stages[k], self.stages[k + 1]
            # kinematic integration (constant rows): q_{k+1} = q_k + dt/2 (dq_k + dq_{k+1})
            for i in range(6):
                add(row + i, nxt.x[i], _CONST, value=1.0)
                add(row + i, st.x[i], _CONST, value=-1.0)
                add(row + i, st.x[6 + i], _CONST, value=-0.5 * dt)
                add(row + i, nxt.x[6 + i], _CONST, value=-0.5 * dt)
            lo += [0.0] * 6
            hi += [0.0] * 6
            row += 6
            # dynamics residual: Jr z = lin_r
            zi = self.z_index[k]
            for j, (rr, cc) in enumerate(zip(self._Jr_rows, self._Jr_cols)):
                add(row + rr, zi[cc], _JR, k, j)
            self.rows_res.append(np.arange(row, row + 6))
            for i in range(6):
                lin_rows.append(row + i)
                lin_kind.append(_JR)
                lin_stage.append(k)
                lin_index.append(i)
            lo += [0.0] * 6
            hi += [0.0] * 6
            row += 6
        by_c: dict[int, list[tuple[int, int]]] = {}   # Jc nonzeros by c index
        for j, (rr, cc) in enumerate(zip(self._Jc_rows, self._Jc_cols)):
            by_c.setdefault(int(rr), []).append((int(cc), j))
        for k in range(1, N + 1):
            st = self.stages[k]
            start = row
            for ci, terms, l_, u_ in self.con_spec:
                for cc, j in by_c.get(ci, []):
                    add(row, st.x[cc], _JC, k, j)
                for t, (sl, sign) in enumerate(terms):
                    add(row, st.s[sl], _SLACK, k, int(_TERM_START[ci]) + t, sign * self.slot_scale[sl])
                lo.append(l_)
                hi.append(u_)
                lin_rows.append(row)
                lin_kind.append(_JC)
                lin_stage.append(k)
                lin_index.append(ci)
                row += 1
            self.rows_con.append(np.arange(start, row))
        # hard bounds: forces and slacks
        F = self.force_limit
        for k in range(N):
            for i in range(6):
                add(row, self.stages[k].Q[i], _CONST, value=1.0)
                lo.append(-F)
                hi.append(F)
                row += 1
        for k in range(1, N + 1):
            for i in range(NS):
                add(row, self.stages[k].s[i], _CONST, value=1.0)
                lo.append(0.0)
                hi.append(inf)
                row += 1
        self.m = row
        self.lo0, self.hi0 = np.array(lo), np.array(hi)
        # the sparse matrix and where each of its CSC entries comes from
        all_r, all_c = np.array(ent_r), np.array(ent_c)
        order = np.lexsort((all_r, all_c))   # CSC: by column, then row
        A = sp.csc_matrix((np.arange(1, len(all_r) + 1, dtype=float)[order], (all_r[order], all_c[order])),
                          shape=(self.m, self.nw))
        A.sort_indices()
        if A.nnz != len(all_r):
            raise RuntimeError("OCP layout: duplicate constraint entries")
        perm = (A.data - 1).astype(np.int64)    # CSC position -> entry number
        self.A_pattern = A
        self._A_kind, self._A_stage, self._A_index = (np.array(v)[perm] for v in (ent_kind, ent_stage, ent_index))
        self._A_value = np.array(ent_value)[perm]
        """Source of each CSC entry: kind, stage, index, and the value of a constant or slack entry."""
        self.lin_rows = np.array(lin_rows)
        """Rows whose entries and bounds come from the stage call (dynamics residuals, stage
        constraints), in the order of :meth:`linearised_values`' bound shifts."""
        self._lin_kind, self._lin_stage, self._lin_index = (np.array(v) for v in (lin_kind, lin_stage, lin_index))

    def _build_scaled_call(self, sym, parts: tuple, backend: str) -> None:
        """The compiled call of :meth:`qp_values`: every stage's linearisation in the QP's scaled
        units, rows scaled by their largest entry, in one output vector; and the index of every
        matrix entry, bound and row scale in it.

        Output: [stage k = 0..N-1's residual rows: Jr entries (scaled), E (6), E lin_r (6)],
        [stage k = 1..N's constraint rows: Jc entries, slack entries (scaled), E (25),
        E (lo + lin_c) (25), E (hi + lin_c) (25)], then the constants (input K: the scaled entries,
        row scales and bounds of the constant rows, computed here once). The units D and the
        bounds are inputs, not constants of the code: other weights, scales and stroke or eps
        back-offs do not compile again (the horizon, dt and the alpha limit are in the code).
        """
        N = self.N
        nnz_r, nnz_c = len(self._Jr_rows), len(self._Jc_rows)
        Jr_rows, Jr_cols, Jc_rows, Jc_cols = (v.tolist() for v in (self._Jr_rows, self._Jr_cols, self._Jc_rows, self._Jc_cols))
        # the constant rows: scaled once, here
        A, D = self.A_pattern, self.D
        rows = A.indices
        cols = np.repeat(np.arange(self.nw), np.diff(A.indptr))
        is_lin = np.zeros(self.m, dtype=bool)
        is_lin[self.lin_rows] = True
        const_pos = np.nonzero(~is_lin[rows])[0]     # CSC positions of the constant rows' entries
        nonlin = np.nonzero(~is_lin)[0]
        row_max = np.zeros(self.m)
        np.maximum.at(row_max, rows[const_pos], np.abs(self._A_value[const_pos] * D[cols[const_pos]]))
        if np.any(row_max[nonlin] == 0):
            raise RuntimeError("OCP layout: a constant row without entries")
        E_const = 1.0 / row_max[nonlin]
        E_row = np.zeros(self.m)
        E_row[nonlin] = E_const
        K = np.concatenate([self._A_value[const_pos] * D[cols[const_pos]] * E_row[rows[const_pos]],
                            E_const, self.lo0[nonlin] * E_const, self.hi0[nonlin] * E_const])
        nk = K.size

        def build() -> ca.Function:
            e = sym()
            z, r, c, Jr, Jc = e["z"], e["r"], e["c"], e["Jr"], e["Jc"]

            def scaled_rows(values, value_rows, n_rows, extra=()):
                """(scaled values, E) of rows with entries ``values`` in ``value_rows`` (and
                ``extra`` (row, value) entries, scaled too)."""
                biggest: list[ca.SX | None] = [None] * n_rows
                for v, i in (*zip(values, value_rows), *[(v, i) for i, v in extra]):
                    biggest[i] = ca.fabs(v) if biggest[i] is None else ca.fmax(biggest[i], ca.fabs(v))
                E = [1.0 / b for b in biggest]
                return [v * E[i] for v, i in zip(values, value_rows)], [v * E[i] for i, v in extra], E

            dz = ca.SX.sym("dz", NZ)
            jr = [Jr.nz[j] * dz[cc] for j, cc in enumerate(Jr_cols)]
            jr_s, _, E_r = scaled_rows(jr, Jr_rows, 6)
            lin_r = ca.mtimes(Jr, z) - r
            res = ca.Function("nmpc_res", [z, dz], [ca.vertcat(*jr_s, *E_r, *[lin_r[i] * E_r[i] for i in range(6)])],
                              {"cse": True})
            pc = ca.SX.sym("pc", 2 * NS + 2 * NC)     # slack units (7), slot scales (7), lower (25), upper (25)
            ds, scale, lo_c, hi_c = pc[0:NS], pc[NS:2 * NS], pc[2 * NS:2 * NS + NC], pc[2 * NS + NC:]
            jc = [Jc.nz[j] * dz[cc] for j, cc in enumerate(Jc_cols)]
            slack = [(ci, sign * scale[sl] * ds[sl]) for ci, terms in enumerate(SLACK_TERMS) for sl, sign in terms]
            jc_s, slack_s, E_c = scaled_rows(jc, Jc_rows, NC, slack)
            lin_c = ca.mtimes(Jc, z[0:12]) - c
            con = ca.Function("nmpc_con", [z, dz, pc], [ca.vertcat(
                *jc_s, *slack_s, *E_c, *[(lo_c[i] + lin_c[i]) * E_c[i] for i in range(NC)],
                *[(hi_c[i] + lin_c[i]) * E_c[i] for i in range(NC)])], {"cse": True})
            Z, DZ = ca.MX.sym("Z", NZ, N + 1), ca.MX.sym("DZ", NZ, N + 1)
            PC, K_in = ca.MX.sym("PC", pc.numel(), N), ca.MX.sym("K", nk)
            R = res.map(N, "serial")(Z[:, 0:N], DZ[:, 0:N])
            C = con.map(N, "serial")(Z[:, 1:], DZ[:, 1:], PC)
            # three outputs, one after another in FastFunction.output_buffer: one gather reaches all
            return ca.Function("nmpc_qp", [Z, DZ, PC, K_in], [R, C, K_in], ["Z", "DZ", "PC", "K"], ["res", "con", "constants"])

        self._eval = FastFunction.cached("nmpc_qp", build, (*parts, N, nk), STAGE_FLAGS, backend)
        self._Z = self._eval.inputs[0].reshape(-1)  # flat, stage k's z at [k * NZ, (k + 1) * NZ)
        DZ = np.where(self.z_index >= 0, D[np.maximum(self.z_index, 0)], 1.0)
        self._eval.inputs[1][:] = DZ.ravel()
        ds = D[self.islack]
        if np.any(ds != ds[0]):
            raise RuntimeError("OCP layout: the slack units differ between stages")
        con_lo, con_hi = (np.array([spec[i] for spec in self.con_spec]) for i in (2, 3))
        self._eval.inputs[2][:] = np.tile(np.concatenate([ds[0], self.slot_scale, con_lo, con_hi]), N)
        self._eval.inputs[3][:] = K
        # where everything is in the output
        L_r, L_c = nnz_r + 12, nnz_c + N_TERMS + 3 * NC
        off_c, off_k = N * L_r, N * (L_r + L_c)
        if self._eval.output_buffer.size != off_k + nk:
            raise RuntimeError("OCP layout: the stage call's output is not [residual rows, constraint rows, constants]")
        kind, k, j = self._A_kind, self._A_stage, self._A_index
        src = np.empty(A.nnz, dtype=np.int64)
        src[kind == _JR] = (k * L_r + j)[kind == _JR]
        src[kind == _JC] = (off_c + (k - 1) * L_c + j)[kind == _JC]
        src[kind == _SLACK] = (off_c + (k - 1) * L_c + nnz_c + j)[kind == _SLACK]
        if not np.array_equal(np.sort(np.nonzero(kind == _CONST)[0]), const_pos):
            raise RuntimeError("OCP layout: constant entries in a linearised row")
        src[const_pos] = off_k + np.arange(len(const_pos))
        self._A_src = src
        n_nl = len(nonlin)
        base = off_k + len(const_pos)
        E_src, l_src, u_src = (np.empty(self.m, dtype=np.int64) for _ in range(3))
        E_src[nonlin], l_src[nonlin], u_src[nonlin] = base + np.arange(n_nl), base + n_nl + np.arange(n_nl), base + 2 * n_nl + np.arange(n_nl)
        lk, ls, li = self._lin_kind, self._lin_stage, self._lin_index
        r_ = lk == _JR
        at = np.where(r_, ls * L_r + nnz_r, off_c + (ls - 1) * L_c + nnz_c + N_TERMS)   # start of the row scales
        n_rows = np.where(r_, 6, NC)
        E_src[self.lin_rows] = at + li
        l_src[self.lin_rows] = at + n_rows + li
        u_src[self.lin_rows] = at + np.where(r_, 1, 2) * n_rows + li   # a residual row: l = u
        self._bounds_src = np.concatenate([l_src, u_src, E_src])   # one gather for all three

    def qp_values(self, w_bar: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Ax, l, u, E): the QP linearised at w_bar in scaled units, from the compiled call.

        The matrix is diag(E) A diag(D) (CSC order of ``A_pattern``, a new array), each row of A D
        divided by its largest |entry| (E = 1 / that); l, u are E lo, E hi (infinite bounds stay
        infinite; the x_0 rows' are 0: the solve sets them). A, lo, hi: :meth:`linearise`. l, u
        and E are views of one new array."""
        self._load_stages(w_bar)
        self._eval()
        out = self._eval.output_buffer
        lue = out.take(self._bounds_src)
        m = self.m
        return out.take(self._A_src), lue[:m], lue[m:2 * m], lue[2 * m:]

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

    def linearise(self, w_bar: np.ndarray, x_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Constraint matrix values (CSC order) and bounds of the QP linearised at w_bar, unscaled."""
        Ax, b = self.linearised_values(w_bar)
        lo, hi = self.lo0.copy(), self.hi0.copy()
        lo[self.lin_rows] += b
        hi[self.lin_rows] += b
        lo[self.rows_init] = x_hat
        hi[self.rows_init] = x_hat
        return Ax, lo, hi

    def linearised_values(self, w_bar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Ax, b) of the QP linearised at w_bar: the constraint matrix values (CSC order of
        ``A_pattern``) and the shift b of the bounds of the rows ``lin_rows`` (their bounds are
        lo0 + b, hi0 + b; the other rows' are lo0, hi0, and x_hat on ``rows_init``).

        Unscaled, from :attr:`stage_linearisation` by CasADi's virtual machine, stage by stage:
        for diagnostics and tests, a path independent of the compiled call the RTI uses."""
        Z = self._stage_points(w_bar)
        nnz_r, nnz_c = len(self._Jr_rows), len(self._Jc_rows)
        Jr_v, Jc_v = np.zeros((self.N + 1, nnz_r)), np.zeros((self.N + 1, nnz_c))
        lin_r, lin_c = np.zeros((self.N + 1, 6)), np.zeros((self.N + 1, NC))
        for k in range(self.N + 1):
            Jr, Jc, r, c = self.stage_linearisation(Z[k])
            Jr_v[k], Jc_v[k] = np.array(Jr.nonzeros()), np.array(Jc.nonzeros())
            Jr_d = np.zeros((6, NZ))
            Jr_d[self._Jr_rows, self._Jr_cols] = Jr_v[k]
            Jc_d = np.zeros((NC, 12))
            Jc_d[self._Jc_rows, self._Jc_cols] = Jc_v[k]
            lin_r[k] = Jr_d @ Z[k] - np.asarray(r).ravel()
            lin_c[k] = Jc_d @ Z[k, 0:12] - np.asarray(c).ravel()
        kind, st, j = self._A_kind, self._A_stage, self._A_index
        Ax = self._A_value.copy()
        for src, values in ((_JR, Jr_v), (_JC, Jc_v)):
            at = kind == src
            Ax[at] = values[st[at], j[at]]
        lk, ls, li = self._lin_kind, self._lin_stage, self._lin_index
        b = np.where(lk == _JR, lin_r[ls, np.minimum(li, 5)], lin_c[ls, li])
        return Ax, b

    def _load_stages(self, w: np.ndarray) -> None:
        """The stage points z_k of w into the compiled call's input (absent entries stay 0)."""
        self._Z[self._z_dst] = w.take(self._z_src)

    def _stage_points(self, w: np.ndarray) -> np.ndarray:
        """The stage points z_k of w as a new (N + 1, NZ) array (absent entries 0), for the
        diagnostic paths evaluated by CasADi's virtual machine."""
        Z = np.zeros((self.N + 1, NZ))
        Z.reshape(-1)[self._z_dst] = w.take(self._z_src)
        return Z

    def stage_residuals(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(r (N+1, 6), c (N+1, 25)) evaluated at w (for diagnostics and tests; stage N's r is
        at a zero dq_next and Q)."""
        Z = self._stage_points(w)
        if self._stage_values_map is None:
            self._stage_values_map = self.stage_values.map(self.N + 1)
        r, c = self._stage_values_map(Z.T)
        return np.asarray(r).T.copy(), np.asarray(c).T.copy()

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
