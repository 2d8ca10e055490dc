"""The HIL run: the controller closed over CAN with CiA 402 drives, lockstep or in real time.

>>> result = run_hil(machine, lambda theta0: ControlLoop(model, scenario, theta0=theta0),
...                  HilSettings(), plant=Plant(machine, scenario.plant, rng=rng, q0=q0),
...                  faults=[parse_fault("spike:node=2,at=1.0,counts=50000")], duration=3.0)
>>> result.events, result.frames, result.timing, result.log

The cycles are the one loop of :mod:`hexapod.controller.runtime` over the CAN link
(:mod:`.link`: what one drive cycle sends and reads), supervised by :mod:`.supervisor` (freshness,
gaps, heartbeats, EMCYs, state changes; the controlled stop), paced by the lockstep or the
real-time clock. After the requested duration the run ends with a controlled stop.

Nothing is silent: every event has its time, node and reaction in :attr:`HilResult.events`.
"""

from __future__ import annotations

import gc
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from hexapod.controller.loop import CommandLike, LoopLike
from hexapod.controller.runtime import Clock, Ending, RealtimeClock, Recorder, run_cycles
from hexapod.controller.sim import Plant
from hexapod.models import Machine
from hexapod.models.exceptions import InputError

from .drive import DriveSimulator
from .faultbus import FaultInjector
from .faults import Fault, check_fault_buses
from .link import CanLink
from .master import Cia402Master, FrameLog
from .schedule import check_schedule, check_schedules
from .settings import HilSettings
from .supervisor import Event, Events, HilSupervisor
from .trace import HilTrace

__all__ = ["Event", "HilResult", "LoopLike", "check_descriptions", "log_channels", "run_hil", "setup_record", "start_pose_check"]


@dataclass
class HilResult:
    """Everything a HIL run produced (the report is written from it)."""

    mode: str
    settings: HilSettings
    faults: list[Fault]
    columns: list[str]
    log: np.ndarray
    """One row of ``columns`` per cycle (the loop's ``log_row``; solve_time NaN between NMPC steps)."""
    events: list[Event]
    frames: dict[str, Any]
    timing: dict[str, Any]
    setpoints: dict[str, np.ndarray]
    """Per cycle: t, theta, dtheta, Q_ff (what the loop commanded, before the stroke clip),
    sent (the target actually sent), controlword. A traced run's (``trace``): t and sent only,
    the rows of its plot (the envelope of the targets sent, :meth:`HilTrace.plot_setpoints`)."""
    stop: dict[str, Any]
    bus_load: dict[str, Any]
    plant: dict[str, np.ndarray] | None
    """The simulated drives' history (``DriveSimulator.history``), None with external drives. A
    traced run's: t and force only, the rows of its plot (:meth:`HilTrace.plot_drives`)."""
    cycles: int = 0
    wall_time: float = 0.0
    duration: float = 0.0
    """The requested run, s (the cycles after it are the stop at the end)."""
    extra: dict[str, Any] = field(default_factory=dict)
    ending: Ending | None = None
    """Why the cycles ended early (Ctrl-C, an error), None when the supervisor ended them."""
    log_stride: int = 1
    """1: ``log`` holds every row; else a streamed run's: every ``log_stride``-th row (its plots')."""
    trace: HilTrace | None = None
    """A streamed run's setpoints, targets and drives' history, handed over as the cycles ran
    (:class:`~hexapod.hil.trace.HilTrace`: the summary's figures of them), None: kept above."""


def run_hil(machine: Machine, make_loop: Callable[[np.ndarray], LoopLike], settings: HilSettings, *,
            duration: float, plant: Plant | None = None, faults: Sequence[Fault] = (), realtime: bool = False,
            can_writer: can.Listener | None = None, log_channel: str | Sequence[str] | None = None,
            on_cycle: Callable[[int, int, CommandLike], None] | None = None, cpu: int | None = None,
            rt_priority: int | None = None, switch_interval: float = 1e-4,
            check_start: Callable[[np.ndarray], list[str]] | None = None,
            log_stream: Callable[[Sequence[str]], Any] | None = None,
            consumers: Sequence[Callable[[np.ndarray, Sequence[str]], None]] = (),
            trace: HilTrace | None = None) -> HilResult:
    """Run the HIL loop for ``duration`` s of HIL time (plus the controlled stop at the end).

    ``make_loop(theta0)`` builds the controller from the drives' positions read at set-up.
    ``plant``: the simulated machine for ``settings.drives == "simulated"`` (required then).
    ``can_writer``: a python-can writer for every frame (``can.Logger(path)``), or None;
    ``log_channel``: the name each bus's frames are logged with (one, or one per bus), default
    :func:`log_channels`.
    ``on_cycle(k, cycles, cmd)`` after each cycle (``cycles``: those of the requested duration).
    Real time (``realtime=True``): ``cpu`` pins the cyclic phase (the master's thread and the
    drives' thread, started in it) to that core; ``rt_priority`` (1..99) runs them SCHED_FIFO at
    that priority (root, Linux); ``switch_interval`` is the interpreter's thread switch interval
    during the run (s). All three are restored afterwards. ``check_start(theta0)``: the limits the
    start pose breaks, in words (:func:`start_pose_check`); any, and set-up ends before a drive is
    enabled. ``log_stream(columns)``: a :class:`~hexapod.models.fileio.CsvStream` the log rows
    are written to as the cycles run (flushed with ``can_writer``'s file; in real time in the
    cycles' idle time), not kept: the result's ``log`` is then empty; ``consumers`` get the rows
    block by block (:class:`~hexapod.controller.runtime.Recorder`). ``trace``: the setpoints,
    the targets sent and the simulated drives' history are handed to it as the cycles run (at
    each flush of ``log_stream`` and each block of rows), not kept, and the clock keeps its
    cycle times in bounded memory (:class:`~hexapod.controller.runtime.Samples`): with both, the
    run's memory does not grow with its cycles.
    Raises InputError for bad arguments, BusError / ConfigurationError when set-up fails.
    """
    faults = _checked(machine, settings, duration, plant, faults, realtime, cpu, rt_priority, switch_interval)
    cycle = float(machine.drive_cycle)
    injector = FaultInjector(faults, cycle, settings.seed) if faults else None
    names = log_channels(settings) if log_channel is None else (log_channel,) if isinstance(log_channel, str) else tuple(log_channel)
    if len(names) != len(settings.bus_nodes):
        raise InputError(f"log_channel = {log_channel!r}: {len(names)} names for {len(settings.bus_nodes)} buses")
    frame_log = FrameLog(can_writer, names)
    keep = trace is None
    clock = RealtimeClock(cycle, idle=frame_log.flush, keep=keep) if realtime else Clock(cycle, keep=keep)
    events = Events()
    with CanLink.open(machine, settings, plant, faults, injector, clock, frame_log, check_start) as link:
        loop = make_loop(link.theta0)
        if abs(loop.cycle - cycle) > 1e-12:
            raise InputError(f"loop cycle = {loop.cycle!r} s: expected the machine's drive cycle {cycle!r} s")
        for f in faults:
            events.add(f.at, f"injected:{f.kind}", f.node, "injected into the simulated drives" if f.kind != "bus-off"
                       else "injected at the master's bus handle", f.describe(), source="injector")
        supervisor = HilSupervisor(machine, settings, link.master, loop, duration, events)
        sim = link.sim

        def drain(final: bool = False) -> None:
            """The records of the cycles logged so far handed to the trace (final: all of them),
            a Ctrl-C meanwhile raised after it (taken from their lists and not handed over, the
            records would be lost)."""
            with _interrupt_after():
                sp = recorder.take_setpoints()
                sent, cws = supervisor.take_orders(sp["t"])
                trace.add_setpoints(sp["t"], sp["theta"], sp["dtheta"], sp["Q_ff"], sent, cws)
                h = sim.take_history(keep_last=not final) if sim is not None else None
                if h is not None:
                    trace.add_drives(h["t"], h["force"].reshape(-1, 6), h["state"].reshape(-1, 6))
                if final:
                    supervisor.orders.clear()  # an aborted cycle's order, its row not logged

        extra_consumers = [] if trace is None else [lambda block, columns: drain()]
        stream = None if log_stream is None else _Flushed(log_stream(list(loop.columns)), can_writer,
                                                          None if trace is None else (drain, trace.flush))
        recorder = Recorder(loop, setpoints=True, stream=stream, consumers=[*consumers, *extra_consumers], defer=realtime)
        if realtime:
            clock.idle = _both(frame_log.flush, recorder.idle)
        with _cyclic_phase(realtime, cpu, rt_priority, switch_interval, link.sim):
            cycles = run_cycles(loop, link, clock, supervisor, recorder, on_cycle)
        frames, bus_load = _frames(link.master, settings, names), _bus_load(frame_log, cycles, cycle, settings, link.wires)
        setup = setup_record(link.master)
    if trace is None:
        sp = recorder.setpoints()
        sent, cws = supervisor.take_orders(sp["t"])
        sp.update(sent=sent, controlword=cws)
    else:
        drain(final=True)
        trace.flush()
        sp = trace.plot_setpoints()
    log = recorder.log() if recorder.keep else np.zeros((0, len(loop.columns)))
    result = HilResult("realtime" if realtime else "lockstep", settings, faults, list(loop.columns), log, [],
                       frames, clock.timing(), sp, supervisor.stop_record(), bus_load, None, cycles=cycles,
                       ending=recorder.ending,
                       wall_time=clock.wall,
                       duration=float(duration), trace=trace)
    result.extra["setup"] = setup
    if clock.keep:
        result.extra["cycle_times"] = clock.cycle_times()
    sim = link.sim
    if sim is not None:
        for e in sim.events:
            events.add(e["time"], e["kind"], e["node"], _drive_reaction(e["kind"]), e["detail"], source="drive")
        result.plant = sim.history_arrays() if trace is None else trace.plot_drives()
        result.frames["drives"] = {nid: {"sent": sim.frames_sent[nid], "received": sim.frames_received[nid],
                                         "tx_lost": sim.tx_lost[nid]} for nid in settings.node_ids}
    if injector is not None:
        result.frames["injected"] = injector.summary()
    result.events = sorted(events.items, key=lambda e: (e.time, e.source != "injector"))
    return result


class _Flushed:
    """The log's stream, whose flush hands the CAN log's buffered frames to the operating system
    too (a killed run keeps both up to the same cycle); ``trace``: (drain, flush) of a
    :class:`~.trace.HilTrace`, whose files are flushed with it."""

    def __init__(self, stream: Any, can_writer: Any, trace: tuple[Callable[[], None], Callable[[], None]] | None = None):
        self.stream, self.can_file = stream, getattr(can_writer, "file", None)
        self.trace = trace

    @property
    def rows(self) -> int:
        return self.stream.rows

    def write(self, rows: Any) -> None:
        self.stream.write(rows)

    def flush(self) -> None:
        if self.trace is not None:
            drain, flush = self.trace
            drain()
            flush()
        self.stream.flush()
        f = self.can_file
        if f is not None and not f.closed:
            f.flush()


@contextmanager
def _interrupt_after() -> Iterator[None]:
    """A SIGINT within the block raises its KeyboardInterrupt at the block's end (main thread,
    Python's own SIGINT handler; otherwise the block runs as it is)."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    got: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if got:
        raise KeyboardInterrupt


def _both(first: Callable[[float], None], then: Callable[[float], None]) -> Callable[[float], None]:
    def idle(until: float) -> None:
        first(until)
        then(until)
    return idle


def log_channels(settings: HilSettings) -> tuple[str, ...]:
    """The name each bus's frames carry in the CAN log: the interface's channels (``can0``,
    ``can1``, ...), or on the ``virtual`` interface (private channel names) ``can0``, ``can1``, ...
    in bus order."""
    n = len(settings.bus_nodes)
    if settings.interface == "virtual":
        return tuple(f"can{i}" for i in range(n))
    return tuple(settings.channels) if settings.channels is not None else (str(settings.channel),) * n


def start_pose_check(model: Any) -> Callable[[np.ndarray], list[str]]:
    """The check of a start pose against every limit of the machine (reach, stroke,
    sigma*det(E), pressure angles, e_z: :data:`hexapod.models.limits.POSE_CHECKS`), the pose from
    the actuator positions by forward kinematics; returns the broken limits in words (a pose FK
    cannot find: that, in words)."""
    from hexapod.models.exceptions import HexapodError
    from hexapod.models.limits import describe, pose_violations

    def check(theta0: np.ndarray) -> list[str]:
        try:
            q = model.forward_kinematics(theta0).q
        except HexapodError as err:
            return [f"no pose found ({err})"]
        res = model.num.analysis(q[None])
        return [describe(v, model.machine.limits) for v in pose_violations(res, model.machine.limits, model.sigma)[0]]
    return check


def check_descriptions(settings: HilSettings) -> dict[int, int]:
    """Each drive's description (:meth:`HilSettings.eds_of`) read and checked against what the
    master needs for the PDO mapping (:func:`~.description.check_description`); returns the mode
    each node will run (8 CSP, 7 IP). Raises InputError naming the file and the object or mode."""
    from .description import check_description, load_description

    modes: dict[int, int] = {}
    seen: dict[str, int] = {}
    for leg, nid in enumerate(settings.node_ids):
        path = settings.eds_of(leg)
        if str(path) not in seen:
            seen[str(path)] = check_description(load_description(path, nid), str(path), settings.pdo_mapping)
        modes[nid] = seen[str(path)]
    return modes


def setup_record(master: Cia402Master) -> dict[str, Any]:
    """Per node: the identity read, the drive profile it matched, the mode set up, the homing
    method run, the optional objects skipped (the drive's description lacks them)."""
    out = {}
    for leg, nid in enumerate(master.settings.node_ids):
        vendor, product = master.identity.get(nid, (None, None))
        profile = master.profile.get(nid)
        out[nid] = {"vendor_id": vendor, "product_code": product, "profile": None if profile is None else profile.name,
                    "mode": master.modes[leg], "homing_method": master.homed.get(nid), "skipped": list(master.skipped.get(nid, []))}
        if master.sync_windows[leg] > 0:
            out[nid]["sync_window"] = master.sync_windows[leg]
    return out


def _checked(machine: Machine, settings: HilSettings, duration: float, plant: Plant | None, faults: Sequence[Fault],
             realtime: bool, cpu: int | None, rt_priority: int | None, switch_interval: float) -> list[Fault]:
    """The arguments of :func:`run_hil` checked (InputError); returns the faults as a list."""
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise InputError(f"duration = {duration!r} s: expected > 0 s")
    settings.check_machine(machine.limits, float(machine.drive_cycle))
    check_schedule(settings, float(machine.drive_cycle))  # the bus can carry it (before any bus is opened)
    check_descriptions(settings)  # every drive's EDS has what the master needs (before any bus is opened)
    simulated = settings.drives == "simulated"
    if simulated and plant is None:
        raise InputError("drives = 'simulated' needs the plant to simulate (plant=Plant(...))")
    if not simulated and not realtime:
        raise InputError("drives = 'external' needs real time (--realtime): real drives run on their own clock, "
                         "a lockstep master would run against them unpaced")
    faults = list(faults)
    check_fault_buses(faults, len(settings.bus_nodes))
    if faults and not simulated:
        raise InputError(f"--fault {faults[0].describe()!r}: faults are injected into simulated drives only (drives = 'external')")
    if cpu is not None and (not hasattr(os, "sched_setaffinity") or cpu not in os.sched_getaffinity(0)):
        raise InputError(f"cpu = {cpu!r}: expected one of the cores this process may run on"
                            f" ({sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else 'none'})")
    if rt_priority is not None and (not realtime or not hasattr(os, "SCHED_FIFO") or not 1 <= int(rt_priority) <= 99):
        raise InputError(f"rt_priority = {rt_priority!r}: expected 1..99, real time only, on Linux")
    if not (isinstance(switch_interval, (int, float)) and 1e-6 <= switch_interval <= 1.0):
        raise InputError(f"switch_interval = {switch_interval!r} s: expected 1e-6 .. 1 s")
    return faults


@contextmanager
def _cyclic_phase(realtime: bool, cpu: int | None, rt_priority: int | None, switch_interval: float,
                  sim: DriveSimulator | None) -> Iterator[None]:
    """The process settings of the cyclic phase (core, scheduling; real time: the thread switch
    interval, no garbage collection, the drives ticking on their own thread), restored after."""
    old_switch = sys.getswitchinterval()
    gc_was_enabled = gc.isenabled()
    old_affinity = os.sched_getaffinity(0) if cpu is not None else None
    old_sched = None
    try:
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})  # this thread; the drives' ticking thread inherits it
        if rt_priority is not None:
            old_sched = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(rt_priority)))
            except OSError as err:
                old_sched = None
                raise InputError(f"rt_priority = {rt_priority}: SCHED_FIFO refused ({err})") from err
        if realtime:
            sys.setswitchinterval(switch_interval)
            gc.disable()
            if sim is not None:
                sim.start_thread(ticking=True)  # the drives run on their own thread, one cycle per SYNC
        yield
    finally:
        sys.setswitchinterval(old_switch)
        if gc_was_enabled:
            gc.enable()
        if old_sched is not None:
            os.sched_setscheduler(0, old_sched[0], os.sched_param(old_sched[1]))
        if old_affinity is not None:
            os.sched_setaffinity(0, old_affinity)


def _drive_reaction(kind: str) -> str:
    return {"drive_fault": "EMCY sent; fault reaction: quick-stop ramp, then brake",
            "quick_stop_at_rest": "at rest on the quick-stop ramp",
            "drive_state": "state machine transition", "nmt": "NMT state change"}.get(kind, "")


def _frames(master: Cia402Master, s: HilSettings, names: Sequence[str] = ()) -> dict[str, Any]:
    per = {nid: {"sent": master.sent[nid], "received": master.received[nid], "lost": master.lost[nid], "late": master.late_frames[nid]}
           for nid in s.node_ids}
    out = {"sent": sum(v for v in master.sent.values()), "received": sum(master.received.values()) + master.received_other,
            "lost": sum(master.lost.values()), "late": sum(master.late_frames.values()),
            "broadcast_sent": master.sent["broadcast"], "per_node": per,
            "tx_queue_full": master.tx_queue_full, "tx_lost": master.tx_lost,
            "error_frames": master.error_frames, "bus_state": master.bus_state,
            "note": "master's view: sent and received by its bus handle; lost = TPDOs expected in their cycle and not "
                    "received fresh in it (late and repeated ones included); tx_queue_full: sends refused by a full transmit "
                    "queue (each retried once), tx_lost: frames still refused on the retry (lost, not bus-off); error_frames: "
                    "received from the interface, bus_state: the controller state they last reported"}
    if master.grouped:  # several buses, or CAN FD: each bus's state
        out["buses"] = [{"bus": i + 1, "channel": names[i] if i < len(names) else None, "nodes": list(master.bus_nodes[i]),
                         "state": master.bus_states[i], "failure": master.bus_failures[i],
                         "error_frames": master.bus_error_frames[i]} for i in range(len(master.members))]
        out["note"] += ("; buses: per bus, its name in the CAN log, its drives, the controller state its error frames last "
                        "reported, why it failed (the master stops transmitting on it; null: it did not) and its error frames; "
                        "bus_state: the worst of them")
    return out


def _bus_load(frame_log: FrameLog, cycles: int, dt: float, settings: HilSettings, wires: Sequence[Any] = ()) -> dict[str, Any]:
    nominal, worst = frame_log.bits
    T = max(cycles, 1) * dt
    bitrate = settings.bitrate
    loads, warnings = check_schedules(settings, dt)
    busiest = max(loads, key=lambda load: load.nominal)
    warning = next((w for w, load in zip(warnings, loads) if load is busiest), warnings[0] if warnings else None)
    out = {"bitrate": bitrate, "nominal": nominal / T / bitrate, "worst_case": worst / T / bitrate,
           "schedule": {**busiest.as_dict(), "max_bus_load": settings.max_bus_load, "warning": warning},
           "note": "nominal / worst_case: bits of every logged frame (11-bit id, classical CAN, 3-bit intermission; "
                   "worst case with maximal bit stuffing) per second of HIL time over the bit rate; schedule: the "
                   "load of the configured schedule, computed before the bus was opened"}
    if len(loads) > 1 or settings.fd:
        n = len(loads)
        out.update(nominal=out["nominal"] / n, worst_case=out["worst_case"] / n)
        names = settings.channels or (settings.channel,) * n
        out["buses"] = [{**load.as_dict(), "channel": name} for load, name in zip(loads, names)]
        if wires:
            out["wire_load"] = [wire.busy / T for wire in wires]
        out["note"] = (f"{n} bus{'es' if n > 1 else ''}{', CAN FD' if settings.fd else ''}: nominal / worst_case: the bits of "
                       "every logged frame counted as classical frames, per second of HIL time over the bit rate and the "
                       "number of buses (a mean, and not the FD frame times); buses: the load of each bus's schedule, "
                       "computed before the buses were opened (schedule: the busiest); wire_load (wire model): the "
                       "fraction of HIL time each bus carried frames, stuff bits as the frames' bits required")
    return out
