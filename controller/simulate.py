"""Closed-loop simulation without CAN: plant, drives, estimator, NMPC, ruckig (docs/conventions.md §7).

>>> result = simulate(load_scenario("figure8"), solver="rti")
>>> result.summary["rms_position_error"], result.log.shape
>>> write_outputs(result, Path("out/figure8"))   # log.csv, summary.json, tracking.png, constraints.png, report.html
>>> result, paths = run_simulation(scenario, Path("out/figure8"))   # both: what ``hexapod simulate`` runs

Per 1 kHz drive cycle, the one loop of :mod:`.runtime` over the direct link
(:class:`~hexapod.controller.sim.link.DirectLink`: encoders, the drives' servo, the plant) with
the :class:`ControlLoop` (estimator, NMPC when due, setpoint and feed-forward).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexapod.models import Model
from hexapod.models.fileio import CsvStream, ResultSet
from hexapod.models.figures import run_title

from .loop import ControlLoop, CommandLike
from .report import LOG_INT_COLUMNS, LogSummary, PlotLog, constraints_figure, save_figure, tracking_figure, write_log
from .runtime import Clock, Ending, Recorder, Supervisor, run_cycles
from .scenario import Scenario
from .sim import DriveServo, Plant
from .sim.link import DirectLink

__all__ = ["SimulationResult", "run_simulation", "simulate", "write_outputs"]


@dataclass
class SimulationResult:
    scenario: Scenario
    solver: str
    log: np.ndarray
    """(cycles, len(LOG_COLUMNS)); solve_time is NaN between NMPC steps. A streamed run (its log
    written to a file as it ran): every ``log_stride``-th row only (report.html's rows; the PNGs
    draw ``plot``'s envelope)."""
    summary: dict
    model: Model
    ending: Ending | None = None
    """Why the cycles ended early (Ctrl-C, a solver failure, the plant leaving its model's
    domain; the log ends before that cycle), None when they ran to the end."""
    log_stride: int = 1
    """1: ``log`` holds every row; else the stride of the rows it holds (a streamed run)."""
    plot: PlotLog | None = None
    """A streamed run's plot rows (the PNGs' envelope); None: made from ``log`` when plotted."""

    @property
    def stop(self) -> tuple[float, str] | None:
        """(time, reason) of a run that did not run to its end normally (the controller's
        controlled stop, a failure, an interruption), else None."""
        s = self.summary
        return (s["stop_time"], s["stop_reason"]) if s["stopped"] else None


def simulate(scenario: Scenario, solver: str = "rti", *, duration: float | None = None, backend: str = "auto",
             loop: ControlLoop | None = None, on_cycle: Callable[[int, int, CommandLike], None] | None = None,
             stream: CsvStream | None = None) -> SimulationResult:
    """Run the scenario's closed loop for ``duration`` (default: the scenario's) seconds;
    ``on_cycle(k, cycles, cmd)`` after each cycle. ``stream``: the log's rows are written to it
    as they come, not kept (the result's ``log``: every stride-th row, ``plot``: the rows of the
    PNGs, :class:`~hexapod.controller.report.PlotLog`); the summary is the same either way."""
    machine = scenario.machine
    model = Model(machine, backend=backend)
    q0, _ = scenario.reference(0.0)
    plant = Plant(machine, scenario.plant, rng=np.random.default_rng(scenario.seed), q0=q0, backend=backend)
    theta0 = plant.measure()
    if loop is None:
        loop = ControlLoop(model, scenario, solver, theta0=theta0, backend=backend)
    link = DirectLink(plant, DriveServo(machine.limits, machine.drive_cycle, scenario.servo),
                      loop.nmpc.gravity_compensation(plant.q))
    T = scenario.duration if duration is None else duration
    figures, plot = LogSummary(model), PlotLog()
    clock = Clock(machine.drive_cycle)
    recorder = Recorder(loop, stream=stream, consumers=[figures.add] + ([plot.add] if stream is not None else []))
    run_cycles(loop, link, clock, Supervisor(int(round(T / machine.drive_cycle))), recorder, on_cycle)
    n = recorder.count
    summary = {"duration": float(recorder.t_last - recorder.t_first + loop.cycle) if n else 0.0, "cycles": int(n),
               **figures.result(loop, link.saturations), "wall_time": clock.wall}
    if recorder.ending is not None:
        summary["ending"] = recorder.ending.kind.value
    if recorder.keep:
        return SimulationResult(scenario, solver, recorder.log(), summary, model, recorder.ending)
    return SimulationResult(scenario, solver, plot.log(), summary, model, recorder.ending, log_stride=plot.stride, plot=plot)


def _write_report(rs: ResultSet, result: SimulationResult) -> None:
    """summary.json, the plots and report.html of a run into its result set (the log is written
    already; in a streamed run ``result.log`` holds every stride-th row, ``result.plot`` the
    envelope the PNGs draw)."""
    s = result.summary
    run = dict(duration=s["duration"], detail=s["solver"])
    title = run_title("simulate", s["scenario"], **run) + (
        f"\nrms tracking error: position {s['rms_position_error'] * 1e3:.3f} mm, orientation "
        f"{np.degrees(s['rms_orientation_error']):.3f} deg" if s["cycles"] else "\nno cycles")
    rs.write_json("summary.json", s)
    rows, error = (result.plot or PlotLog.of(result.log, ControlLoop.columns)).envelope()
    save_figure(tracking_figure(rows, title, error=error), rs.path("tracking.png"))
    save_figure(constraints_figure(rows, result.model, run_title("simulate", s["scenario"], **run)
                                   + "\nthe plant's values and the limits they come near (red)"),
                rs.path("constraints.png"))
    from hexapod.viz import write_run_report

    write_run_report(rs.path("report.html"), result.log, ControlLoop.columns, s, result.model)


def write_outputs(result: SimulationResult, out: Path) -> list[Path]:
    """log.csv, summary.json, tracking.png, constraints.png, report.html in ``out`` (one result
    set) of a run held in memory."""
    if result.log_stride != 1:
        raise ValueError("write_outputs: the run's log was streamed (run_simulation writes its files)")
    with ResultSet(out) as rs:
        write_log(rs, "log.csv", ControlLoop.columns, result.log)
        _write_report(rs, result)
    return rs.paths


def run_simulation(scenario: Scenario, out: Path, solver: str = "rti", *, duration: float | None = None,
                   on_cycle: Callable[[int, int, CommandLike], None] | None = None) -> tuple[SimulationResult, list[Path]]:
    """``hexapod simulate``: the run and its files in ``out``, the log streamed into the result
    set's staging folder as the cycles run (a killed run leaves it there, up to its last
    flushed row: docs/outputs.md), the rest written at the end; memory does not grow with the
    duration."""
    with ResultSet(out) as rs:
        stream = rs.stream_csv("log.csv", ControlLoop.columns, int_columns=LOG_INT_COLUMNS)
        result = simulate(scenario, solver, duration=duration, on_cycle=on_cycle, stream=stream)
        _write_report(rs, result)
    return result, rs.paths
