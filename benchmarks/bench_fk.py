"""Benchmark: forward kinematics per call and per batch, and assembly modes per theta.

Compares, in the same run and on the same slider positions (IK of poses in the reference box):
- the baseline: the forward kinematics the model had before the assembly-mode check, CasADi's
  Newton rootfinder on theta(q) - theta from home, one call per theta (no mode check);
- ``Model.forward_kinematics``: damped Newton on the loop closure with the mode checked;
- ``Model.forward_kinematics_batch``: the same damped Newton for the whole batch at once;
- ``Model.assembly_modes``: every mode found from 512 fixed starts, per theta.

Prints times per theta and ratios to the baseline; the machines here are shared and noisy, so
only the ratios of one run mean much. Usage: ``python -m benchmarks.bench_fk [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from hexapod.models import Model, load_machine  # noqa: E402

from benchmarks.bench_model import reference_poses  # noqa: E402


def best_of(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer thetas (a smoke run)")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    n, n_modes = (20, 2) if args.quick else (200, 10)
    machine = load_machine()
    model = Model(machine)
    poses = reference_poses(n, seed=5)
    thetas = model.num.ik(poses)["theta"]

    q, p = ca.SX.sym("q", 6), ca.SX.sym("theta", 6)
    residual = ca.Function("fk_residual", [q, p], [model.sym.ik(q)[0] - p])
    rootfinder = ca.rootfinder("fk", "newton", residual, {"abstol": 1e-12, "max_iter": 50, "error_on_fail": False})
    home = machine.home

    def baseline():
        for th in thetas:
            rootfinder(home, th)

    def checked():
        for th in thetas:
            model.forward_kinematics(th)

    def batch():
        model.forward_kinematics_batch(thetas)

    checked()  # first use: nothing to build, but warm the caches alike
    out = model.forward_kinematics_batch(thetas)
    err = float(np.max(np.abs(out.q - poses)))
    t_base, t_fk, t_batch = best_of(baseline), best_of(checked), best_of(batch)
    t_modes = best_of(lambda: [model.assembly_modes(th) for th in thetas[:n_modes]], repeat=1) / n_modes
    counts = [len(model.assembly_modes(th)) for th in thetas[:n_modes]]
    print(f"forward kinematics, {n} thetas from poses in the reference box (max |q - pose| = {err:.1e})")
    print(f"  baseline (CasADi rootfinder, no mode check)  {1e6 * t_base / n:9.1f} us per theta   1.00x")
    print(f"  Model.forward_kinematics (checked)           {1e6 * t_fk / n:9.1f} us per theta   {t_fk / t_base:.2f}x")
    print(f"  Model.forward_kinematics_batch               {1e6 * t_batch / n:9.1f} us per theta   {t_batch / t_base:.2f}x")
    print(f"  Model.assembly_modes (512 starts)            {1e3 * t_modes:9.1f} ms per theta   "
          f"{t_modes * n / t_base:.0f}x  (modes found: {sorted(set(counts))})")


if __name__ == "__main__":
    main()
