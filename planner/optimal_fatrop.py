"""The optimal planner's segment problem in fatrop's stage form: the baseline of
``benchmarks/bench_solvers.py`` against IPOPT (:mod:`hexapod.planner.optimal`).

The same problem as :class:`~hexapod.planner.optimal._SegmentProblem` (minimum T / T_ref plus
the jerk regularisation, rest to rest, jerk-limited, every pose limit at the nodes and the
actuator limits at the interval middles), stage by stage:

- states x_j = (T, q_j, v_j, a_j): the duration is carried from stage to stage (T_{j+1} = T_j),
  so that the gap rows x_{j+1} = (T_j, exact triple-integrator step over T / N) are explicit;
- controls u_j = (jerk_j, W_j) (W_j = E(q_j)^-1 lifted, at the interior nodes); stage N has none;
- path rows of stage j: the interval-middle rows, node j's pose rows, and the actuator jerk at
  both ends of interval j (the end's written with x_{j+1} = step(x_j, u_j));
- the waypoints (q, v, a at rest at both ends) are path equalities of stages 0 and N.

The bounds are the ones :meth:`_SegmentProblem.bounds` gives (read per row group), the initial
guess is :meth:`_SegmentProblem.guess`'s; the block expressions are rebuilt here from the same
helpers (``_step``, ``_theta_derivatives``, ``_lifted_excess``) in the stage order fatrop needs.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .optimal import JERK_REGULARISATION, T_MAX, T_MIN, U_BOUND, _SegmentProblem, _lifted_excess, _step

__all__ = ["FatropSegment"]


class FatropSegment:
    """One segment problem of N intervals for fatrop; ``solve(qa, qb)`` as
    :meth:`_SegmentProblem.solve` (T, jerks (N, 6) SI, status, iterations, success)."""

    def __init__(self, problem: _SegmentProblem, options: dict | None = None):
        self.problem = problem
        model = problem.model
        N = self.N = problem.N
        sv, sa, sj = (float(s) for s in problem.scale)
        der = problem.der_num
        # per-group bounds, as the IPOPT problem has them (the same for every instance)
        self._group_sizes = dict(problem._groups)

        T = ca.SX.sym("T")
        q, v, a = (ca.SX.sym(n, 6) for n in ("q", "v", "a"))
        u, W = ca.SX.sym("u", 6), ca.SX.sym("W", 6, 6)
        x = ca.vertcat(T, q, v, a)
        qn, dqn, ddqn = _step(T / N, q, sv * v, sa * a, sj * u)
        f_step = ca.Function("step", [x, u], [ca.vertcat(T, qn, dqn / sv, ddqn / sa)])
        theta, reach = model.sym.ik(q)
        _, det, e_z = model.sym.wrench(q)
        excess, lift = _lifted_excess(model, q, W)
        d1, d2, r3 = der(q, sv * v, sa * a, ca.SX.zeros(6))
        J = model.sym.jacobian_theta(q)
        jerk = ca.Function("jerk", [x, u], [ca.mtimes(J, u) + r3 / sj])
        pose = ca.Function("pose", [x, W], [ca.vertcat(reach, theta, model.sigma * det, excess, e_z, d1 / sv, d2 / sa,
                                                       ca.vec(lift))])
        qm, dqm, ddqm = _step(T / (2 * N), q, sv * v, sa * a, sj * u)
        d1m, d2m, _ = der(qm, dqm, ddqm, ca.SX.zeros(6))
        middle = ca.Function("middle", [x, u], [ca.vertcat(model.sym.ik(qm)[0], d1m / sv, d2m / sa)])
        self._pose_groups = ("reach", "theta", "sigma_det_E", "alpha_excess", "e_z", "dtheta", "ddtheta", "lift")
        self._middle_groups = ("theta", "dtheta", "ddtheta")

        # -- the NLP, stage by stage (SX: fatrop is given the expanded problem) --------------------
        P = ca.SX.sym("p", 2 + 12)   # T_ref, weight, qa, qb
        qa, qb = P[2:8], P[8:14]
        X = [ca.SX.sym(f"x{j}", 19) for j in range(N + 1)]
        Ujerk = [ca.SX.sym(f"u{j}", 6) for j in range(N)]
        Ws = [None] + [ca.SX.sym(f"W{j}", 36) for j in range(1, N)]
        g, kinds, nx, nu, ng, var = [], [], [], [], [], []
        rest = ca.DM.zeros(12)
        for j in range(N + 1):
            rows: list[tuple[ca.SX, str]] = []
            var.append(X[j])
            nx.append(19)
            if j < N:
                uj = Ujerk[j] if Ws[j] is None else ca.vertcat(Ujerk[j], Ws[j])
                var.append(uj)
                nu.append(uj.numel())
            else:
                nu.append(0)
            if j == 0:
                rows.append((X[0][1:19] - ca.vertcat(qa, rest), "fix"))
                rows.append((jerk(X[0], Ujerk[0]), "dddtheta"))
            if 1 <= j < N:
                rows.append((pose(X[j], ca.reshape(Ws[j], 6, 6)), "pose"))
                rows.append((jerk(X[j], Ujerk[j]), "dddtheta"))
            if j < N:
                rows.append((middle(X[j], Ujerk[j]), "middle"))
                # the actuator jerk at the end of interval j (node j + 1's jerk of the interval before it)
                rows.append((jerk(f_step(X[j], Ujerk[j]), Ujerk[j]), "dddtheta"))
                g.append(X[j + 1] - f_step(X[j], Ujerk[j]))
                kinds.append(("gap", 19))
            if j == N:
                rows.append((X[N][1:19] - ca.vertcat(qb, rest), "fix"))
            path = ca.vertcat(*[r for r, _ in rows])
            g.append(path)
            kinds.extend([(k, r.numel()) for r, k in rows])
            ng.append(path.numel())
        w = ca.vertcat(*var)
        U_all = ca.vertcat(*Ujerk)
        f = X[0][0] / P[0] + P[1] * ca.sumsqr(U_all) / (6 * N)
        self._kinds = kinds
        self._nw = w.numel()
        # where T, the jerks and the lifted W sit in w
        offs = np.cumsum([0] + [n for pair in zip(nx, nu) for n in pair])
        self._x_at = [int(offs[2 * j]) for j in range(N + 1)]
        self._u_at = [int(offs[2 * j + 1]) for j in range(N)]
        opts = {"structure_detection": "manual", "N": N, "nx": nx, "nu": nu, "ng": ng,
                "fatrop": {"print_level": 0, "tol": 1e-8, "max_iter": 500, **(options or {})},
                "print_time": False, "error_on_fail": False}
        self.solver = ca.nlpsol("optimal_segment_fatrop", "fatrop", {"x": w, "p": P, "f": f, "g": ca.vertcat(*g)}, opts)
        self.last_stats: dict = {}

    def _bounds(self, qa: np.ndarray, qb: np.ndarray):
        """(lbx, ubx, lbg, ubg) in the stage form, from the IPOPT problem's bounds."""
        pr = self.problem
        lbx0, ubx0, lbg0, ubg0 = pr.bounds(qa, qb)
        per: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        r = 0
        for name, n in pr._groups:
            per.setdefault(name, (lbg0[r:r + n], ubg0[r:r + n]))
            r += n
        lbg, ubg = [], []
        for kind, n in self._kinds:
            if kind in ("gap", "fix"):
                lo = hi = np.zeros(n)
            elif kind in ("pose", "middle"):
                names = self._pose_groups if kind == "pose" else self._middle_groups
                lo = np.concatenate([per[k][0] for k in names])
                hi = np.concatenate([per[k][1] for k in names])
            else:
                lo, hi = per[kind]
            lbg.append(lo)
            ubg.append(hi)
        lbx, ubx = np.full(self._nw, -np.inf), np.full(self._nw, np.inf)
        lbx[self._x_at[0]], ubx[self._x_at[0]] = T_MIN, T_MAX
        for j in range(self.N):
            lbx[self._u_at[j]:self._u_at[j] + 6] = -U_BOUND
            ubx[self._u_at[j]:self._u_at[j] + 6] = U_BOUND
        return lbx, ubx, np.concatenate(lbg), np.concatenate(ubg)

    def _guess(self, qa: np.ndarray, qb: np.ndarray) -> tuple[np.ndarray, float]:
        """The IPOPT problem's initial guess in the stage form."""
        pr = self.problem
        x0, T_ref = pr.guess(qa, qb)
        N = self.N
        w = np.zeros(self._nw)
        for j in range(N + 1):
            at = self._x_at[j]
            w[at] = x0[0]
            w[at + 1:at + 7] = x0[pr._iq(j)]
            w[at + 7:at + 13] = x0[pr._iv(j)]
            w[at + 13:at + 19] = x0[pr._ia(j)]
        for j in range(N):
            at = self._u_at[j]
            w[at:at + 6] = x0[pr.i_u + 6 * j:pr.i_u + 6 * j + 6]
            if j >= 1:
                w[at + 6:at + 42] = x0[pr.i_w + 36 * (j - 1):pr.i_w + 36 * j]
        return w, T_ref

    def solve(self, qa: np.ndarray, qb: np.ndarray) -> tuple[float, np.ndarray, str, int, bool]:
        lbx, ubx, lbg, ubg = self._bounds(qa, qb)
        w0, T_ref = self._guess(qa, qb)
        sol = self.solver(x0=w0, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg,
                          p=np.r_[T_ref, JERK_REGULARISATION, qa, qb])
        st = self.solver.stats()
        self.last_stats = st
        w = np.asarray(sol["x"]).ravel()
        ok = bool(st.get("success", False)) and bool(np.all(np.isfinite(w)))
        U = np.array([w[self._u_at[j]:self._u_at[j] + 6] for j in range(self.N)]) * self.problem.scale[2]
        status = f"fatrop return_status {st.get('return_status', '')}"
        return float(w[self._x_at[0]]), U, status, int(st.get("iter_count", 0)), ok
