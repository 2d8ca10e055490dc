"""Benchmark: poses per second for IK + det(E) + pressure angles on one core.

Compares, in the same run and on the same poses:
- the compiled batch path (CasADi code generation + C compiler, one foreign call per batch),
- the same casadi.Function on CasADi's virtual machine (mapped over chunks),
- a vectorised numpy implementation (batched np.linalg),
- a plain numpy loop, one pose at a time (the paper's literal procedure).

Prints rates and ratios; the machines here are shared and noisy, so only the ratios of one
run are meaningful. Usage: ``python -m benchmarks.bench_model [--quick]`` from the repository root.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from hexapod.models import Model, load_machine  # noqa: E402

from benchmarks.numpy_reference import NumpyManipulator  # noqa: E402


def reference_poses(n: int, seed: int = 0) -> np.ndarray:
    """Poses in the reference box (docs/conventions.md §6)."""
    rng = np.random.default_rng(seed)
    lo = np.array([-0.05, -0.05, 0.36, *np.radians([-8, -8, -8])])
    hi = np.array([0.05, 0.05, 0.44, *np.radians([8, 8, 8])])
    return lo + (hi - lo) * rng.random((n, 6))


def rate(fn, n: int, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller batches (a smoke run)")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    scale = 0.1 if args.quick else 1.0
    machine = load_machine()
    compiled = Model(machine, backend="compiled").numeric("analysis")
    vm = Model(machine, backend="vm").numeric("analysis")
    d = machine.design
    ref = NumpyManipulator(d.l, d.psi_p, d.psi_b, d.R_p, d.R_b)

    n_c, n_vm, n_vec, n_loop = (int(1_000_000 * scale), int(20_000 * scale), int(200_000 * scale), int(5_000 * scale))
    Q = reference_poses(n_c)
    # the four implementations agree on the same poses (sanity check of the benchmark itself)
    k = 1000
    c = compiled(Q[:k])
    th, _, det, al = ref.batch(Q[:k])
    assert np.allclose(c["theta"], th, atol=1e-12) and np.allclose(c["det_E"], det, atol=1e-12)
    assert np.allclose(c["alpha"], al, atol=1e-9)

    results = {
        "compiled batch (CasADi codegen + cc)": rate(lambda: compiled(Q), n_c),
        "CasADi virtual machine (map)": rate(lambda: vm(Q[:n_vm]), n_vm),
        "numpy vectorised": rate(lambda: ref.batch(Q[:n_vec]), n_vec),
        "numpy loop, one pose at a time": rate(lambda: [ref.one(q) for q in Q[:n_loop]], n_loop),
    }
    single = Q[0]
    one_call = rate(lambda: [compiled(single) for _ in range(2000)], 2000)
    base = results["numpy loop, one pose at a time"]
    print(f"IK + det(E) + alpha_i, reference machine, one core ({'quick' if args.quick else 'full'} run)")
    print(f"{'implementation':42s} {'poses/s':>12s} {'vs numpy loop':>14s} {'vs VM':>8s}")
    for name, r in results.items():
        print(f"{name:42s} {r:12.4g} {r / base:13.1f}x {r / results['CasADi virtual machine (map)']:7.1f}x")
    print(f"{'compiled, one pose per call (loop latency)':42s} {one_call:12.4g}   ({1e6 / one_call:.1f} us per call)")
    target = 1e6
    print(f"compiled batch target >= {target:.0e} poses/s/core: {'met' if results['compiled batch (CasADi codegen + cc)'] >= target else 'NOT met'}")


if __name__ == "__main__":
    main()
