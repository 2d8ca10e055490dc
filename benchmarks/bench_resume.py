"""Benchmark of a sweep's resume bookkeeping: reading the journal and listing the designs left.

Measures in one run, on the same journals (half of the designs finished, two ε per design):
- the journal as it is (:class:`hexapod.design.sweep.Journal`: rows parsed once, the finished
  designs kept as a set while reading, the designs left listed in one pass);
- the bookkeeping before it, re-implemented here as the baseline: the same rows parsed, then
  the finished set rebuilt for every design of the study while listing the designs left
  (quadratic in the number of designs).

No Dask, no kernel: only the driver's work before the first task is sent.

Usage: ``python -m benchmarks.bench_resume`` from the repository root.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from hexapod.design import study_from_dict
from hexapod.design.sweep import JOURNAL_COLUMNS, Journal


def study_of(n_side: int):
    """A study of n_side^2 designs (l x ratio), a minimal pose grid."""
    return study_from_dict({
        "design": {"l": [0.30, 0.45, n_side], "psi_p": [20, 20, 1], "psi_b": [90, 90, 1], "ratio": [0.4, 0.7, n_side]},
        "poses": {a: [0, 0, 1] for a in ("x", "y", "roll", "pitch", "yaw")} | {"z": [0.4, 0.4, 1]},
        "criteria": {"eps": [0.0, 0.004]},
    })


def write_journal(study, path: Path) -> None:
    lines = [",".join(JOURNAL_COLUMNS)]
    for i in range(0, study.n_designs, 2):
        for e in study.eps:
            lines.append(f"{i},0.3,20.0,90.0,0.5,{e!r},{i % 7},0.5,0.01,{study.digest}")
    path.write_text("\n".join(lines) + "\n")


def current(study, path: Path) -> list[int]:
    journal = Journal(path, study)
    journal.load()
    finished = journal.finished()
    return [i for i in range(study.n_designs) if i not in finished]


def baseline(study, path: Path) -> list[int]:
    done: dict[int, dict[float, tuple]] = {}
    for line in path.read_text().splitlines()[1:]:
        cells = line.split(",")
        done.setdefault(int(cells[0]), {})[float(cells[5])] = (int(cells[6]), float(cells[7]), float(cells[8]))

    def finished() -> set[int]:
        return {i for i, per_eps in done.items() if len(per_eps) == len(study.eps)}

    return [i for i in range(study.n_designs) if i not in finished()]


def timed(fn, *args) -> tuple[float, list[int]]:
    t0 = time.perf_counter()
    result = fn(*args)
    return time.perf_counter() - t0, result


def main() -> None:
    print(f"{'designs':>9} {'journal (s)':>12} {'baseline (s)':>13} {'ratio':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for n_side in (40, 70, 100, 316):
            study = study_of(n_side)
            path = Path(tmp) / f"progress-{n_side}.csv"
            write_journal(study, path)
            t_new, todo = timed(current, study, path)
            if study.n_designs <= 10_000:
                t_old, todo_old = timed(baseline, study, path)
                assert todo_old == todo
                print(f"{study.n_designs:>9} {t_new:>12.4f} {t_old:>13.4f} {t_old / t_new:>7.1f}x")
            else:
                print(f"{study.n_designs:>9} {t_new:>12.4f} {'(skipped)':>13} {'':>8}")
            assert todo == list(range(1, study.n_designs, 2))


if __name__ == "__main__":
    main()
