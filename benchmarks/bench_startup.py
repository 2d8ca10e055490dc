"""Start-up of the command against the import of its two big dependencies, in one run.

    python -m benchmarks.bench_startup [--repeat 9]

Wall time of fresh processes, median of ``--repeat`` runs each, the three commands taking turns
so that a busy machine slows them alike: ``hexapod --help``, ``hexapod analyze --pose 0 0 0.40
0 0 0`` (one run first, not counted, fills the compiled-function cache) and the baseline
``python -c "import numpy, casadi"``. Target: ``--help`` within 1.5x of the baseline.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path


def _hexapod() -> list[str]:
    """The console script beside this interpreter (what a user runs), else the module."""
    script = Path(sys.executable).with_name("hexapod")
    return [str(script)] if script.exists() else [sys.executable, "-m", "hexapod.cli.main"]


def _time(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=9)
    args = ap.parse_args()
    hexapod = _hexapod()
    commands = {
        "import numpy, casadi": [sys.executable, "-c", "import numpy, casadi"],
        "hexapod --help": [*hexapod, "--help"],
        "hexapod analyze --pose": [*hexapod, "analyze", "--pose", "0", "0", "0.40", "0", "0", "0"],
    }
    for cmd in commands.values():
        _time(cmd)  # warm the file cache and the compiled-function cache
    times: dict[str, list[float]] = {k: [] for k in commands}
    for _ in range(args.repeat):
        for name, cmd in commands.items():
            times[name].append(_time(cmd))
    base = statistics.median(times["import numpy, casadi"])
    print(f"start-up, median of {args.repeat} fresh processes each ({' '.join(hexapod)})")
    for name, t in times.items():
        med = statistics.median(t)
        print(f"  {name:<24} {med * 1e3:7.0f} ms  (min {min(t) * 1e3:.0f}, max {max(t) * 1e3:.0f})  {med / base:5.2f}x the import")
    ratio = statistics.median(times["hexapod --help"]) / base
    print(f"  target: --help <= 1.5x the import: {'met' if ratio <= 1.5 else 'NOT met'} ({ratio:.2f}x)")


if __name__ == "__main__":
    main()
