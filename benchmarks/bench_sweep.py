"""Benchmark of the design sweep (ratios measured in one run).

1. Effective rate of the compiled kernel on examples/sweep_small.toml, one core, in-process:
   designs x poses per design / wall time (target >= 5 M poses/s per core).
2. The same designs' criteria by the vectorised numpy baseline (on a subset of designs) and by
   the paper's literal per-pose loop (on a subset of poses): rates and ratios (targets >= 10x
   and >= 100x).
3. Scaling: the same sweep through Dask with 1 and with 2 workers on a study that takes
   >= 20 s with one worker (target >= 1.8x), with the peak RSS of driver and workers for a
   small and a large number of designs (memory is streamed: it must not grow with designs).

Usage: ``python -m benchmarks.bench_sweep [--quick]`` from the repository root.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from benchmarks.sweep_baselines import criteria_literal, criteria_vectorised  # noqa: E402
from hexapod.design import PoseGrid, evaluate_design, load_study, run_sweep, study_from_dict  # noqa: E402
from hexapod.design.study import POSE_AXES  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def kernel_rate(study) -> tuple[float, float]:
    axes = [study.poses[a].values for a in POSE_AXES]
    grid = PoseGrid.from_axes(*axes)
    lim = study.machine.limits
    stroke = (lim.stroke_min, lim.stroke_max)
    evaluate_design(study.design_of(0), grid, stroke, study.eps, study.alpha_max)  # compile / load
    t0 = time.perf_counter()
    for i in range(study.n_designs):
        evaluate_design(study.design_of(i), grid, stroke, study.eps, study.alpha_max)
    dt = time.perf_counter() - t0
    return study.n_designs * grid.n_poses / dt, dt


def baseline_rates(study, n_designs: int, literal_axes) -> tuple[float, float]:
    axes = [study.poses[a].values for a in POSE_AXES]
    lim = study.machine.limits
    stroke = (lim.stroke_min, lim.stroke_max)
    picks = np.linspace(0, study.n_designs - 1, n_designs).astype(int)
    t0 = time.perf_counter()
    for i in picks:
        d = study.design_of(int(i))
        criteria_vectorised((d.l, d.psi_p, d.psi_b, d.R_p, d.R_b), axes, stroke, study.eps, study.alpha_max)
    vec = n_designs * study.n_poses / (time.perf_counter() - t0)
    d = study.design_of(int(picks[len(picks) // 2]))
    n_lit = int(np.prod([len(a) for a in literal_axes]))
    t0 = time.perf_counter()
    criteria_literal((d.l, d.psi_p, d.psi_b, d.R_p, d.R_b), literal_axes, stroke, study.eps, study.alpha_max)
    lit = n_lit * len(study.eps) / (time.perf_counter() - t0)  # the literal loop repeats the grid per eps
    return vec, lit


def _plain_pool(study, workers: int) -> float:
    """The hardware's own scaling: the same tasks in a plain process pool (no Dask), wall seconds."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from hexapod.design.sweep import _chunks, chunk_size, evaluate_chunk, task_spec

    spec = task_spec(study)
    chunks = _chunks(list(range(study.n_designs)), chunk_size(study.n_designs, study.n_poses, workers))
    t0 = time.perf_counter()
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(evaluate_chunk, spec, [(i, *study.design_values(i)) for i in c]) for c in chunks]
        for f in futures:
            f.result()
    return time.perf_counter() - t0


def scaling(count: int, repeats: int) -> None:
    data = {
        "machine": "reference",
        "design": {"l": [0.30, 0.45, count], "psi_p": [10, 40, count], "psi_b": [60, 110, count], "ratio": [0.4, 0.7, count]},
        "poses": {"x": [-0.08, 0.08, 9], "y": [-0.08, 0.08, 9], "z": [0.30, 0.50, 5],
                  "roll": [-15, 15, 5], "pitch": [-15, 15, 5], "yaw": [-15, 15, 5]},
        "criteria": {"eps": [0.0, 0.004]},
    }
    study = study_from_dict(data)
    print(f" {study.n_designs} designs x {study.n_poses} poses; each repeat runs Dask and a plain process pool "
          f"(the hardware's ceiling) with 1 and 2 workers back to back")
    ratios = []
    for rep in range(repeats):
        dask, plain, total = {}, {}, {}
        for workers in (1, 2):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                s = run_sweep(study, Path(tmp), workers=workers, progress=False)
                total[workers] = time.perf_counter() - t0
                dask[workers] = s["wall_time"]
            plain[workers] = _plain_pool(study, workers)
            print(f"  repeat {rep + 1}, {workers} worker(s): Dask {dask[workers]:.1f} s sweeping, "
                  f"{total[workers]:.1f} s with the final files "
                  f"({s['poses_per_second'] / 1e6:.1f} M poses/s), plain pool {plain[workers]:.1f} s; "
                  f"peak RSS driver {s['peak_rss_mb']['driver']:.0f} MB, worker {s['peak_rss_mb']['workers_max']:.0f} MB")
        d, h = dask[1] / dask[2], plain[1] / plain[2]
        ratios.append((d, h))
        print(f"  repeat {rep + 1}: speed-up 2 / 1 workers: Dask {d:.2f}x sweeping (target >= 1.8x), "
              f"{total[1] / total[2]:.2f}x with the final files; plain pool {h:.2f}x; "
              f"Dask reaches {d / h:.0%} of the hardware's scaling")
    if repeats > 1:
        r = np.array(ratios)
        print(f"  over {repeats} repeats: Dask {', '.join(f'{v:.2f}' for v in r[:, 0])}x (median {np.median(r[:, 0]):.2f}x), "
              f"plain pool {', '.join(f'{v:.2f}' for v in r[:, 1])}x (median {np.median(r[:, 1]):.2f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the scaling run")
    parser.add_argument("--scaling-count", type=int, default=9, help="values per design axis in the scaling study")
    parser.add_argument("--repeats", type=int, default=2, help="repeats of the large scaling study")
    args = parser.parse_args()
    study = load_study(ROOT / "examples" / "sweep_small.toml")
    affinity = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    if affinity:
        os.sched_setaffinity(0, {min(affinity)})  # one core for parts 1-2
    rate, dt = kernel_rate(study)
    literal_axes = [np.linspace(-0.08, 0.08, 3), np.linspace(-0.08, 0.08, 3), np.linspace(0.30, 0.50, 5),
                    np.radians(np.linspace(-15, 15, 5)), np.radians(np.linspace(-15, 15, 5)), np.radians(np.linspace(-15, 15, 3))]
    vec, lit = baseline_rates(study, 8, literal_axes)
    print(f"design sweep, examples/sweep_small.toml ({study.n_designs} designs x {study.n_poses} poses, eps {list(study.eps)}), one core")
    print(f"{'implementation':40s} {'poses/s':>12s} {'kernel is':>10s}")
    print(f"{'compiled kernel (hexapod.design)':40s} {rate:12.4g} {'':>10s}   ({dt:.2f} s for the whole study)")
    print(f"{'numpy vectorised (benchmarks/)':40s} {vec:12.4g} {rate / vec:9.1f}x faster")
    print(f"{'paper literal loop (benchmarks/)':40s} {lit:12.4g} {rate / lit:9.1f}x faster")
    print(f"targets: >= 5 M poses/s/core: {'met' if rate >= 5e6 else 'NOT met'}; >= 10x vectorised: "
          f"{'met' if rate / vec >= 10 else 'NOT met'}; >= 100x literal: {'met' if rate / lit >= 100 else 'NOT met'}")
    if affinity:
        os.sched_setaffinity(0, affinity)
    if not args.quick:
        print("scaling through Dask LocalCluster (all cores):")
        scaling(4, 1)
        scaling(args.scaling_count, args.repeats)


if __name__ == "__main__":
    main()
