"""The RTI's QP in HPIPM's stage form, solved by HPIPM (the Riccati interior-point method).

:meth:`OCP.qp_values <hexapod.controller.ocp.OCP.qp_values>` gives the QP of one real-time
iteration in scaled units: min 1/2 w'Pw + q'w subject to l <= A w <= u, with the variables
stage by stage, w = [x_0, Q_0, x_1, s_1, Q_1, ..., x_N, s_N]. HPIPM (through
``casadi.conic(..., "hpipm", ...)``) takes the same variables as states x_k and controls
u_k = (s_k, Q_k) (s_N, stage N's, is a control of stage N - 1: CasADi's interface has no
controls at stage N), and needs three things the OCP's layout does
not have:

- explicit dynamics, x_{k+1} = A_k x_k + B_k u_k + c_k, with -I on x_{k+1}. The OCP's 12 rows of
  interval k (the kinematic integration and the implicit dynamics residual) read
  G_k x_{k+1} + F_k z_k = b_k with z_k = (x_k, u_k); G_k (the residual's block on dq_{k+1} is the
  mass matrix over dt) is invertible, so the rows are multiplied by G_k^-1: the same equations.
- a cost without terms between stages. The acceleration term of the cost couples dq_k and
  dq_{k+1}: its cross block x_{k+1}' B_k z_k becomes, with x_{k+1} = Ad_k z_k + c_k, a term of
  stage k (exact on the dynamics, so the QP's solution and objective are unchanged).
- every other row inside one stage. A row that couples z_k and x_{k+1} only (no control of stage
  k + 1) is substituted the same way and becomes a row of stage k.

Rows with a single entry (x_0 = x_hat, the force and slack bounds) become variable bounds. The
classification is read from the pattern of ``OCP.A_pattern``, not from names, so that rows added
to the OCP keep working as long as they fit the stage form; a row that does not raises
ValueError at construction.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import scipy.sparse as sp

__all__ = ["HpipmQP", "HPIPM_OPTIONS"]

HPIPM_OPTIONS = {"mode": "speed", "iter_max": 50, "warm_start": 0}
"""HPIPM's options besides the tolerances (``res_*_max``); ``warm_start`` = 1 starts from the
primal guess given to :meth:`HpipmQP.solve`."""


class HpipmQP:
    """The scaled QP of one OCP in HPIPM's stage form (module docstring), and its solution.

    ``solve(Ax, l, u, q)`` takes what the OSQP path uses (``OCP.qp_values``' Ax, l, u with the
    x_0 rows set, and the scaled cost vector) and returns the scaled solution w~ in the OCP's
    variable order."""

    def __init__(self, ocp, tol: float = 1e-6, options: dict | None = None):
        self.ocp = ocp
        N = self.N = ocp.N
        stages = ocp.stages
        # -- variables: stage k = x_k then u_k = (s_k, Q_k) ---------------------------------------
        xs = [np.asarray(st.x) for st in stages]
        us = [np.concatenate([a for a in (st.s, st.Q) if a is not None]).astype(int) for st in stages]
        # HPIPM (as CasADi interfaces it) has no controls at stage N: s_N joins stage N - 1's
        # controls, and stage N's rows (on x_N and s_N) become rows of stage N - 1 by substitution
        us[N - 1], us[N] = np.concatenate([us[N - 1], us[N]]), us[N][:0]
        order = np.concatenate([np.concatenate([x, u]) for x, u in zip(xs, us)])
        if not np.array_equal(np.sort(order), np.arange(ocp.nw)):
            raise ValueError("HPIPM layout: the stages do not cover the OCP's variables once")
        self.order = order
        """v = w[order]: HPIPM's variable order (the OCP's own when the stages are contiguous)."""
        self.nx = [len(x) for x in xs]
        self.nu = [len(u) for u in us]
        nz = [a + b for a, b in zip(self.nx, self.nu)]
        owner = np.empty(ocp.nw, dtype=int)          # stage of each variable
        is_x = np.zeros(ocp.nw, dtype=bool)
        for k, (x, u) in enumerate(zip(xs, us)):
            owner[x] = owner[u] = k
            is_x[x] = True
        # z_k's place of each variable (x then u) and x_{k+1}'s place
        local = np.empty(ocp.nw, dtype=int)
        for k, (x, u) in enumerate(zip(xs, us)):
            local[x] = np.arange(len(x))
            local[u] = len(x) + np.arange(len(u))
        # -- rows ------------------------------------------------------------------------------
        A = ocp.A_pattern.tocsr()
        A.sort_indices()
        csc_pos = sp.csc_matrix((np.arange(A.nnz, dtype=float) + 1, ocp.A_pattern.indices,
                                 ocp.A_pattern.indptr), shape=A.shape).tocsr()
        csc_pos.sort_indices()
        pos_of = (csc_pos.data - 1).astype(np.int64)   # CSR entry -> CSC position (the order of Ax)
        lo0, hi0 = ocp.lo0, ocp.hi0
        lin = np.zeros(ocp.m, dtype=bool)
        lin[ocp.lin_rows] = True
        self._box_rows, self._box_cols, self._box_pos = [], [], []
        gap_rows: list[list[int]] = [[] for _ in range(N)]
        con_rows: list[list[tuple[int, bool]]] = [[] for _ in range(N + 1)]   # (row, substituted)
        for r in range(ocp.m):
            a, b = A.indptr[r], A.indptr[r + 1]
            cols = A.indices[a:b]
            if b - a == 1 and not lin[r]:
                self._box_rows.append(r)
                self._box_cols.append(int(cols[0]))
                self._box_pos.append(int(pos_of[a]))
                continue
            st = owner[cols]
            k0 = int(st.min())
            u_stages = set(st[~is_x[cols]].tolist())
            nxt = st > k0
            if not nxt.any():
                con_rows[k0].append((r, False))
                continue
            if st.max() != k0 + 1 or (k0 + 1) in u_stages:
                raise ValueError(f"HPIPM layout: row {r} couples stages {sorted(set(st.tolist()))} beyond z_k and x_(k+1)")
            if lo0[r] == hi0[r] and len(gap_rows[k0]) < self.nx[k0 + 1]:
                gap_rows[k0].append(r)
            else:
                con_rows[k0].append((r, True))
        for k in range(N):
            if len(gap_rows[k]) != self.nx[k + 1]:
                raise ValueError(f"HPIPM layout: interval {k} has {len(gap_rows[k])} dynamics rows, "
                                 f"expected {self.nx[k + 1]} (the states of stage {k + 1})")
        self.ng = [len(c) for c in con_rows]
        self._box_rows, self._box_cols, self._box_pos = (np.array(v, dtype=int) for v in
                                                         (self._box_rows, self._box_cols, self._box_pos))
        # -- dense blocks of Ax, by scatter indices ----------------------------------------------
        nzmax = max(nz)
        nxg = self.nx[1]
        if any(n != nxg for n in self.nx[1:]):
            raise ValueError("HPIPM layout: stages 1..N must have the same number of states")
        # gap blocks: (N, nxg, nzmax + nxg): [F_k | G_k]
        self._gap_shape = (N, nxg, nzmax + nxg)
        gi, gsrc = [], []
        for k in range(N):
            for i, r in enumerate(gap_rows[k]):
                a, b = A.indptr[r], A.indptr[r + 1]
                for e in range(a, b):
                    c = A.indices[e]
                    j = local[c] if owner[c] == k else nzmax + local[c]
                    gi.append((k * nxg + i) * (nzmax + nxg) + j)
                    gsrc.append(pos_of[e])
        self._gap_dst, self._gap_src = np.array(gi), np.array(gsrc)
        self._gap_rows = np.array(gap_rows)                     # (N, nxg)
        # constraint rows: dense (n_con_total, nzmax + nxg): [a_z | a_next]
        con_list = [(k, r, s) for k in range(N + 1) for r, s in con_rows[k]]
        self._con_stage = np.array([k for k, _, _ in con_list], dtype=int)
        self._con_rows = np.array([r for _, r, _ in con_list], dtype=int)
        self._con_sub = np.array([s for _, _, s in con_list], dtype=bool)
        ci, csrc = [], []
        for n, (k, r, _) in enumerate(con_list):
            a, b = A.indptr[r], A.indptr[r + 1]
            for e in range(a, b):
                c = A.indices[e]
                j = local[c] if owner[c] == k else nzmax + local[c]
                ci.append(n * (nzmax + nxg) + j)
                csrc.append(pos_of[e])
        self._con_dst, self._con_src = np.array(ci), np.array(csrc)
        self._nzmax, self._nxg = nzmax, nxg
        self._nz = nz
        # -- the cost: stage blocks and the blocks between x_{k+1} and z_k ------------------------
        D = ocp.D
        Pt = sp.csr_matrix(sp.diags(D) @ ocp.P @ sp.diags(D))
        Pd = Pt.toarray()
        zidx = [np.concatenate([x, u]) for x, u in zip(xs, us)]
        self._H0 = [Pd[np.ix_(z, z)] for z in zidx]
        self._B = [Pd[np.ix_(xs[k + 1], zidx[k])] for k in range(N)]   # x_{k+1}' B_k z_k
        # nothing else may couple stages
        coupled = Pt.tocoo()
        ok = (owner[coupled.row] == owner[coupled.col])
        nb = owner[coupled.row] == owner[coupled.col] + 1
        ok |= nb & is_x[coupled.row]
        ok |= (owner[coupled.col] == owner[coupled.row] + 1) & is_x[coupled.col]
        if not np.all(ok | (coupled.data == 0)):
            raise ValueError("HPIPM layout: the cost couples variables beyond z_k and x_(k+1)")
        # -- the HPIPM problem: sparsities ------------------------------------------------------
        nv = ocp.nw
        # offset of each stage in v
        off = np.cumsum([0] + nz)
        self._off = off
        hr, hc = [], []
        for k in range(N + 1):
            ii, jj = np.meshgrid(np.arange(nz[k]), np.arange(nz[k]), indexing="ij")
            hr.append(off[k] + ii.ravel())
            hc.append(off[k] + jj.ravel())
        hr, hc = np.concatenate(hr), np.concatenate(hc)
        Hsp = ca.Sparsity.triplet(nv, nv, hr.tolist(), hc.tolist())
        # rows of HPIPM's A: per interval k, gap rows (dense on z_k, -I on x_{k+1}), then stage k's rows
        ar, ac, row = [], [], 0
        self._hp_row_of_con = np.empty(len(con_list), dtype=int)
        self._hp_gap_row0 = np.empty(N, dtype=int)
        starts = np.r_[0, np.cumsum(self.ng)]
        for k in range(N + 1):
            if k < N:
                self._hp_gap_row0[k] = row
                ii, jj = np.meshgrid(np.arange(nxg), np.arange(nz[k]), indexing="ij")
                ar += (row + ii.ravel()).tolist()
                ac += (off[k] + jj.ravel()).tolist()
                ar += (row + np.arange(nxg)).tolist()
                ac += (off[k + 1] + np.arange(nxg)).tolist()
                row += nxg
            for n in range(starts[k], starts[k + 1]):
                self._hp_row_of_con[n] = row
                ar += [row] * nz[k]
                ac += (off[k] + np.arange(nz[k])).tolist()
                row += 1
        self.na = row
        Asp = ca.Sparsity.triplet(row, nv, ar, ac)
        self._Hsp, self._Asp = Hsp, Asp
        # where each dense block entry goes in the nonzeros (column-major CSC of CasADi)
        self._H_nz = self._nz_index(Hsp, hr, hc)
        self._A_nz = self._nz_index(Asp, np.array(ar), np.array(ac))
        opts = dict(HPIPM_OPTIONS)
        if options:
            opts.update(options)
        for key in ("res_g_max", "res_b_max", "res_d_max", "res_m_max"):
            opts.setdefault(key, tol)
        self.solver = ca.conic("rti_hpipm", "hpipm", {"h": Hsp, "a": Asp},
                               {"N": N, "nx": self.nx, "nu": self.nu, "ng": self.ng, "hpipm": opts,
                                "error_on_fail": False, "print_problem": False, "verbose": False})
        self._gap_I = -np.ones(nxg)
        self._names_in = [self.solver.name_in(i) for i in range(self.solver.n_in())]
        self._zeros_in = [np.zeros(self.solver.nnz_in(i)) for i in range(self.solver.n_in())]
        self.last_status = ""
        self.last_iterations = 0

    @staticmethod
    def _nz_index(spx: ca.Sparsity, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """The place in ``spx``'s nonzeros of each (row, col) entry."""
        m = sp.csc_matrix((np.arange(1, spx.nnz() + 1, dtype=float), spx.row(), spx.colind()),
                          shape=(spx.size1(), spx.size2()))
        return (np.asarray(m[rows, cols]).ravel() - 1).astype(np.int64)

    def qp(self, Ax: np.ndarray, l: np.ndarray, u: np.ndarray, q: np.ndarray) -> dict:
        """The HPIPM QP (CasADi conic arguments h, g, a, lba, uba, lbx, ubx, numpy) of the scaled
        QP with matrix values Ax (CSC order of ``OCP.A_pattern``), bounds l, u and cost vector q."""
        N, nxg, nzmax = self.N, self._nxg, self._nzmax
        M = np.zeros(self._gap_shape)
        M.reshape(-1)[self._gap_dst] = Ax.take(self._gap_src)
        G = M[:, :, nzmax:]
        b = l.take(self._gap_rows)                       # equality rows: l = u
        rhs = np.concatenate([M[:, :, :nzmax], b[:, :, None]], axis=2)
        T = np.linalg.solve(G, rhs)
        Ad = -T[:, :, :nzmax]                           # x_{k+1} = Ad z_k + c
        c = T[:, :, nzmax]
        # constraint rows
        C = np.zeros((len(self._con_rows), nzmax + nxg))
        C.reshape(-1)[self._con_dst] = Ax.take(self._con_src)
        lc, uc = l.take(self._con_rows).copy(), u.take(self._con_rows).copy()
        sub = self._con_sub
        if sub.any():
            ks = self._con_stage[sub]
            an = C[sub, nzmax:]
            C[sub, :nzmax] += np.einsum("ri,rij->rj", an, Ad[ks])
            shift = np.einsum("ri,ri->r", an, c[ks])
            lc[sub] -= shift
            uc[sub] -= shift
        # matrices into HPIPM's A nonzeros
        a_vals = np.empty(self._Asp.nnz())
        parts, g = [], np.empty(self.ocp.nw)
        vi = self.order
        qv = q.take(vi)
        lba, uba = np.empty(self.na), np.empty(self.na)
        h_parts = []
        starts = np.r_[0, np.cumsum(self.ng)]
        for k in range(N + 1):
            nzk = self._nz[k]
            if k < N:
                parts.append(Ad[k, :, :nzk].ravel())
                parts.append(self._gap_I)
                r0 = self._hp_gap_row0[k]
                lba[r0:r0 + nxg] = uba[r0:r0 + nxg] = -c[k]
            n0, n1 = starts[k], starts[k + 1]
            parts.append(C[n0:n1, :nzk].ravel())
            rows = self._hp_row_of_con[n0:n1]
            lba[rows], uba[rows] = lc[n0:n1], uc[n0:n1]
            H = self._H0[k].copy()
            gk = qv[self._off[k]:self._off[k + 1]].copy()
            if k < N:
                Bk = self._B[k]
                AB = Ad[k, :, :nzk].T @ Bk
                H += AB + AB.T
                gk += Bk.T @ c[k]
            h_parts.append(H.ravel())
            g[self._off[k]:self._off[k + 1]] = gk
        a_vals[self._A_nz] = np.concatenate(parts)
        h_vals = np.empty(self._Hsp.nnz())
        h_vals[self._H_nz] = np.concatenate(h_parts)
        # variable bounds from the single-entry rows
        lbx, ubx = np.full(self.ocp.nw, -np.inf), np.full(self.ocp.nw, np.inf)
        a = Ax.take(self._box_pos)
        lo, hi = l.take(self._box_rows) / a, u.take(self._box_rows) / a
        lo, hi = np.where(a > 0, lo, hi), np.where(a > 0, hi, lo)
        inv = np.empty_like(vi)
        inv[vi] = np.arange(len(vi))
        where = inv[self._box_cols]
        np.maximum.at(lbx, where, lo)
        np.minimum.at(ubx, where, hi)
        return {"h": h_vals, "g": g, "a": a_vals, "lba": lba, "uba": uba, "lbx": lbx, "ubx": ubx}

    def solve(self, Ax: np.ndarray, l: np.ndarray, u: np.ndarray, q: np.ndarray,
              guess: np.ndarray | None = None) -> tuple[np.ndarray | None, bool]:
        """(w~, success): the scaled QP's solution in the OCP's variable order (None when HPIPM
        returns nothing finite). ``guess`` (scaled, the OCP's order): HPIPM's starting point
        when it was built with ``warm_start``."""
        return self.solve_qp(self.qp(Ax, l, u, q), guess)

    def solve_qp(self, args: dict, guess: np.ndarray | None = None) -> tuple[np.ndarray | None, bool]:
        """:meth:`solve` of the arguments :meth:`qp` made (the stage form is the part a
        preparation phase could hold; this is the solve alone).

        The call goes through a function buffer over numpy arrays: building CasADi matrices from
        numpy would cost more than the solve. A buffer reused for a second solve returned the
        first solve's solution (CasADi 3.8's HPIPM interface), so each solve takes a new one."""
        f = self.solver
        if guess is not None:
            args = dict(args, x0=guess.take(self.order))
        buffer, run = f.buffer()
        keep = []   # the arrays the buffer points to, alive until the call returns
        for i, name in enumerate(self._names_in):
            v = args.get(name)
            v = self._zeros_in[i] if v is None else np.ascontiguousarray(v, dtype=float)
            keep.append(v)
            buffer.set_arg(i, memoryview(v))
        outs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, o in enumerate(outs):
            buffer.set_res(i, memoryview(o))
        run()
        st = buffer.stats()
        self.last_status = str(st.get("return_status", ""))
        self.last_iterations = int(st.get("iter_count", 0))
        v = outs[0]
        if not math.isfinite(float(v.sum())):
            return None, False
        w = np.empty_like(v)
        w[self.order] = v
        return w, bool(st.get("success", False))
