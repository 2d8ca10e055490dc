"""The report of a HIL run: ``can.log``, ``loop.csv``, ``setpoints.csv``, ``drives.csv``, ``summary.json``,
``tracking.png``, ``hil.png``, ``report.html``;
and :func:`run_scenario`, which assembles the run of a scenario (what ``hexapod hil`` runs).

>>> run = run_scenario(load_scenario("figure8"), HilSettings(), out=Path("out/hil"), duration=3.0)
>>> run.result.events, run.summary["rms_position_error"], run.paths

With ``out``, :func:`run_scenario` writes the run's files as one
:class:`~hexapod.models.fileio.ResultSet`: the python-can writer (the format by the suffix of
``can_log``: ``.log`` candump, ``.asc``, ``.blf``), ``loop.csv``, ``setpoints.csv`` and
``drives.csv`` (:mod:`.trace`) are written into it during the run (streamed: their rows are not
kept; the summary's figures are gathered as they come,
:class:`~hexapod.controller.report.LogSummary` and :class:`~.trace.HilTrace`, the plots get an
envelope of the rows, :class:`~hexapod.models.figures.Envelope`), the other files after it. A run that fails leaves none of its files behind (earlier runs' files stay).

The summary (its keys: docs/hil.md) has the frames, events, timing, bus load, stop and
setpoint figures of the run, and those of ``hexapod simulate``
(:func:`hexapod.controller.report.summarise`) over the requested duration (the controlled stop
after it is not tracking).
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
import numpy as np

from hexapod.controller.loop import ControlLoop, LoopLike
from hexapod.controller.report import LOG_INT_COLUMNS, LogSummary, PlotLog, save_figure, subplots, tracking_figure
from hexapod.controller.scenario import Scenario, TabulatedReference
from hexapod.controller.sim import Plant
from hexapod.models import Machine, Model
from hexapod.models.exceptions import InputError
from hexapod.models.figures import finish, limit_lines, run_title
from hexapod.models.fileio import ResultSet, plain

from .exceptions import HilError, RunFailed
from .faults import Fault
from .runner import HilResult, run_hil, start_pose_check
from .settings import HilSettings
from .trace import (DRIVE_COLUMNS, DRIVE_INT_COLUMNS, SETPOINT_COLUMNS, SETPOINT_INT_COLUMNS, HilTrace,
                    setpoint_extremes)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["CAN_LOG_SUFFIXES", "HilRun", "check_can_log", "check_fault_times", "run_scenario", "setpoint_figures", "summary_of"]

CAN_LOG_SUFFIXES = (".log", ".asc", ".blf")


def check_can_log(can_log: str, what: str = "can log") -> None:
    """A CAN log file name with a suffix python-can writes (InputError otherwise)."""
    if Path(can_log).suffix not in CAN_LOG_SUFFIXES or Path(can_log).name != can_log:
        raise InputError(f"{what} {can_log!r}: expected a file name ending in {', '.join(CAN_LOG_SUFFIXES)}")


def check_fault_times(faults: Sequence[Fault], duration: float) -> None:
    """Every fault acts before the end of the run (InputError otherwise)."""
    for f in faults:
        if f.at >= duration:
            raise InputError(f"--fault {f.describe()}: at = {f.at:g} s is not before the end of the run "
                             f"({duration:g} s): the fault would never act")


def summary_of(result: HilResult, model: Model, loop: LoopLike, extra: dict[str, Any] | None = None,
               figures: LogSummary | None = None) -> dict[str, Any]:
    """The summary.json of a run; ``figures``: those of its log gathered during the run (a
    streamed run's), else they are computed from ``result.log``."""
    s, machine = result.settings, model.machine
    if figures is None:  # tracking over the requested run, not the stop after it
        figures = LogSummary(model, until=result.duration)
        figures.add(result.log, result.columns)
    if result.trace is not None:  # gathered as the cycles ran
        saturations = result.trace.saturations
    else:
        force = result.plant["force"] if result.plant else np.zeros((0, 6))
        saturations = int(np.sum(np.any(np.abs(force.reshape(-1, 6)) >= machine.limits.force, axis=1)))
    return plain({
        "mode": result.mode, "interface": s.interface, "drives": s.drives, "node_ids": list(s.node_ids),
        "drive_cycle": machine.drive_cycle, "cycles": result.cycles, "duration": result.cycles * machine.drive_cycle,
        "wall_time": result.wall_time, "faults": [f.describe() for f in result.faults],
        "frames": result.frames, "events": [e.as_dict() for e in result.events],
        "event_counts": dict(Counter(e.kind for e in result.events)),
        "timing": result.timing, "bus_load": result.bus_load, "stop": result.stop,
        "setup": result.extra.get("setup", {}),
        "setpoints": setpoint_figures(result, machine), **figures.result(loop, saturations), **(extra or {}),
        **({"ending": result.ending.kind.value} if result.ending is not None else {})})


@dataclasses.dataclass
class HilRun:
    """What :func:`run_scenario` did."""

    result: HilResult
    summary: dict[str, Any]
    paths: list[Path]
    """The files written (none without ``out``)."""
    loop: LoopLike
    wall: float
    """Wall time of the run: the plant, the NMPC worker's start, the set-up and the cycles, s."""


def run_scenario(scenario: Scenario, settings: HilSettings | None = None, *, out: Path | None = None, solver: str = "rti",
                 duration: float | None = None, realtime: bool = False, nmpc_worker: bool | None = None,
                 faults: Sequence[Fault] = (), can_log: str = "can.log", model: Model | None = None,
                 make_loop: Callable[[np.ndarray], LoopLike] | None = None, spread: bool | None = None,
                 worker_cpu: int | None = None, **run_kwargs: Any) -> HilRun:
    """The HIL run of a scenario: its plant (simulated drives), the NMPC in process or in a worker
    (``nmpc_worker``; default: in real time only), the :class:`ControlLoop` (``spread``: default in
    real time), :func:`run_hil`, the summary and, with ``out``, the report's files (module
    docstring). ``make_loop(theta0)``: another controller instead (no NMPC worker).
    ``run_kwargs`` go to :func:`run_hil` (``cpu``, ``rt_priority``, ``on_cycle``, ...)."""
    t0 = time.perf_counter()
    if out is not None:
        check_can_log(can_log)
    settings = HilSettings() if settings is None else settings
    machine = scenario.machine
    model = Model(machine) if model is None else model
    duration = scenario.duration if duration is None else duration
    check_fault_times(faults, duration)
    use_worker = make_loop is None and (realtime if nmpc_worker is None else nmpc_worker)
    plant = None
    if settings.drives == "simulated":
        q0, _ = scenario.reference(0.0)
        plant = Plant(machine, scenario.plant, rng=np.random.default_rng(scenario.seed), q0=q0)
    if use_worker:
        scenario, worker = _nmpc_worker(scenario, model, solver, realtime, duration, worker_cpu)
    loops: list[LoopLike] = []

    def make(theta0: np.ndarray) -> LoopLike:
        if make_loop is not None:
            loops.append(make_loop(theta0))
            return loops[-1]
        loops.append(ControlLoop(model, scenario, solver, theta0=theta0, nmpc=worker if use_worker else None,
                                 spread=realtime if spread is None else spread))
        if use_worker and realtime:
            worker.prime(loops[-1].estimator.x, *loops[-1].references(0.0))
        return loops[-1]

    rs = None if out is None else ResultSet(out)
    figures, plot = LogSummary(model, until=duration), PlotLog(until=duration)
    with rs or contextlib.nullcontext():
        if rs is not None:
            run_kwargs["can_writer"] = can.Logger(str(rs.path(can_log)))
            run_kwargs["log_stream"] = lambda columns: rs.stream_csv("loop.csv", columns, int_columns=LOG_INT_COLUMNS)
            run_kwargs["consumers"] = [figures.add, plot.add]
            run_kwargs["trace"] = HilTrace(
                machine, setpoints=rs.stream_csv("setpoints.csv", SETPOINT_COLUMNS, int_columns=SETPOINT_INT_COLUMNS),
                drives=(rs.stream_csv("drives.csv", DRIVE_COLUMNS, int_columns=DRIVE_INT_COLUMNS)
                        if settings.drives == "simulated" else None))
        try:
            run_kwargs.setdefault("check_start", start_pose_check(model))
            result = run_hil(machine, make, settings, duration=duration, plant=plant, faults=faults, realtime=realtime, **run_kwargs)
        except HilError as err:  # set-up failed (a drive, the bus): the run's files all the same
            if rs is None:
                raise
            run_kwargs["can_writer"].stop()  # the frames up to the failure
            rs.write_json("summary.json", failure_summary(err, scenario, settings, machine, realtime, solver))
            raise RunFailed(err, rs.commit()) from err
        finally:
            if rs is not None:
                run_kwargs["can_writer"].stop()
            if use_worker:
                worker.close()
        wall = time.perf_counter() - t0
        streamed = rs is not None
        if streamed:  # the log was written as the cycles ran: the plots' rows and the figures gathered
            result.log, result.log_stride = plot.log(), plot.stride
        summary = summary_of(result, model, loops[0], {"scenario": scenario.name, "solver": solver, "nmpc_worker": use_worker},
                             figures if streamed else None)
        if rs is not None:
            rs.write_json("summary.json", summary)
            title = hil_title(result, summary)
            rows, error = plot.envelope()
            save_figure(tracking_figure(rows, title + "\nreference, plant, estimate and the tracking error",
                                        duration=stop_start(result), error=error), rs.path("tracking.png"))
            save_figure(hil_figure(result, machine, title), rs.path("hil.png"))
            from hexapod.viz import write_run_report

            write_run_report(rs.path("report.html"), result.log, result.columns, summary, model)
    paths = [] if rs is None else rs.paths
    return HilRun(result, summary, paths, loops[0], wall)


def failure_summary(err: HilError, scenario: Scenario, settings: HilSettings, machine: Machine, realtime: bool,
                    solver: str) -> dict[str, Any]:
    """The summary of a HIL run that could not go on (set-up failed): what was asked, and why."""
    return {"mode": "realtime" if realtime else "lockstep", "interface": settings.interface, "drives": settings.drives,
            "node_ids": list(settings.node_ids), "drive_cycle": machine.drive_cycle, "scenario": scenario.name,
            "solver": solver, "cycles": 0, "stopped": True, "failed": True, "error": str(err),
            "error_kind": type(err).__name__, "stop_reason": f"set-up failed: {err}"}


def _nmpc_worker(scenario: Scenario, model: Model, solver: str, realtime: bool, duration: float,
                 cpu: int | None) -> tuple[Scenario, Any]:
    """The NMPC in a worker process; in real time with the reference tabulated for the whole run
    before it starts (the loop would fill the table a second at a time)."""
    from hexapod.controller.async_nmpc import AsyncNMPC

    if realtime:
        machine = scenario.machine
        ref = TabulatedReference(scenario.reference, machine.drive_cycle,
                                 pad=scenario.mpc.horizon * round(1 / (scenario.mpc.rate * machine.drive_cycle)) + 1)
        ref.prefill(duration + 1.0)
        scenario = dataclasses.replace(scenario, reference=ref)
    return scenario, AsyncNMPC(scenario, solver, mode="realtime" if realtime else "lockstep", model=model, cpu=cpu)


def setpoint_figures(result: HilResult, machine: Machine) -> dict[str, Any]:
    """Largest |velocity|, |acceleration| and |jerk| of the commanded setpoints by finite
    differences (of the floats the loop gave), and the extent of the targets sent."""
    if result.trace is not None:  # gathered as the cycles ran
        return result.trace.setpoint_figures()
    sp, lim = result.setpoints, machine.limits
    return {"limits": {"velocity": lim.velocity, "acceleration": lim.acceleration, "jerk": lim.jerk,
                       "stroke": [lim.stroke_min, lim.stroke_max]},
            **setpoint_extremes(sp["theta"], sp["sent"], machine.drive_cycle)}


def hil_title(result: HilResult, summary: dict[str, Any]) -> str:
    """The first line of the titles of a HIL run's figures: command, scenario, duration, mode, bus."""
    stop = result.stop or {}
    stopped = (f", STOPPED at t = {stop['time']:.3f} s" if stop.get("time") is not None and not stop.get("normal_end", True)
               else "")
    return run_title("hil", str(summary.get("scenario", "")), duration=result.duration,
                     detail=f"{result.mode} over {result.settings.interface}, {summary.get('solver', '')}".rstrip(", ")
                     + stopped)


def stop_start(result: HilResult) -> float:
    """When the controlled stop began: the end of the requested run, or the earlier stop."""
    at = result.stop.get("time") if result.stop else None
    return result.duration if at is None else min(result.duration, float(at))


def hil_figure(result: HilResult, machine: Machine, title: str = "") -> Figure:
    """Setpoints sent and the forces the drives applied, each against the limits they come near
    (:func:`~hexapod.models.figures.limit_lines`), and the events; injected faults marked on
    every time axis, the controlled stop (after the requested run, or from an earlier stop) shaded."""
    sp, lim = result.setpoints, machine.limits
    fig, axes = subplots(3, (10, 9))
    sent = sp["sent"] * 1e3
    for i in range(6):
        axes[0].plot(sp["t"], sent[:, i], lw=1, label=f"node {result.settings.node_ids[i]}")
    limit_lines(axes[0], sent, [(lim.stroke_min * 1e3, "stroke min"), (lim.stroke_max * 1e3, "stroke max")], "mm")
    axes[0].set_ylabel("target sent (mm)")
    axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    if result.plant is not None and len(result.plant["t"]):
        force = result.plant["force"]
        for i in range(6):
            axes[1].plot(result.plant["t"], force[:, i], lw=0.8, label=f"node {result.settings.node_ids[i]}")
        limit_lines(axes[1], force, [(-lim.force, "force limit"), (lim.force, "force limit")], "N")
    else:
        axes[1].text(0.5, 0.5, "forces not known (real drives)", transform=axes[1].transAxes, ha="center")
    axes[1].set_ylabel("drive force (N)")
    kinds = sorted({e.kind for e in result.events})
    for e in result.events:
        y = kinds.index(e.kind)
        axes[2].plot([e.time], [y], "o", ms=3, color={"master": "C0", "drive": "C3", "injector": "k"}.get(e.source, "C2"))
    axes[2].set_yticks(range(len(kinds)))
    axes[2].set_yticklabels(kinds, fontsize=7)
    axes[2].set_ylabel("event")
    axes[2].set_xlabel("t (s)")
    axes[2].set_title("events (black: injected, blue: master, red: drives)", fontsize=9)
    start = stop_start(result)
    end = max(start, float(sp["t"][-1]) if len(sp["t"]) else 0.0)
    for ax in axes:
        for e in result.events:
            if e.source == "injector":
                ax.axvline(e.time, color="k", lw=0.8, ls=":")
        if end > start:
            ax.axvspan(start, end, color="0.5", alpha=0.15, lw=0)
        ax.grid(alpha=0.3)
    fig.suptitle(title + "\nsetpoints, drive forces, events; grey: the controlled stop, dotted: faults injected")
    return finish(fig)
