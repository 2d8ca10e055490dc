"""The NMPC's NLP in fatrop's stage form, solved by fatrop (``casadi.nlpsol(..., "fatrop", ...)``).

The same problem as :meth:`OCP.nlp <hexapod.controller.ocp.OCP.nlp>`, written the way a
structure-exploiting interior-point method takes it: states x_k = (q_k, dq_k), controls
u_k = (s_k, Q_k, a_k) with a_k the pose acceleration over interval k (stage 0 has no slack,
stage N only its slack s_N), and explicit dynamics

    x_{k+1} = (q_k + dt dq_k + dt^2/2 a_k,  dq_k + dt a_k)

which is the OCP's kinematic row (trapezoid at constant acceleration) solved for x_{k+1}. The
implicit dynamics residual r(q_k, dq_k, dq_k + dt a_k, Q_k) = 0 and the stage constraints are
path constraints of their stage; x_0 = x_hat is a path equality of stage 0; the force and slack
bounds are variable bounds. The cost is the OCP's: its acceleration band, which couples dq_k and
dq_{k+1}, is the same sum of (dq_{k+1} - dq_k)^2 written with a_k (stage-local). The solution is
returned in the OCP's variable order w.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .mpc import SolveOutcome

__all__ = ["FatropSolver"]


class FatropSolver:
    """The OCP solved to convergence by fatrop, warm started from the primal guess (the same
    ``solve(x_hat, w_guess, qvec) -> SolveOutcome`` as :class:`~hexapod.controller.mpc.IpoptSolver`)."""

    name = "fatrop"

    def __init__(self, ocp, options: dict | None = None):
        self.ocp = ocp
        s = ocp.settings
        N, dt = ocp.N, ocp.dt
        stages = ocp.stages
        # the band of P: P = diag(P_track) + sum_pairs c (e_u - e_v)(e_u - e_v)'
        B = (ocp.P - sp.diags(ocp.P_track)).tocoo()
        pairs = {}
        for r, c, v in zip(B.row, B.col, B.data):
            if r < c and v != 0.0:
                pairs[(int(r), int(c))] = -float(v)
        rebuilt = sp.csc_matrix((ocp.nw, ocp.nw))
        if pairs:
            rr = [x for (r, c) in pairs for x in (r, c, r, c)]
            cc = [x for (r, c) in pairs for x in (r, c, c, r)]
            vv = [x for v in pairs.values() for x in (v, v, -v, -v)]
            rebuilt = sp.csc_matrix((vv, (rr, cc)), shape=(ocp.nw, ocp.nw))
        if abs(rebuilt - B.tocsc()).max() > 1e-9 * max(1.0, abs(B).max()):
            raise ValueError("fatrop layout: the cost's off-diagonal part is not a sum of velocity differences")
        dq_next = {int(ocp.idq[k][i]): (k, i) for k in range(N) for i in range(6)}
        band_weight = np.zeros((N, 6))
        for (r, c), v in pairs.items():
            lo, hi = min(r, c), max(r, c)
            if lo not in dq_next or dq_next[lo][0] + 1 >= len(ocp.idq) or ocp.idq[dq_next[lo][0] + 1][dq_next[lo][1]] != hi:
                raise ValueError(f"fatrop layout: the cost couples w[{r}] and w[{c}], not dq_k and dq_(k+1)")
            band_weight[dq_next[lo]] += v
        # -- variables, stage by stage ------------------------------------------------------------
        p = ca.MX.sym("p", 12 + ocp.nw)
        x_hat, qvec = p[:12], p[12:]
        X = [ca.MX.sym(f"x{k}", 12) for k in range(N + 1)]
        S = [None] + [ca.MX.sym(f"s{k}", len(stages[k].s)) for k in range(1, N + 1)]
        Qs = [ca.MX.sym(f"Q{k}", 6) for k in range(N)]
        Acc = [ca.MX.sym(f"a{k}", 6) for k in range(N)]
        U = [ca.vertcat(*[v for v in (S[k] if k >= 1 else None, Qs[k] if k < N else None,
                                     Acc[k] if k < N else None) if v is not None]) for k in range(N + 1)]
        v_parts, g, lbg, ubg = [], [], [], []
        nx, nu, ng = [], [], []
        w_of_v: list[tuple[np.ndarray, ca.MX]] = []   # (w indices, the v part they are)
        for k in range(N + 1):
            st = stages[k]
            v_parts += [X[k], U[k]]
            nx.append(12)
            nu.append(U[k].numel())
            w_of_v.append((st.x, X[k]))
            if st.s is not None:
                w_of_v.append((st.s, S[k]))
            if st.Q is not None:
                w_of_v.append((st.Q, Qs[k]))
        v = ca.vertcat(*v_parts)
        # w as an expression of v (a selection)
        w = [None] * ocp.nw
        for idx, part in w_of_v:
            for j, i in enumerate(idx):
                w[int(i)] = part[j]
        if any(e is None for e in w):
            raise ValueError("fatrop layout: a variable of the OCP has no place in the stage form")
        w = ca.vertcat(*w)
        for k in range(N + 1):
            q, dq = X[k][:6], X[k][6:]
            rows, lo, hi = [], [], []
            if k == 0:
                rows.append(X[0] - x_hat)
                lo += [0.0] * 12
                hi += [0.0] * 12
            if k < N:
                z = ca.vertcat(q, dq, dq + dt * Acc[k], Qs[k])
                r, _ = ocp.stage_values(z)
                rows.append(r)
                lo += [0.0] * 6
                hi += [0.0] * 6
            if k >= 1:
                _, c = ocp.stage_values(ca.vertcat(q, dq, ca.MX.zeros(12)))
                for ci, terms, l_, u_ in ocp.con_spec:
                    rows.append(c[ci] + sum(sign * ocp.slot_scale[sl] * S[k][sl] for sl, sign in terms))
                    lo.append(l_)
                    hi.append(u_)
            path = ca.vertcat(*rows) if rows else ca.MX(0, 1)
            if k < N:
                gap = X[k + 1] - ca.vertcat(q + dt * dq + 0.5 * dt**2 * Acc[k], dq + dt * Acc[k])
                # fatrop's order: the gap rows of interval k come first, then stage k's path rows
                g.append(gap)
                lbg += [0.0] * 12
                ubg += [0.0] * 12
            g.append(path)
            lbg += lo
            ubg += hi
            ng.append(path.numel())
        track = ca.DM(ocp.P_track)
        f = 0.5 * ca.dot(track * w, w) + ca.dot(qvec, w)
        for k in range(N):
            f += 0.5 * dt**2 * ca.dot(ca.DM(band_weight[k]) * Acc[k], Acc[k])
        lbx, ubx = [], []
        F = ocp.force_limit
        for k in range(N + 1):
            lbx += [-np.inf] * 12
            ubx += [np.inf] * 12
            if k >= 1:
                lbx += [0.0] * len(stages[k].s)
                ubx += [np.inf] * len(stages[k].s)
            if k < N:
                lbx += [-F] * 6 + [-np.inf] * 6
                ubx += [F] * 6 + [np.inf] * 6
        self._lbx, self._ubx = np.array(lbx), np.array(ubx)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        opts = {"structure_detection": "manual", "N": N, "nx": nx, "nu": nu, "ng": ng,
                "fatrop": {"print_level": 0, "tol": s.ipopt_tol, "max_iter": s.ipopt_max_iter, **(options or {})},
                "print_time": False, "error_on_fail": False, "expand": True}
        self.solver = ca.nlpsol("nmpc_fatrop", "fatrop", {"x": v, "p": p, "f": f, "g": ca.vertcat(*g)}, opts)
        self._v_to_w = ca.Function("v_to_w", [v], [w])
        # w -> v (the accelerations from the velocity differences)
        self._w_index = np.concatenate([np.r_[stages[k].x, *(a for a in (stages[k].s, stages[k].Q) if a is not None),
                                              -np.ones(6 if k < N else 0, dtype=int)] for k in range(N + 1)]).astype(int)
        self._acc_slots = np.nonzero(self._w_index < 0)[0].reshape(N, 6)
        self.last_stats: dict = {}

    def to_v(self, w: np.ndarray) -> np.ndarray:
        """The stage-form point of an OCP point w (a_k = (dq_{k+1} - dq_k) / dt)."""
        ocp = self.ocp
        v = w.take(np.maximum(self._w_index, 0))
        v[self._acc_slots] = (w[ocp.idq[1:]] - w[ocp.idq[:-1]]) / ocp.dt
        return v

    def solve(self, x_hat: np.ndarray, w_guess: np.ndarray, qvec: np.ndarray) -> SolveOutcome:
        sol = self.solver(x0=self.to_v(w_guess), p=np.r_[x_hat, qvec], lbx=self._lbx, ubx=self._ubx,
                          lbg=self._lbg, ubg=self._ubg)
        st = self.solver.stats()
        self.last_stats = st
        it = int(st.get("iter_count", 0))
        w = np.asarray(self._v_to_w(sol["x"])).ravel()
        ok = bool(st.get("success", False)) and bool(np.all(np.isfinite(w)))
        return SolveOutcome(w if ok else None, ok, ok, str(st.get("return_status")), it)

    def reset(self) -> None:
        pass
