"""NMPC benchmark: RTI (OSQP) against IPOPT on the same OCP, N = 20, in one run.

    python -m benchmarks.mpc [--seconds 3] [--scenario figure8_fast]

Prints, for a shipped scenario (``figure8`` by default; ``figure8_fast`` is the fastest) on the
reference machine: the per-step time of the
real-time iteration (median, p99, max; and its parts: the linearisation with the rows' rescaling,
OSQP's update and solve, OSQP's refactorisation in the preparation; the ADMM iteration counts), the RTI's
feedback and preparation phases (``NMPC.prepare`` between steps) against full steps on the same
inputs, the per-step time of IPOPT to convergence, their ratio, the closed-loop tracking of both, and the
estimator's step time. Every number comes from this run on this machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from hexapod.controller import Estimator, EstimatorSettings, PlantSettings
from hexapod.controller.sim import Plant
from hexapod.controller.runtime import stats
from hexapod.controller.scenario import load_scenario
from hexapod.controller.simulate import simulate


def _stats(xs) -> str:
    s = stats(np.asarray(xs) * 1e3)
    return f"median {s['median']:7.3f} ms  p99 {s['p99']:7.3f} ms  max {s['max']:7.3f} ms"


def preparation_feedback(sc, inputs) -> dict[str, np.ndarray]:
    """Full RTI steps against prepared ones (NMPC.prepare between steps) on the same inputs,
    interleaved step by step so that both see the same machine load."""
    from hexapod.controller.mpc import NMPC
    from hexapod.models import Model

    model = Model(sc.machine)
    full, split = NMPC(model, sc.mpc, "rti"), NMPC(model, sc.mpc, "rti")
    out: dict[str, list[float]] = {"full step": [], "feedback phase": [], "preparation phase": [], "feedback + preparation": []}
    for x_hat, q_ref, dq_ref in inputs:
        out["full step"].append(full.step(x_hat, q_ref, dq_ref).solve_time)
        st = split.step(x_hat, q_ref, dq_ref)
        t = time.perf_counter()
        split.prepare()
        prep = time.perf_counter() - t
        if st.extra.get("prepared"):
            out["feedback phase"].append(st.solve_time)
        out["preparation phase"].append(prep)
    out["feedback + preparation"] = [f + p for f, p in zip(out["feedback phase"], out["preparation phase"][:-1])]
    return {k: np.asarray(v) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0, help="simulated time of each closed loop")
    ap.add_argument("--scenario", default="figure8", help="a shipped scenario or a scenario TOML (default figure8)")
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    print(f"{sc.name}, horizon N = {sc.mpc.horizon}, NMPC at {sc.mpc.rate:g} Hz, {args.seconds:g} s closed loop each")
    simulate(sc, "rti", duration=0.05)  # compile and warm the caches
    res = {}
    parts: dict[str, list[float]] = {"linearise": [], "osqp": [], "refactor": []}
    from hexapod.controller import mpc as mpc_mod

    lin0 = mpc_mod.RTISolver._linearise
    solve0 = mpc_mod.RTISolver.solve
    prepare0 = mpc_mod.RTISolver.prepare

    def prepare(self, *a):
        ok = prepare0(self, *a)
        if ok:
            parts["refactor"].append(self.refactor_time)
        return ok

    def lin(self, *a):
        t = time.perf_counter()
        out = lin0(self, *a)
        parts["linearise"].append(time.perf_counter() - t)
        return out

    iterations: list[int] = []

    def solve(self, *a):
        out = solve0(self, *a)
        parts["osqp"].append(self.qp_time)
        iterations.append(out.iterations)
        return out

    inputs = []
    step0 = mpc_mod.NMPC.step

    def step(self, x_hat, q_ref, dq_ref):
        inputs.append((np.array(x_hat), np.array(q_ref), np.array(dq_ref)))
        return step0(self, x_hat, q_ref, dq_ref)

    mpc_mod.RTISolver._linearise = lin
    mpc_mod.RTISolver.solve = solve
    mpc_mod.RTISolver.prepare = prepare
    mpc_mod.NMPC.step = step
    res["rti"] = simulate(sc, "rti", duration=args.seconds)
    mpc_mod.RTISolver._linearise = lin0
    mpc_mod.RTISolver.solve = solve0
    mpc_mod.RTISolver.prepare = prepare0
    mpc_mod.NMPC.step = step0
    res["ipopt"] = simulate(sc, "ipopt", duration=args.seconds)
    times = {}
    for name, r in res.items():
        st = r.log[:, r.log.shape[1] - 2]
        st = st[np.isfinite(st)]
        times[name] = st
        s = r.summary
        print(f"{name:6s} step: {_stats(st)}   rms position error {s['rms_position_error'] * 1e6:7.2f} um"
              f"  rms orientation error {np.degrees(s['rms_orientation_error']):.4f} deg  fallbacks {s['fallbacks']}")
    print(f"  RTI parts: linearisation {_stats(parts['linearise'])}  (stage call, matrix values, row scaling)")
    print(f"             OSQP update+solve {_stats(parts['osqp'])}  (feedback phase: vectors, warm start, ADMM;"
          " a step without a preparation also refactorises here)")
    print(f"             OSQP refactorisation {_stats(parts['refactor'])}  (preparation phase: the matrix update)")
    counts = np.unique(iterations, return_counts=True)
    print("             ADMM iterations per step (iterations: steps): "
          + ", ".join(f"{int(i)}: {int(c)}" for i, c in zip(*counts)))
    prep = res["rti"].summary["preparation_time"]
    print(f"  RTI preparation phase (ControlLoop, the cycle after each step; the step above is the feedback phase): "
          f"median {prep['median'] * 1e3:7.3f} ms  p99 {prep['p99'] * 1e3:7.3f} ms  max {prep['max'] * 1e3:7.3f} ms")
    full_rti = np.median(times["rti"]) + prep["median"]
    print(f"IPOPT / RTI per-step time (median): {np.median(times['ipopt']) / full_rti:.1f}x counting both RTI phases, "
          f"{np.median(times['ipopt']) / np.median(times['rti']):.1f}x against the feedback phase")
    split = preparation_feedback(sc, inputs)
    print(f"RTI split into its two phases (NMPC.prepare between steps), replaying the {len(inputs)} steps' inputs,"
          f" interleaved with full steps on the same inputs:")
    for name, xs in split.items():
        print(f"  {name:34s} {_stats(xs)}")
    print(f"  feedback / full step (median): {np.median(split['feedback phase']) / np.median(split['full step']):.2f}")
    e_rti, e_ip = res["rti"].summary["rms_position_error"], res["ipopt"].summary["rms_position_error"]
    print(f"closed-loop rms position error RTI / IPOPT: {e_rti / e_ip:.3f}")

    machine = sc.machine
    from hexapod.models import Model

    model = Model(machine)
    plant = Plant(machine, PlantSettings(encoder_noise=2e-7), rng=np.random.default_rng(0))
    est = Estimator(model, EstimatorSettings(), theta0=plant.measure())
    Q = model.num.gravity_compensation(machine.home)["Q"]
    ts = []
    for k in range(3000):
        if k % 500 == 0:   # gravity compensation alone lets the machine drift: restart it at home
            plant.reset(machine.home)
            est.reset(q0=machine.home)
        plant.step(Q)
        th = plant.measure()
        t = time.perf_counter()
        est.step(th, Q)
        ts.append(time.perf_counter() - t)
    print(f"estimator step (compiled EKF): {_stats(ts)}")


if __name__ == "__main__":
    main()
