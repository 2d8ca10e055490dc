"""Benchmark of the streamed log: memory against the run's duration, and the write cost per cycle.

Measures in one run:
- peak resident memory of ``simulate figure8`` (each run in its own process, its
  ``ru_maxrss``) for two durations, with the log streamed to disk as the cycles run (what
  ``hexapod simulate`` does: :func:`hexapod.controller.simulate.run_simulation`) and with the
  baseline re-implemented here: the recorder before streaming, every row kept in memory as a
  list of floats and the whole log written at the end (``simulate`` + ``write_outputs``);
- the recorder's cost per cycle on the same synthetic rows (a real log's row, no controller):
  the streamed recorder (rows into a block, CSV written and flushed every 100 rows) against
  the in-memory baseline (a list append per cycle, the CSV text of all rows at the end), both
  including the file's writing; the ratio streamed / in memory.

- peak resident memory of ``hil figure8`` in lockstep (each run in its own process) for two
  durations, streamed as ``hexapod hil`` runs it (:func:`hexapod.hil.report.run_scenario` with
  ``out``: the log, the CAN log, setpoints.csv and drives.csv written as the cycles run, the
  setpoints, targets and drives' history handed to a :class:`~hexapod.hil.trace.HilTrace`, the
  cycle times in bounded :class:`~hexapod.controller.runtime.Samples`) and with the baseline:
  the same run with the histories held in memory for the figures (``run_hil`` without its
  ``trace``, what ``hexapod hil`` did before), the log still streamed.

Usage: ``python -m benchmarks.bench_stream [--durations 10 60 ...] [--cycles 30000] [--skip-simulate]
[--skip-hil]`` from the repository root (the two durations take a few minutes of simulation each
way).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


class ListRecorder:
    """The baseline: the recorder before streaming (rows as lists, the log built at the end)."""

    def __init__(self, loop: Any, setpoints: bool = False, *, stream: Any = None, consumers: Any = (), **_: Any):
        self.loop, self.consumers = loop, list(consumers)
        self.columns = list(loop.columns)
        self.rows: list[list[float]] = []
        self.mpc: list[bool] = []
        self.ending = None
        self.keep, self.count = True, 0
        self.t_first = self.t_last = float("nan")

    def record(self, t: float, plant_q: Any, theta: Any, Q: Any, cmd: Any) -> None:
        self.rows.append(self.loop.log_row(t, plant_q, theta, Q, cmd))
        self.mpc.append(cmd.mpc is not None)
        self.count += 1

    def log(self) -> np.ndarray:
        return np.array(self.rows, dtype=float).reshape(len(self.rows), len(self.columns))

    def finish(self) -> None:
        log = self.log()
        if len(log):
            self.t_first, self.t_last = float(log[0, 0]), float(log[-1, 0])
            for consumer in self.consumers:
                consumer(log, self.columns)


def child(mode: str, duration: float, out: str) -> None:
    """One run in this process; prints its peak resident memory (bytes) and wall time as JSON."""
    from hexapod.controller import simulate as sim
    from hexapod.controller.scenario import load_scenario

    scenario = load_scenario("figure8")
    t0 = time.perf_counter()
    if mode.startswith("hil"):
        from hexapod.hil import report

        if mode == "hil-held":  # the baseline: no trace, so the runner holds every history
            run_hil = report.run_hil

            def held(*args: Any, trace: Any = None, **kwargs: Any) -> Any:
                return run_hil(*args, **kwargs)

            report.run_hil = held
        run = report.run_scenario(scenario, out=Path(out), duration=duration)
        wall = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        print(json.dumps({"peak": peak, "wall": wall, "cycles": run.summary["cycles"]}))
        return
    if mode == "stream":
        result, _ = sim.run_simulation(scenario, Path(out), duration=duration)
    else:
        sim.Recorder = ListRecorder  # the baseline recorder in this process only
        result = sim.simulate(scenario, duration=duration)
        sim.write_outputs(result, Path(out))
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: KiB
    print(json.dumps({"peak": peak, "wall": wall, "cycles": result.summary["cycles"]}))


NAMES = {"memory": "in memory (baseline)", "stream": "streamed", "hil-held": "histories held (baseline)",
         "hil-stream": "streamed"}


def peak_memory(durations: list[float], modes: tuple[str, str] = ("memory", "stream"), what: str = "simulate figure8") -> None:
    print(f"peak resident memory of {what} (one process per run)")
    peaks: dict[str, list[int]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in modes:
            for d in durations:
                out = Path(tmp) / f"{mode}_{d:g}"
                res = subprocess.run([sys.executable, "-m", "benchmarks.bench_stream", "--child", mode, str(d), str(out)],
                                     capture_output=True, text=True, check=True)
                r = json.loads(res.stdout.strip().splitlines()[-1])
                peaks.setdefault(mode, []).append(r["peak"])
                print(f"  {NAMES[mode]:>26}  {d:6g} s  {r['cycles']:7d} cycles  "
                      f"peak {r['peak'] / 2**20:8.1f} MiB  wall {r['wall']:6.1f} s")
    for mode, p in peaks.items():
        for i in range(1, len(durations)):
            print(f"  {NAMES[mode]:>26}: peak at {durations[i]:g} s / at {durations[i - 1]:g} s = {p[i] / p[i - 1]:.3f}, "
                  f"growth {(p[i] - p[i - 1]) / 2**20:.1f} MiB")
    base, new = modes
    print(f"  streamed / baseline at {durations[-1]:g} s: {peaks[new][-1] / peaks[base][-1]:.3f}")


class _Cmd:
    mpc = None


class _RowLoop:
    """A loop stand-in whose every row is one row of a real log (no controller)."""

    def __init__(self, row: list[float], columns: list[str]):
        self.row, self.columns = row, columns

    def log_row(self, t: float, *_: Any) -> list[float]:
        return [t, *self.row[1:]]


def write_cost(cycles: int, repeats: int = 3) -> None:
    from hexapod.controller.loop import LOG_COLUMNS
    from hexapod.controller.report import LOG_INT_COLUMNS, write_log
    from hexapod.controller.runtime import Recorder
    from hexapod.models.fileio import ResultSet

    rng = np.random.default_rng(1)
    row = [float(v) for v in rng.normal(size=len(LOG_COLUMNS)) * 0.1]
    row[LOG_COLUMNS.index("mpc_status")] = 0.0
    loop, cmd = _RowLoop(row, list(LOG_COLUMNS)), _Cmd()
    dt = 0.002

    def memory(out: Path) -> None:
        rec = ListRecorder(loop)
        for k in range(cycles):
            rec.record(k * dt, None, None, None, cmd)
        with ResultSet(out) as rs:
            write_log(rs, "log.csv", LOG_COLUMNS, rec.log())

    def stream(out: Path) -> None:
        with ResultSet(out) as rs:
            rec = Recorder(loop, stream=rs.stream_csv("log.csv", LOG_COLUMNS, int_columns=LOG_INT_COLUMNS))
            for k in range(cycles):
                rec.record(k * dt, None, None, None, cmd)
            rec.finish()

    best: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            for name, fn in (("memory", memory), ("stream", stream)):
                out = Path(tmp) / f"{name}{r}"
                t0 = time.perf_counter()
                fn(out)
                best[name] = min(best.get(name, np.inf), time.perf_counter() - t0)
        same = (Path(tmp) / "memory0" / "log.csv").read_bytes() == (Path(tmp) / "stream0" / "log.csv").read_bytes()
    print(f"recorder and log file per cycle ({cycles} cycles of {len(LOG_COLUMNS)} columns, best of {repeats})")
    for name in ("memory", "stream"):
        print(f"  {'in memory (baseline)' if name == 'memory' else 'streamed':>20}  {best[name] / cycles * 1e6:7.2f} us/cycle")
    print(f"  streamed / in memory: {best['stream'] / best['memory']:.3f}; the same bytes: {same}")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], float(sys.argv[3]), sys.argv[4])
        return
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--durations", type=float, nargs="+", default=[10.0, 60.0], metavar="S",
                   help="two or more durations, s (default 10 60)")
    p.add_argument("--cycles", type=int, default=30000)
    p.add_argument("--skip-simulate", action="store_true", help="only the HIL's memory")
    p.add_argument("--skip-hil", action="store_true", help="only simulate's cost and memory")
    args = p.parse_args()
    if len(args.durations) < 2:
        p.error("--durations: expected at least two")
    if not args.skip_simulate:
        write_cost(args.cycles)
        peak_memory(list(args.durations))
    if not args.skip_hil:
        peak_memory(list(args.durations), ("hil-held", "hil-stream"), "hil figure8, lockstep")


if __name__ == "__main__":
    main()
