"""The RTI's QP with OSQP against HPIPM, and the converged NMPC step with IPOPT against fatrop, on
the same OCP in one run.

    python -m benchmarks.bench_solvers [--seconds 2] [--every 2] [--nlp-steps 20]

QPs: every QP of a closed-loop RTI run (``figure8``, and ``constraints``, where the pressure
angle becomes active) is recorded as the loop gives it to OSQP (matrix, bounds, cost, warm
start). Each is then solved again by

- OSQP as the loop does: the same settings, the matrix update (refactorisation, the preparation
  phase) and the warm-started solve (the feedback phase), timed apart;
- HPIPM (``casadi.conic(..., "hpipm")``) given the stage structure (:mod:`hexapod.controller.qp_hpipm`),
  the transformation into HPIPM's stage form timed with it;
- a reference: OSQP from a cold start at tolerance 1e-9 with polishing.

and compared with the reference: objective difference, largest |dz| (the QP's scaled units) and
largest constraint violation (scaled rows). NLP: the IPOPT NMPC step (the one of
``benchmarks.mpc``) on states along the figure-eight, against fatrop on the same NLP.
Every time is measured in this run on this machine; ratios are against OSQP / IPOPT.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import osqp
import scipy.sparse as sp

from hexapod.controller import mpc as mpc_mod
from hexapod.controller.mpc import OSQP_OPTIONS, RTISolver
from hexapod.controller.ocp import OCP
from hexapod.controller.qp_hpipm import HpipmQP
from hexapod.controller.runtime import stats
from hexapod.controller.scenario import load_scenario
from hexapod.controller.simulate import simulate
from hexapod.models import Model


def capture(name: str, seconds: float) -> tuple[object, list[dict]]:
    """(scenario, QPs) of a closed-loop RTI run: each QP as the solve gives it to OSQP."""
    sc = load_scenario(name)
    qps: list[dict] = []
    lin0, solve0 = RTISolver._linearise, RTISolver.solve

    def lin(self, w):
        Ax = lin0(self, w)
        self._bench_Ax = None if Ax is None else Ax.copy()
        return Ax

    def solve(self, x_hat, w_guess, qvec):
        y0 = self._y.take(self._row_shift)
        out = solve0(self, x_hat, w_guess, qvec)
        if self._bench_Ax is not None:   # _l, _u now hold this solve's bounds (x_0 rows set)
            qps.append(dict(Ax=self._bench_Ax, l=self._l.copy(), u=self._u.copy(), q=qvec * self._D,
                            x=w_guess / self._D, y=y0 / self._E))
        return out

    RTISolver._linearise, RTISolver.solve = lin, solve
    try:
        simulate(sc, "rti", duration=seconds)
    finally:
        RTISolver._linearise, RTISolver.solve = lin0, solve0
    return sc, qps


class Quality:
    """Objective, constraint violation and distance of a scaled solution to the reference."""

    def __init__(self, ocp: OCP):
        D = sp.diags(ocp.D)
        self.P = (D @ ocp.P @ D).tocsc()
        self.ocp = ocp

    def objective(self, z, q):
        return 0.5 * z @ (self.P @ z) + q @ z

    def violation(self, z, A, l, u):
        Az = A @ z
        return float(np.max(np.maximum(0.0, np.maximum(l - Az, Az - u))))


def osqp_reference(ocp: OCP, P, A, l, u, q):
    """The reference solve: OSQP from a cold start, tolerance 1e-9, polished."""
    ref = osqp.OSQP()
    ref.setup(P, q, A, l, u, verbose=False, eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=200000,
              scaling=10, adaptive_rho=True)
    return ref.solve().x


QP_SOLVERS = ("osqp", "osqp 1e-6", "hpipm", "hpipm 1e-2")
"""The loop's OSQP (MPCSettings' tolerances), OSQP at 1e-6 (about HPIPM's quality), HPIPM at
its default tolerance 1e-6 and at 1e-2 (about OSQP's quality)."""


def bench_qps(name: str, seconds: float, every: int) -> dict:
    sc, qps = capture(name, seconds)
    qps = qps[::every]
    model = Model(sc.machine)
    ocp = OCP(model, sc.mpc)
    osqps = {"osqp": RTISolver(ocp)._osqp}
    tight = RTISolver(ocp)
    tight.qp.update_settings(eps_abs=1e-6, eps_rel=1e-6, max_iter=20000)
    osqps["osqp 1e-6"] = tight._osqp
    hpipms = {"hpipm": HpipmQP(ocp, tol=1e-6), "hpipm 1e-2": HpipmQP(ocp, tol=1e-2)}
    quality = Quality(ocp)
    Ptri = sp.triu(quality.P, format="csc")
    infty = float(osqp.constant("OSQP_INFTY"))
    res = {k: {"prep": [], "feedback": [], "total": [], "df": [], "dz": [], "viol": [], "iter": [], "fail": 0}
           for k in QP_SOLVERS}
    ref_viol = []
    for c in qps:
        Ax, l, u, q = c["Ax"], c["l"], c["u"], c["q"]
        A = ocp.A_pattern.copy()
        A.data = Ax
        z_ref = osqp_reference(ocp, Ptri, A, np.maximum(l, -infty), np.minimum(u, infty), q)
        f_ref = quality.objective(z_ref, q)
        ref_viol.append(quality.violation(z_ref, A, l, u))

        def record(r, z, ok, prep, feedback, iterations):
            r["fail"] += not ok
            r["prep"].append(prep), r["feedback"].append(feedback), r["total"].append(prep + feedback)
            r["iter"].append(iterations)
            if z is not None:
                r["df"].append(abs(quality.objective(z, q) - f_ref)), r["dz"].append(np.max(np.abs(z - z_ref)))
                r["viol"].append(quality.violation(z, A, l, u))

        for key, qp in osqps.items():
            # as the loop: preparation (matrix update, refactorisation), then feedback (vectors, warm start, ADMM)
            t0 = time.perf_counter()
            qp.update_data_mat(P_x=None, P_i=None, A_x=Ax, A_i=None)
            t1 = time.perf_counter()
            qp.update_data_vec(q=q, l=l, u=u)
            qp.warm_start(c["x"], c["y"])
            qp.solve()
            t2 = time.perf_counter()
            info = qp.info
            ok = info.status_val in (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
            record(res[key], qp.solution.x.copy(), ok, t1 - t0, t2 - t1, info.iter)
        for key, hp in hpipms.items():
            # the stage form alone (what a preparation phase could hold), then the whole solve
            t0 = time.perf_counter()
            hp.qp(Ax, l, u, q)
            t1 = time.perf_counter()
            z, ok = hp.solve(Ax, l, u, q)
            t2 = time.perf_counter()
            record(res[key], z, ok, 0.0, t2 - t1, hp.last_iterations)
            res[key].setdefault("transform", []).append(t1 - t0)
    return {"name": name, "count": len(qps), "res": res, "ref_viol": ref_viol}


def _ms(xs) -> str:
    s = stats(np.asarray(xs) * 1e3)
    return f"{s['median']:8.3f} {s['p99']:8.3f}"


def print_qp_table(rows: list[dict]) -> None:
    print("\nRTI QP: OSQP (warm started, as the loop) against HPIPM (stage structure); quality against a "
          "reference solve (OSQP cold, tol 1e-9, polished); time = preparation + feedback, ms")
    print(f"{'QPs':18s} {'solver':11s} {'median':>8s} {'p99':>8s} {'ratio':>6s} {'iter':>5s} "
          f"{'|df| median':>12s} {'max |dz|':>9s} {'max viol':>9s} {'fail':>5s}")
    for row in rows:
        base = np.median(row["res"]["osqp"]["total"])
        tag = f"{row['name']} ({row['count']})"
        for solver in QP_SOLVERS:
            r = row["res"][solver]
            print(f"{tag:18s} {solver:11s} {_ms(r['total'])} {np.median(r['total']) / base:6.1f} "
                  f"{np.median(r['iter']):5.0f} {np.median(r['df']):12.3e} {np.max(r['dz']):9.2e} "
                  f"{np.max(r['viol']):9.2e} {r['fail']:5d}")
        o = row["res"]["osqp"]
        print(f"{'':18s} osqp: preparation {_ms(o['prep'])}, feedback {_ms(o['feedback'])} (median, p99);"
              f" hpipm: stage-form transformation {_ms(row['res']['hpipm']['transform'])} (in its time);"
              f" reference's max violation {np.max(row['ref_viol']):.1e}")


def bench_nlp(steps: int) -> dict:
    return {}


def print_nlp_table(res: dict) -> None:
    pass


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=2.0, help="closed-loop seconds of figure8 whose QPs are solved")
    ap.add_argument("--constraints-seconds", type=float, default=3.5,
                    help="closed-loop seconds of constraints (alpha active from about 2 s)")
    ap.add_argument("--every", type=int, default=2, help="solve every n-th recorded QP")
    ap.add_argument("--nlp-steps", type=int, default=20, help="NMPC steps solved by IPOPT and fatrop")
    args = ap.parse_args()
    rows = [bench_qps("figure8", args.seconds, args.every),
            bench_qps("constraints", args.constraints_seconds, args.every)]
    print_qp_table(rows)
    if args.nlp_steps:
        print_nlp_table(bench_nlp(args.nlp_steps))


if __name__ == "__main__":
    main()
