"""Benchmark of the planner: validation plus profile of a 60 s trajectory at 1 kHz, one core.

Measures in one run, on the same trajectory (random waypoints in the reference box, chained
rest-to-rest Cartesian segments with dwells, 60 s in all):
- the planner: profile (min-jerk timing, exact stretching, actuator rates) + validation of
  every sample against every limit, all batched through the compiled model (target <= 1 s);
- writing profile.csv (reported apart);
- a plain per-sample loop over the model's numeric functions (one pose per call), on a slice
  of the same samples, as the baseline (target >= 20x per sample).

Usage: ``python -m benchmarks.bench_planner`` from the repository root.
"""

from __future__ import annotations

import math
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from hexapod.models import Model, load_machine  # noqa: E402
from hexapod.planner import Waypoints, plan_waypoints  # noqa: E402
from hexapod.planner.output import profile_csv  # noqa: E402
from hexapod.planner.profile import cartesian_profile  # noqa: E402


def sixty_seconds(model: Model, seed: int = 3) -> Waypoints:
    rng = np.random.default_rng(seed)
    poses, durations, dwells = [model.machine.home], [], [0.0]
    total = 0.0
    while total < 60.0:
        q = model.machine.home + rng.uniform(-1, 1, 6) * [0.04, 0.04, 0.03, *np.radians([6, 6, 6])]
        poses.append(q)
        durations.append(1.5)
        dwells.append(0.5)
        total += 2.0
    return Waypoints(model.machine, 1000.0, np.array(poses), tuple(durations), tuple(dwells))


def per_sample_loop(model: Model, p, n: int) -> float:
    """Validation the plain way: one numeric call per sample and per function."""
    lim = model.machine.limits
    rates, analysis = model.numeric("actuator_rates"), model.numeric("analysis")
    t0 = time.perf_counter()
    bad = 0
    for i in range(n):
        r = rates(p.q[i], p.dq[i], p.ddq[i], p.dddq[i])
        a = analysis(p.q[i])
        bad += int(np.any(np.abs(r["dtheta"]) > lim.velocity) or np.any(np.abs(r["ddtheta"]) > lim.acceleration)
                   or np.any(np.abs(r["dddtheta"]) > lim.jerk) or np.any(a["reach_margin"] <= 0)
                   or np.any(a["theta"] < lim.stroke_min) or np.any(a["theta"] > lim.stroke_max)
                   or model.sigma * a["det_E"] < lim.eps_star or np.any(a["alpha"] > lim.alpha_kp)
                   or np.any(a["e_z"] < lim.e_z_min))
    return (time.perf_counter() - t0) / n


def main() -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    model = Model(load_machine())
    wp = sixty_seconds(model)
    plan_waypoints(model, wp, "cartesian")  # compile / load the functions once
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        plan = plan_waypoints(model, wp, "cartesian")
        best = min(best, time.perf_counter() - t0)
    n = len(plan.profile.t)
    t0 = time.perf_counter()
    text = profile_csv(plan)
    write = time.perf_counter() - t0
    t0 = time.perf_counter()
    cartesian_profile(model, wp)
    profile_only = time.perf_counter() - t0
    loop = per_sample_loop(model, plan.profile, 3000)
    print(f"planner, {plan.profile.duration:.1f} s trajectory at 1 kHz ({n} samples, {len(wp.poses)} waypoints), one core")
    print(f"  profile + validation (batched, compiled): {best:.3f} s   (profile alone {profile_only:.3f} s)   target <= 1 s: {'met' if best <= 1 else 'NOT met'}")
    print(f"  profile.csv formatting: {write:.3f} s ({len(text) / 1e6:.1f} MB)")
    print(f"  per-sample loop over the numeric functions: {loop * 1e6:.1f} us/sample -> {loop * n:.2f} s for the trajectory")
    print(f"  ratio: {loop * n / best:.1f}x   target >= 20x: {'met' if loop * n / best >= 20 else 'NOT met'}")
    print(f"  feasible: {plan.ok} ({len(plan.violations)} violations)")


if __name__ == "__main__":
    main()
