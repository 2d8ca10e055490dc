"""The RTI's QP with OSQP against HPIPM, and the converged NMPC step with IPOPT against fatrop, on
the same OCP in one run.

    python -m benchmarks.bench_solvers [--seconds 2] [--every 2] [--nlp-seconds 0.2]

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
``benchmarks.mpc``) on the states of an IPOPT closed loop on the figure-eight, against the same
IPOPT on the NLP expanded to SX, and fatrop on its stage form
(:mod:`hexapod.controller.nlp_fatrop`, expanded too); quality against IPOPT at 1e-10.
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


QP_SOLVERS = ("osqp", "osqp 1e-6", "hpipm", "hpipm 1e-2", "hpipm warm", "hpipm warm mu0")
"""The loop's OSQP (MPCSettings' tolerances), OSQP at 1e-6; HPIPM at its tolerance 1e-6 and at
1e-2, from its own start; HPIPM from the loop's guess (``warm_start`` = 1) with its initial
barrier parameter mu0 = 1e2 (its default) and 1e-2."""

HPIPM_CONFIGS = {
    "hpipm": dict(tol=1e-6),
    "hpipm 1e-2": dict(tol=1e-2),
    "hpipm warm": dict(tol=1e-6, options={"warm_start": 1}),
    "hpipm warm mu0": dict(tol=1e-6, options={"warm_start": 1, "mu0": 1e-2}),
}


def bench_qps(name: str, seconds: float, every: int) -> dict:
    sc, qps = capture(name, seconds)
    qps = qps[::every]
    model = Model(sc.machine)
    ocp = OCP(model, sc.mpc)
    osqps = {"osqp": RTISolver(ocp)._osqp}
    tight = RTISolver(ocp)
    tight.qp.update_settings(eps_abs=1e-6, eps_rel=1e-6, max_iter=20000)
    osqps["osqp 1e-6"] = tight._osqp
    hpipms = {key: HpipmQP(ocp, **cfg) for key, cfg in HPIPM_CONFIGS.items()}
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
            # the stage form (from the linearisation: what a preparation phase would hold), then the solve
            t0 = time.perf_counter()
            args = hp.qp(Ax, l, u, q)
            t1 = time.perf_counter()
            z, ok = hp.solve_qp(args, c["x"] if "warm" in key else None)
            t2 = time.perf_counter()
            record(res[key], z, ok, t1 - t0, t2 - t1, hp.last_iterations)
    return {"name": name, "count": len(qps), "res": res, "ref_viol": ref_viol}


def _ms(xs) -> str:
    s = stats(np.asarray(xs) * 1e3)
    return f"{s['median']:8.3f} {s['p99']:8.3f}"


def print_qp_table(rows: list[dict]) -> None:
    print("\nRTI QP: OSQP (warm started, as the loop) against HPIPM (stage structure); quality against a "
          "reference solve (OSQP cold, tol 1e-9, polished); time = preparation + feedback, ms")
    print(f"{'QPs':18s} {'solver':15s} {'median':>8s} {'p99':>8s} {'ratio':>6s} {'iter':>5s} "
          f"{'|df| median':>12s} {'max |dz|':>9s} {'max viol':>9s} {'fail':>5s}")
    for row in rows:
        base = np.median(row["res"]["osqp"]["total"])
        tag = f"{row['name']} ({row['count']})"
        for solver in QP_SOLVERS:
            r = row["res"][solver]
            print(f"{tag:18s} {solver:15s} {_ms(r['total'])} {np.median(r['total']) / base:6.1f} "
                  f"{np.median(r['iter']):5.0f} {np.median(r['df']):12.3e} {np.max(r['dz']):9.2e} "
                  f"{np.max(r['viol']):9.2e} {r['fail']:5d}")
        o, h = row["res"]["osqp"], row["res"]["hpipm warm mu0"]
        print(f"{'':18s} osqp: preparation {_ms(o['prep'])}, feedback {_ms(o['feedback'])};"
              f" hpipm warm mu0: stage form {_ms(h['prep'])}, solve {_ms(h['feedback'])} (median, p99);"
              f" reference's max violation {np.max(row['ref_viol']):.1e}")


def bench_nlp(seconds: float) -> dict:
    """IPOPT (as the loop: warm started with the previous multipliers) against fatrop (primal
    warm start) on the NLPs of an IPOPT closed loop on figure8; reference: IPOPT at tol 1e-10."""
    from hexapod.controller.nlp_fatrop import FatropSolver

    sc = load_scenario("figure8")
    steps: list[tuple] = []
    solve0 = mpc_mod.IpoptSolver.solve

    def solve(self, x_hat, w_guess, qvec):
        steps.append((x_hat.copy(), w_guess.copy(), qvec.copy(),
                      None if self._lam_g is None else (self._lam_g.copy(), self._lam_x.copy())))
        return solve0(self, x_hat, w_guess, qvec)

    mpc_mod.IpoptSolver.solve = solve
    try:
        simulate(sc, "ipopt", duration=seconds)
    finally:
        mpc_mod.IpoptSolver.solve = solve0
    model = Model(sc.machine)
    ocp = OCP(model, sc.mpc)
    ipopt = mpc_mod.IpoptSolver(ocp)
    t = time.perf_counter()
    fatrop = FatropSolver(ocp)
    setup = time.perf_counter() - t
    tight = mpc_mod.IpoptSolver(ocp)
    tight.solver = ca_nlpsol_tight(ocp)
    # IPOPT on the NLP expanded to SX as fatrop's is: what of fatrop's gain is the expansion
    expanded = mpc_mod.IpoptSolver(ocp)
    expanded.solver = ca_nlpsol_tight(ocp, tol=sc.mpc.ipopt_tol, expand=True, name="nmpc_ipopt_expanded")
    res = {k: {"time": [], "df": [], "dw": [], "viol": [], "iter": [], "fail": 0} for k in NLP_SOLVERS}
    for x_hat, w_guess, qvec, lam in steps[1:]:
        ref = tight.solve(x_hat, w_guess, qvec)
        if not ref.ok:
            continue
        f = lambda w: 0.5 * w @ (ocp.P @ w) + qvec @ w  # noqa: E731
        f_ref = f(ref.w)
        for key, solver in (("ipopt", ipopt), ("ipopt SX", expanded), ("fatrop", fatrop)):
            if key.startswith("ipopt"):
                solver._lam_g, solver._lam_x = (None, None) if lam is None else lam
            t0 = time.perf_counter()
            out = solver.solve(x_hat, w_guess, qvec)
            t1 = time.perf_counter()
            r = res[key]
            r["fail"] += not out.ok
            r["time"].append(t1 - t0)
            r["iter"].append(out.iterations)
            if out.ok:
                r["df"].append(abs(f(out.w) - f_ref))
                r["dw"].append(np.max(np.abs((out.w - ref.w) / ocp.D)))
                r["viol"].append(max(ocp.violation(out.w, x_hat).values()))
    return {"count": len(steps) - 1, "res": res, "setup": setup}


NLP_SOLVERS = ("ipopt", "ipopt SX", "fatrop")
"""The loop's IPOPT (MpcSettings' tolerance, multipliers warm started), the same on the NLP
expanded to SX, and fatrop (stage form, expanded, primal warm start)."""


def ca_nlpsol_tight(ocp: OCP, tol: float = 1e-10, expand: bool = False, name: str = "nmpc_ipopt_tight"):
    """IPOPT on the OCP's NLP (by default at tolerance 1e-10: the NLP reference)."""
    import casadi as ca

    nlp = ocp.nlp()
    opts = {"ipopt.tol": tol, "ipopt.max_iter": 500, "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "expand": expand}
    if tol > 1e-10:   # the loop's warm start options (IpoptSolver)
        opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-3, "ipopt.warm_start_bound_push": 1e-9,
                     "ipopt.warm_start_mult_bound_push": 1e-9})
    return ca.nlpsol(name, "ipopt", {k: nlp[k] for k in ("x", "p", "f", "g")}, opts)


def print_nlp_table(row: dict) -> None:
    print(f"\nNMPC step solved to convergence (figure8, {row['count']} steps of an IPOPT closed loop): IPOPT (the loop's "
          "warm start) against fatrop (stage form, primal warm start); quality against IPOPT at tol 1e-10; ms")
    print(f"{'solver':8s} {'median':>9s} {'p99':>9s} {'ratio':>6s} {'iter':>5s} {'|df| median':>12s} "
          f"{'max |dw|':>9s} {'max viol':>9s} {'fail':>5s}")
    base = np.median(row["res"]["ipopt"]["time"])
    for key in NLP_SOLVERS:
        r = row["res"][key]
        print(f"{key:8s} {_ms(r['time'])} {np.median(r['time']) / base:6.2f} {np.median(r['iter']):5.0f} "
              f"{np.median(r['df']):12.3e} {np.max(r['dw']):9.2e} {np.max(r['viol']):9.2e} {r['fail']:5d}")
    print(f"  (|dw| in the QP's scaled units; fatrop's construction, once: {row['setup']:.1f} s)")


def bench_planner(examples: tuple[str, ...], fatrop_tol: float) -> dict:
    """The optimal planner's segments (the waypoints of ``examples``): IPOPT (planner/optimal.py)
    against fatrop on the stage form (planner/optimal_fatrop.py)."""
    import pathlib

    import hexapod.examples
    from hexapod.planner import load_trajectory
    from hexapod.planner.optimal import _segment_problem
    from hexapod.planner.optimal_fatrop import FatropSegment

    model = Model(load_scenario("figure8").machine)
    t = time.perf_counter()
    ipopt = _segment_problem(model, 40)
    build = {"ipopt": time.perf_counter() - t}
    t = time.perf_counter()
    fatrop = FatropSegment(ipopt, options={"tol": fatrop_tol})
    build["fatrop"] = time.perf_counter() - t
    rows = []
    for name in examples:
        wp = load_trajectory(pathlib.Path(hexapod.examples.__file__).parent / f"{name}.toml")
        for k in range(len(wp.poses) - 1):
            qa, qb = wp.poses[k], wp.poses[k + 1]
            row = {"segment": f"{name} {k}"}
            for key, solver in (("ipopt", ipopt), ("fatrop", fatrop)):
                t0 = time.perf_counter()
                T, U, status, iters, ok = solver.solve(qa, qb)
                st = (ipopt.solver if key == "ipopt" else fatrop.solver).stats()
                evals = sum(v for k_, v in st.items() if k_.startswith("t_wall_nlp"))
                row[key] = dict(time=time.perf_counter() - t0, T=T, U=U, status=status, iter=iters, ok=ok, evals=evals)
            rows.append(row)
    return {"rows": rows, "build": build, "tol": fatrop_tol}


def print_planner_table(res: dict) -> None:
    print(f"\nOptimal planner, one segment problem (N = 40): IPOPT (block derivatives, planner/optimal.py) against "
          f"fatrop (stage form, tol {res['tol']:g}); build: IPOPT {res['build']['ipopt']:.1f} s, fatrop "
          f"{res['build']['fatrop']:.1f} s")
    print(f"{'segment':18s} {'solver':7s} {'time s':>7s} {'ratio':>6s} {'iter':>5s} {'derivatives s':>13s} "
          f"{'T* s':>10s} {'dT* s':>9s} {'max|dU|/max|U|':>14s}  status")
    for row in res["rows"]:
        ip = row["ipopt"]
        for key in ("ipopt", "fatrop"):
            r = row[key]
            dU = np.max(np.abs(r["U"] - ip["U"])) / max(np.max(np.abs(ip["U"])), 1e-12)
            print(f"{row['segment']:18s} {key:7s} {r['time']:7.2f} {r['time'] / ip['time']:6.2f} {r['iter']:5d} "
                  f"{r['evals']:13.2f} {r['T']:10.6f} {r['T'] - ip['T']:9.2e} {dU:14.2e}  {r['status']}"
                  f"{'' if r['ok'] else ' (failed)'}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=2.0, help="closed-loop seconds of figure8 whose QPs are solved")
    ap.add_argument("--constraints-seconds", type=float, default=3.5,
                    help="closed-loop seconds of constraints (alpha active from about 2 s)")
    ap.add_argument("--every", type=int, default=2, help="solve every n-th recorded QP")
    ap.add_argument("--nlp-seconds", type=float, default=0.2, help="closed-loop seconds of IPOPT on figure8 whose NLPs are solved")
    ap.add_argument("--planner", nargs="*", default=["plan_optimal"],
                    help="example trajectories whose segments the optimal planner solves (none: skip)")
    ap.add_argument("--planner-fatrop-tol", type=float, default=1e-6, help="fatrop's tolerance on the planner problem")
    args = ap.parse_args()
    rows = [bench_qps("figure8", args.seconds, args.every),
            bench_qps("constraints", args.constraints_seconds, args.every)]
    print_qp_table(rows)
    if args.nlp_seconds > 0:
        print_nlp_table(bench_nlp(args.nlp_seconds))
    if args.planner:
        print_planner_table(bench_planner(tuple(args.planner), args.planner_fatrop_tol))


if __name__ == "__main__":
    main()
