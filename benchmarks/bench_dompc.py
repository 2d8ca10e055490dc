"""do-mpc against our NMPC on the same model, OCP and closed loop, side by side.

    python -m benchmarks.bench_dompc [--seconds 0.5] [--dompc both|default|warm] [--no-ipopt] [--expand]

Needs the ``bench`` extra (``pip install -e .[bench]``: do-mpc). In one run, for the ``figure8``
scenario on the reference machine:

1. a do-mpc ``Model`` (continuous; states q (6), dq (6); input Q (6)) whose right-hand side is
   our symbolic pose-space Lagrangian model, ``ddq = model.sym.forward_dynamics(q, dq, Q)``,
   and a do-mpc ``MPC`` with our OCP as far as do-mpc expresses it: horizon N and interval
   1 / rate from ``MPCSettings``; the same tracking, force (deviation from gravity compensation
   at the current state, as ours) and acceleration cost, references as time-varying
   parameters; the same stroke, singularity, pressure-angle, actuator-speed and reach
   constraints with the same back-offs, softened by ``set_nl_cons(..., soft_constraint=True)``
   with our exact penalty per unit of scaled slack; the force bounds. Discretised by do-mpc's
   default orthogonal collocation (Radau, degree 2, one element per interval), the
   constraints checked at every collocation point; solved by IPOPT (MUMPS) with our IPOPT's
   tolerance and iteration limit; do-mpc warm starts from its previous solution (not shifted).
   ``--dompc``: IPOPT's warm-start options as do-mpc leaves them ("default": the previous
   multipliers are passed but IPOPT ignores them), as our IPOPT method sets them ("warm"), or
   one closed loop with each ("both", the default);
2. closed loops of the same length on the same plant (:class:`~hexapod.controller.sim.Plant`,
   the scenario's plant settings, seed 1) with state feedback of the plant's true state at the
   NMPC rate, the command held for the drive cycles of one interval: do-mpc, our RTI, our IPOPT;
3. a table: per-step wall time (median, p99, max: ``make_step`` for do-mpc, ``NMPC.step`` for
   ours), rms / max position error, rms / max orientation error, solver iterations; then the
   solver statuses, the time of the largest position error, the ratios of the median step
   times and how much of do-mpc's step IPOPT spends in CasADi's NLP function calls.

Where do-mpc differs from our OCP (the caveats of the comparison): its stage cost sees (x_k, u_k)
only, so the acceleration term uses ddq at the start of each interval instead of the
interval's mean (dq_{k+1} - dq_k) / dt; its slacks are linear-penalty only (ours add a small
quadratic term) and one per row rather than one per group and stage; its discretisation
(collocation on the explicit forward dynamics, 2 points per interval) is more accurate and
larger than ours (implicit dynamics, constant acceleration per interval). do-mpc's NLP is an MX
graph evaluated by CasADi's virtual machine; ``compile_nlp`` is not used (for this model it
writes ~830 MB of C that gcc did not compile in 17 min). ``--seconds`` is 0.5 by default so the
whole run stays under ~10 min on a 2-core machine (do-mpc with its IPOPT defaults takes ~4 s
per step).

Every controller makes one untimed step at the initial state first (our stage functions are
compiled when the NMPC is built; IPOPT's first solve starts cold), so the timed loops measure
the warm steady state. Every number comes from this run on this machine.
"""

from __future__ import annotations

import argparse
import math
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from hexapod.controller.sim import Plant, PlantError
from hexapod.controller.mpc import NMPC, MPCStatus
from hexapod.controller.scenario import Scenario, load_scenario
from hexapod.models import Model
from hexapod.models.kinematics import angle_between


# -- do-mpc: model and controller ---------------------------------------------------------------
@dataclass
class DoMPC:
    """A do-mpc MPC of our OCP, with the time-varying parameters set from outside each step."""

    mpc: object
    tvp: object
    """The structure ``tvp_fun`` returns (filled by :meth:`set_reference` before each step)."""
    N: int
    n_nlp_x: int
    n_nlp_g: int
    build_time: float
    eval_times: list[tuple[float, float]] = field(default_factory=list)
    """Per step: wall time of IPOPT's calls of the NLP functions (all ``t_wall_nlp_*``), and of
    the Hessian of the Lagrangian alone, s."""

    def set_reference(self, q_ref: np.ndarray, dq_ref: np.ndarray, Q_g: np.ndarray) -> None:
        for k in range(self.N + 1):
            self.tvp["_tvp", k, "q_ref"] = q_ref[k]
            self.tvp["_tvp", k, "dq_ref"] = dq_ref[k]
            self.tvp["_tvp", k, "Q_g"] = Q_g

    def step(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(self.mpc.make_step(x.reshape(-1, 1))).ravel()


def build_dompc(model: Model, sc: Scenario, x0: np.ndarray, Q0: np.ndarray, *, expand: bool = False,
                ipopt_warm: bool = False) -> DoMPC:
    """do-mpc's MPC of our OCP (module docstring). ``expand``: IPOPT on an SX NLP (CasADi's
    ``expand``) instead of do-mpc's default MX graph; ``ipopt_warm``: the warm-start options of
    our IPOPT method (do-mpc passes the previous multipliers, IPOPT ignores them without)."""
    import do_mpc

    t0 = time.perf_counter()
    s, lim = sc.mpc, sc.machine.limits
    N, dt = s.horizon, s.step
    dm = do_mpc.model.Model("continuous", "SX")
    q = dm.set_variable("_x", "q", shape=(6, 1))
    dq = dm.set_variable("_x", "dq", shape=(6, 1))
    Q = dm.set_variable("_u", "Q", shape=(6, 1))
    q_ref = dm.set_variable("_tvp", "q_ref", shape=(6, 1))
    dq_ref = dm.set_variable("_tvp", "dq_ref", shape=(6, 1))
    Q_g = dm.set_variable("_tvp", "Q_g", shape=(6, 1))
    ddq = model.sym.forward_dynamics(q, dq, Q)
    dm.set_rhs("q", dq)
    dm.set_rhs("dq", ddq)

    # cost: our OCP's is 1/2 w^T P w + q^T w, i.e. 1/2 sum((e / scale)^2) per stage
    axis = np.asarray(s.axis_weights, dtype=float)
    wq = ca.DM(axis * np.r_[[1 / s.position_scale**2] * 3, [1 / s.angle_scale**2] * 3])
    wv = ca.DM(axis * np.r_[[1 / s.velocity_scale**2] * 3, [1 / s.rate_scale**2] * 3])
    track = ca.dot(wq, (q - q_ref) ** 2) + ca.dot(wv, (dq - dq_ref) ** 2)
    force = ca.sumsqr((Q - Q_g) / s.force_scale)
    # ours: |(dq_{k+1} - dq_k) / dt|^2 / scale^2; do-mpc's stage cost sees (x_k, u_k) only, so the
    # acceleration at the start of the interval stands in for the interval's mean acceleration
    accel = ca.sumsqr(ddq / s.acceleration_scale)
    dm.set_expression("lterm", 0.5 * (track + force + accel))
    dm.set_expression("mterm", 0.5 * s.terminal_factor * track)

    dm.setup()
    # (after setup: do-mpc's structures hold new symbols; the constraints are built on them)
    q, dq = dm.x["q"], dm.x["dq"]
    # constraint values, as in hexapod.controller.ocp._stage_expressions
    theta, margin = model.sym.ik(q)
    _, det, _ = model.sym.wrench(q)
    _, excess = model.sym.pressure(q)
    alpha_limit = lim.alpha_kp - s.alpha_backoff
    excess = (excess + 1.0) * (math.cos(alpha_limit) / math.cos(lim.alpha_kp)) ** 2 - 1.0
    speed = ca.mtimes(ca.jacobian(theta, q), dq)
    l_legs = np.broadcast_to(np.asarray(sc.machine.geometry.l, dtype=float), (6,))
    margin_min = ca.DM((l_legs * lim.e_z_min) ** 2)
    # each row g <= 0 in units of its group's slack scale, so do-mpc's slack eps (g - eps <= 0,
    # penalty * eps in the cost) has the unit of ours and the same linear penalty
    cons = {
        "stroke_hi": (theta - (lim.stroke_max - s.stroke_backoff)) / s.stroke_slack_scale,
        "stroke_lo": ((lim.stroke_min + s.stroke_backoff) - theta) / s.stroke_slack_scale,
        "eps": ((lim.eps_star + s.eps_backoff) - model.sigma * det) / s.eps_slack_scale,
        "alpha": excess / s.alpha_slack_scale,
        "speed_hi": (speed - lim.velocity) / s.speed_slack_scale,
        "speed_lo": (-lim.velocity - speed) / s.speed_slack_scale,
        "reach": (margin_min - margin) / s.reach_slack_scale,
    }

    mpc = do_mpc.controller.MPC(dm)
    opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0,
            "ipopt.tol": s.ipopt_tol, "ipopt.max_iter": s.ipopt_max_iter}
    if expand:
        opts["expand"] = True
    if ipopt_warm:
        opts.update({"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-3,
                     "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9})
    mpc.set_param(
        n_horizon=N, t_step=dt, n_robust=0, store_full_solution=False,
        state_discretization="collocation", collocation_type="radau", collocation_deg=2, collocation_ni=1,
        nl_cons_check_colloc_points=True,  # every collocation point, so the interval's end x_{k+1} too
        nlpsol_opts=opts,
    )
    mpc.set_objective(lterm=dm.aux["lterm"], mterm=dm.aux["mterm"])
    for name, expr in cons.items():
        mpc.set_nl_cons(name, expr, ub=0.0, soft_constraint=True, penalty_term_cons=s.slack_penalty)
    mpc.bounds["lower", "_u", "Q"] = -lim.force * np.ones(6)
    mpc.bounds["upper", "_u", "Q"] = lim.force * np.ones(6)
    tvp = mpc.get_tvp_template()
    mpc.set_tvp_fun(lambda t_now: tvp)
    mpc.setup()
    mpc.x0 = x0
    mpc.u0 = Q0
    mpc.set_initial_guess()
    return DoMPC(mpc, tvp, N, int(mpc.S.size_in("x0")[0]), int(mpc.S.size_in("lbg")[0]), time.perf_counter() - t0)


# -- the closed loop ------------------------------------------------------------------------------
@dataclass
class LoopResult:
    name: str
    step_times: list[float] = field(default_factory=list)
    pos_err: list[float] = field(default_factory=list)
    ang_err: list[float] = field(default_factory=list)
    failures: int = 0
    """Steps whose solver did not report success (the command is still applied)."""
    iterations: list[int] = field(default_factory=list)
    aborted: str = ""
    eval_times: list[tuple[float, float]] = field(default_factory=list)
    statuses: Counter = field(default_factory=Counter)
    """The solver's status text of each step."""
    t_max_err: float = 0.0
    """Time of the largest position error, s."""


def closed_loop(name: str, sc: Scenario, seconds: float, controller) -> LoopResult:
    """State feedback at the NMPC rate: ``controller(t, x) -> (Q, seconds, ok, iterations)``
    every interval, Q held for the drive cycles of one interval; the tracking error of the
    plant's true pose against the reference at every drive cycle."""
    machine = sc.machine
    dt = sc.mpc.step
    sub = int(round(dt / machine.drive_cycle))
    n = int(round(seconds / dt))
    plant = Plant(machine, sc.plant, rng=np.random.default_rng(1), q0=sc.reference(0.0)[0])
    res = LoopResult(name)
    worst = -1.0
    for k in range(n):
        t = k * dt
        Q, wall, ok, it, status = controller(t, plant.x)
        res.statuses[status] += 1
        res.step_times.append(wall)
        res.failures += not ok
        res.iterations.append(it)
        for j in range(sub):
            q_ref, _ = sc.reference(plant.t)
            q = plant.q
            res.pos_err.append(float(np.linalg.norm(q[:3] - q_ref[:3])))
            if res.pos_err[-1] >= worst:
                worst, res.t_max_err = res.pos_err[-1], plant.t
            res.ang_err.append(float(angle_between(q[3:], q_ref[3:])))
            try:
                plant.step(Q)
            except PlantError as err:
                res.aborted = f"t = {plant.t:.3f} s: {err}"
                return res
    return res


def references(sc: Scenario, t: float) -> tuple[np.ndarray, np.ndarray]:
    N, dt = sc.mpc.horizon, sc.mpc.step
    return sc.reference(t + dt * np.arange(N + 1))


def dompc_controller(dmpc: DoMPC, model: Model, sc: Scenario):
    gc = model.num.gravity_compensation
    F = float(sc.machine.limits.force)

    def ctl(t, x):
        q_ref, dq_ref = references(sc, t)
        # the same force reference as our NMPC: gravity compensation at the current state
        dmpc.set_reference(q_ref, dq_ref, np.clip(np.asarray(gc(x[:6])["Q"]).ravel(), -F, F))
        t0 = time.perf_counter()
        Q = dmpc.step(x)
        wall = time.perf_counter() - t0
        st = dmpc.mpc.solver_stats
        dmpc.eval_times.append((sum(v for k, v in st.items() if k.startswith("t_wall_nlp_")),
                                float(st.get("t_wall_nlp_hess_l", math.nan))))
        return Q, wall, bool(st.get("success", False)), int(st.get("iter_count", 0)), str(st.get("return_status"))

    return ctl


def nmpc_controller(nm: NMPC, sc: Scenario):
    def ctl(t, x):
        q_ref, dq_ref = references(sc, t)
        st = nm.step(x, q_ref, dq_ref)
        return st.Q, st.solve_time, st.status in (MPCStatus.SOLVED, MPCStatus.INACCURATE), st.iterations, f"{st.status.label} ({st.solver_status})"

    return ctl


# -- the table ------------------------------------------------------------------------------------
def _row(r: LoopResult) -> str:
    ts = np.asarray(r.step_times) * 1e3
    pe = np.asarray(r.pos_err) * 1e6
    ae = np.degrees(np.asarray(r.ang_err))
    return (f"{r.name:<22s} {len(ts):5d} {np.median(ts):9.2f} {np.percentile(ts, 99):9.2f} {np.max(ts):9.2f}"
            f" {np.sqrt(np.mean(pe**2)):9.2f} {np.max(pe):9.2f} {np.sqrt(np.mean(ae**2)):8.4f} {np.max(ae):8.4f}"
            f" {np.median(r.iterations):5.0f} {r.failures:5d}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=0.5, help="simulated time of each closed loop (s)")
    ap.add_argument("--no-ipopt", action="store_true", help="skip our IPOPT method")
    ap.add_argument("--expand", action="store_true", help="do-mpc: expand the NLP to SX (CasADi 'expand')")
    ap.add_argument("--dompc", choices=("default", "warm", "both"), default="both",
                    help="do-mpc's IPOPT options: do-mpc's defaults, the warm-start options of our IPOPT "
                         "method, or one closed loop with each (default)")
    args = ap.parse_args()

    with warnings.catch_warnings():  # do-mpc warns at import about its optional features (opcua, torch)
        warnings.simplefilter("ignore")
        import do_mpc
    sc = load_scenario("figure8")
    s = sc.mpc
    model = Model(sc.machine)
    x0 = np.r_[sc.reference(0.0)[0], np.zeros(6)]
    Q0 = np.asarray(model.num.gravity_compensation(x0[:6])["Q"]).ravel()
    print(f"figure8 on '{sc.machine.name}', N = {s.horizon}, interval {s.step * 1e3:g} ms, "
          f"{args.seconds:g} s closed loop each ({int(round(args.seconds * s.rate))} steps), "
          f"state feedback of the plant's true state, command held {int(round(s.step / sc.machine.drive_cycle))} "
          f"drive cycles; do-mpc {do_mpc.__version__}, CasADi {ca.__version__}")

    results = []
    variants = {"default": [False], "warm": [True], "both": [False, True]}[args.dompc]
    for warm in variants:
        with warnings.catch_warnings():  # do-mpc's notes: rterm not set (as ours: none), numpy on DM
            warnings.simplefilter("ignore", UserWarning)
            warnings.simplefilter("ignore", FutureWarning)
            dmpc = build_dompc(model, sc, x0, Q0, expand=args.expand, ipopt_warm=warm)
        name = "do-mpc, our warm start" if warm else "do-mpc, IPOPT defaults"
        print(f"{name}: orthogonal collocation (radau, degree 2, 1 element per interval), IPOPT/MUMPS"
              f"{' (expanded to SX)' if args.expand else ''}; NLP {dmpc.n_nlp_x} variables, "
              f"{dmpc.n_nlp_g} constraints; built in {dmpc.build_time:.1f} s")
        ctl = dompc_controller(dmpc, model, sc)
        t0 = time.perf_counter()
        ctl(0.0, x0)  # warm-up: IPOPT's cold first solve
        print(f"  untimed warm-up step {time.perf_counter() - t0:.2f} s")
        dmpc.eval_times.clear()
        r = closed_loop(name, sc, args.seconds, ctl)
        r.eval_times = list(dmpc.eval_times)
        results.append(r)
    n_dompc = len(results)

    methods = ["rti"] + ([] if args.no_ipopt else ["ipopt"])
    for method in methods:
        t0 = time.perf_counter()
        nm = NMPC(model, s, method)
        ctl = nmpc_controller(nm, sc)
        ctl(0.0, x0)  # warm-up
        print(f"ours {method}: built and warmed up in {time.perf_counter() - t0:.1f} s")
        results.append(closed_loop(f"ours {method.upper()}", sc, args.seconds, ctl))

    print()
    print(f"{'method':<22s} {'steps':>5s} {'med ms':>9s} {'p99 ms':>9s} {'max ms':>9s} {'rms um':>9s} {'max um':>9s}"
          f" {'rms deg':>8s} {'max deg':>8s} {'iter':>5s} {'fail':>5s}")
    for r in results:
        print(_row(r))
        if r.aborted:
            print(f"  aborted: {r.aborted}")
    for r in results:
        print(f"{r.name}: largest position error at t = {r.t_max_err:.3f} s; statuses "
              + ", ".join(f"{k} x{v}" for k, v in r.statuses.most_common()))
    rti = results[n_dompc]
    for r in results[:n_dompc]:
        ev = np.median(np.asarray(r.eval_times), axis=0) * 1e3
        print(f"{r.name} / our RTI per-step time (median): {np.median(r.step_times) / np.median(rti.step_times):.0f}x"
              f"; of a step, IPOPT's NLP function calls take {ev[0]:.0f} ms (median), the Hessian {ev[1]:.0f} ms")
        if len(results) > n_dompc + 1:
            print(f"{r.name} / our IPOPT per-step time (median): "
                  f"{np.median(r.step_times) / np.median(results[n_dompc + 1].step_times):.2f}x")
    print("position error: |xyz - ref| of the plant's true pose at every drive cycle; orientation: rotation "
          "angle between the plant's and the reference's orientation; iter: median solver iterations "
          "per step (RTI: OSQP's); fail: steps without solver success")


if __name__ == "__main__":
    main()
