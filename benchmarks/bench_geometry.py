"""Benchmark: the compiled IK + det(E) + pressure angles (``analysis``) on a general geometry
against the symmetric machine, in the same run and on the same poses.

The general machine is the reference machine with every rail tilted (about 5 deg) and its
origin, joint and length moved by millimetres, i.e. what ``[geometry.legs]`` or ``hexapod
calibrate`` produce; its IK is each leg's quadratic along its rail. Prints poses per second and
the ratio. Usage: ``python -m benchmarks.bench_geometry [--quick]``.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from hexapod.models import Geometry, Model, load_machine  # noqa: E402

from benchmarks.bench_model import rate, reference_poses  # noqa: E402


def general_machine(seed: int = 2):
    machine = load_machine()
    g = machine.geometry
    rng = np.random.default_rng(seed)
    u = np.array([0.0, 0.0, 1.0]) + rng.normal(scale=0.08, size=(6, 3))
    geometry = Geometry(a=g.a + rng.normal(scale=1e-3, size=(6, 3)), b=g.b + rng.normal(scale=1e-3, size=(6, 3)),
                        l=g.l + rng.normal(scale=1e-3, size=6), com=g.com, u=u)
    return machine.with_geometry(geometry, name="general")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller batches (a smoke run)")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    n = 100_000 if args.quick else 1_000_000
    symmetric = Model(load_machine(), backend="compiled").numeric("analysis")
    general = Model(general_machine(), backend="compiled").numeric("analysis")
    Q = reference_poses(n)
    symmetric(Q[:10])
    general(Q[:10])
    r_sym, r_gen, r_sym2 = rate(lambda: symmetric(Q), n), rate(lambda: general(Q), n), rate(lambda: symmetric(Q), n)
    r_sym = max(r_sym, r_sym2)  # the symmetric rate measured before and after the general one
    print(f"compiled analysis (IK + det(E) + alpha), {n} poses, one core")
    print(f"  symmetric machine (vertical rails)  {r_sym / 1e6:6.2f} M poses/s   1.00x")
    print(f"  general geometry (tilted rails)     {r_gen / 1e6:6.2f} M poses/s   {r_gen / r_sym:.2f}x")


if __name__ == "__main__":
    main()
