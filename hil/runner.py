"""The HIL loop: master, drives and controller closed over CAN, lockstep or in real time.

>>> result = run_hil(machine, lambda theta0: ControlLoop(model, scenario, theta0=theta0),
...                  HilSettings(), plant=Plant(machine, scenario.plant, rng=rng, q0=q0),
...                  faults=[parse_fault("spike:node=2,at=1.0,counts=50000")], duration=3.0)
>>> result.events, result.frames, result.timing, result.log

One drive cycle k (t = k * cycle, the time of its SYNC):

1. the master sends SYNC (counter k mod 0x1019 + 1) and, every heartbeat period, its heartbeat;
2. the drives latch the RPDOs received since the last SYNC, sample, send TPDO1/TPDO2 and drive
   the plant through the cycle (lockstep: called here; real time: their own thread, on SYNC);
3. the master reads the TPDOs (lockstep: all waiting; real time: until all twelve are in or
   the receive window closes), heartbeats and EMCYs, and supervises:

   - feedback is *fresh* when it carries this SYNC's counter and is not a repeat of the previous
     frame. The loop gets the six positions only when all six are fresh; otherwise ``None``:
     the estimator bridges the gap by prediction (counted, and each gap is an event);
   - a node without fresh feedback for more than ``max_gap`` cycles, a heartbeat not heard for
     ``heartbeat_timeout``, an EMCY, a drive leaving OPERATION ENABLED, or the bus failing cause
     a controlled stop (``loop.stop``): jerk-limited deceleration to rest by the setpoints, then
     the quick stop command; the run ends ``stop_tail`` after rest;
   - late (older counter) and repeated (stale) feedback, and readings the estimator rejects
     (a spike) are events;
4. the loop steps; the master sends each drive's RPDO (controlword, the setpoint clipped into the
   stroke -- a clip is an event --, the feed-forward).

Nothing is silent: every event has its time, node and reaction in :attr:`HilResult.events`.
"""

from __future__ import annotations

import gc
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
import numpy as np

from hexapod.controller.sim import Plant
from hexapod.controller.loop import LOG_COLUMNS
from hexapod.models import Machine

from .bus import open_bus
from .drive import DriveSimulator
from .exceptions import HilError, HilInputError
from .faults import BusOffBus, Fault, FaultInjector
from .master import Cia402Master, FrameLog
from .protocol import Controlword, DriveState, state_from_statusword
from .settings import HilSettings

__all__ = ["Event", "HilResult", "LoopLike", "run_hil"]


class CommandLike(Protocol):
    theta: np.ndarray
    dtheta: np.ndarray
    Q_ff: np.ndarray
    stopping: bool


class LoopLike(Protocol):
    """What the HIL needs of the controller (:class:`hexapod.controller.ControlLoop` has it)."""

    cycle: float

    def step(self, t: float, theta_measured: np.ndarray | None, Q_applied: np.ndarray) -> CommandLike: ...

    def stop(self, t: float, reason: str) -> None: ...

    def log_row(self, t: float, plant_q: np.ndarray | None, theta: np.ndarray, Q: np.ndarray, cmd: Any) -> list[Any]: ...


@dataclass(frozen=True)
class Event:
    """Something that happened and what was done about it."""

    time: float
    """HIL time, s (the cycle's SYNC)."""
    kind: str
    node: int | None
    """CANopen node id, None for the bus or all nodes."""
    reaction: str
    source: str = "master"
    """``master`` (seen and handled by the master), ``drive`` (what a simulated drive did: the
    ground truth of the simulation) or ``injector`` (a fault that was injected)."""
    detail: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"time": round(self.time, 9), "kind": self.kind, "node": self.node, "reaction": self.reaction,
                "source": self.source, "detail": self.detail}


@dataclass
class HilResult:
    """Everything a HIL run produced (the report is written from it)."""

    mode: str
    settings: HilSettings
    faults: list[Fault]
    columns: list[str]
    log: list[list[Any]]
    """One row of ``columns`` per cycle (the loop's ``log_row``)."""
    events: list[Event]
    frames: dict[str, Any]
    timing: dict[str, Any]
    setpoints: dict[str, np.ndarray]
    """Per cycle: t, theta, dtheta, Q_ff (what the loop commanded, before the stroke clip),
    sent (the target actually sent), controlword."""
    stop: dict[str, Any]
    bus_load: dict[str, Any]
    plant: dict[str, np.ndarray] | None
    """The simulated drives' history (``DriveSimulator.history``), None with external drives."""
    cycles: int = 0
    wall_time: float = 0.0
    duration: float = 0.0
    """The requested run, s (the cycles after it are the stop at the end)."""
    extra: dict[str, Any] = field(default_factory=dict)


class _Events:
    """Event list with streak bookkeeping (a gap, a lost heartbeat: one event per episode)."""

    def __init__(self) -> None:
        self.items: list[Event] = []

    def add(self, t: float, kind: str, node: int | None, reaction: str, detail: str = "", source: str = "master") -> None:
        self.items.append(Event(t, kind, node, reaction, source, detail))


def run_hil(machine: Machine, make_loop: Callable[[np.ndarray], LoopLike], settings: HilSettings, *,
            duration: float, plant: Plant | None = None, faults: Sequence[Fault] = (), realtime: bool = False,
            can_writer: can.Listener | None = None, log_channel: str = "can0",
            on_cycle: Callable[[int, int], None] | None = None, cpu: int | None = None,
            rt_priority: int | None = None, switch_interval: float = 1e-4) -> HilResult:
    """Run the HIL loop for ``duration`` s of HIL time (plus the controlled stop at the end).

    ``make_loop(theta0)`` builds the controller from the drives' positions read at set-up.
    ``plant``: the simulated machine for ``settings.drives == "simulated"`` (required then).
    ``can_writer``: a python-can writer for every frame (``can.Logger(path)``), or None.
    Real time (``realtime=True``): ``cpu`` pins the cyclic phase (the master's thread and the
    drives' thread, started in it) to that core; ``rt_priority`` (1..99) runs them SCHED_FIFO at
    that priority (root, Linux); ``switch_interval`` is the interpreter's thread switch interval
    during the run (s). All three are restored afterwards.
    Raises HilInputError for bad arguments, BusError / ConfigurationError when set-up fails.
    """
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise HilInputError(f"duration = {duration!r} s: expected > 0 s")
    cycle = float(machine.drive_cycle)
    settings.check_machine(machine.limits, cycle)
    simulated = settings.drives == "simulated"
    if simulated and plant is None:
        raise HilInputError("drives = 'simulated' needs the plant to simulate (plant=Plant(...))")
    faults = list(faults)
    if faults and not simulated:
        raise HilInputError(f"--fault {faults[0].describe()!r}: faults are injected into simulated drives only (drives = 'external')")
    if cpu is not None and (not hasattr(os, "sched_setaffinity") or cpu not in os.sched_getaffinity(0)):
        raise HilInputError(f"cpu = {cpu!r}: expected one of the cores this process may run on"
                            f" ({sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else 'none'})")
    if rt_priority is not None and (not realtime or not hasattr(os, "SCHED_FIFO") or not 1 <= int(rt_priority) <= 99):
        raise HilInputError(f"rt_priority = {rt_priority!r}: expected 1..99, real time only, on Linux")
    if not (isinstance(switch_interval, (int, float)) and 1e-6 <= switch_interval <= 1.0):
        raise HilInputError(f"switch_interval = {switch_interval!r} s: expected 1e-6 .. 1 s")
    injector = FaultInjector(faults, cycle, settings.seed) if faults else None
    kwargs = settings.bus_kwargs()
    clock = _Clock()
    master_bus = open_bus(kwargs)
    drive_bus = None
    sim: DriveSimulator | None = None
    off_faults = [f for f in faults if f.kind == "bus-off"]
    bus: can.BusABC = master_bus
    if off_faults:
        bus = BusOffBus(master_bus, min(f.at for f in off_faults) - 0.5 * cycle, clock.now)
    frame_log = FrameLog(can_writer, log_channel)
    events = _Events()
    old_switch = sys.getswitchinterval()
    gc_was_enabled = gc.isenabled()
    old_affinity = os.sched_getaffinity(0) if cpu is not None else None
    old_sched = None
    try:
        if simulated:
            drive_bus = open_bus(kwargs)
            sim = DriveSimulator(machine, settings, drive_bus, plant=plant, injector=injector)
            sim.start_thread()
        master = Cia402Master(settings, machine.limits, cycle, bus, frame_log=frame_log, clock=clock.now)
        with master.receiving():
            theta0 = master.setup()
        if sim is not None:
            sim.stop_thread()
        loop = make_loop(theta0)
        if abs(loop.cycle - cycle) > 1e-12:
            raise HilInputError(f"loop cycle = {loop.cycle!r} s: expected the machine's drive cycle {cycle!r} s")
        for f in faults:
            events.add(f.at, f"injected:{f.kind}", f.node, "injected into the simulated drives" if f.kind != "bus-off"
                       else "injected at the master's bus handle", f.describe(), source="injector")
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})  # this thread; the drives' ticking thread inherits it
        if rt_priority is not None:
            old_sched = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(rt_priority)))
            except OSError as err:
                old_sched = None
                raise HilInputError(f"rt_priority = {rt_priority}: SCHED_FIFO refused ({err})") from err
        if realtime:
            sys.setswitchinterval(switch_interval)
            gc.disable()
            if sim is not None:
                sim.start_thread(ticking=True)  # the drives run on their own thread, one cycle per SYNC
        result = _Cycles(machine, settings, master, sim, loop, clock, events, frame_log, duration, realtime, on_cycle).run()
        result.columns = list(getattr(loop, "log_columns", LOG_COLUMNS))
    finally:
        sys.setswitchinterval(old_switch)
        if gc_was_enabled:
            gc.enable()
        if old_sched is not None:
            os.sched_setscheduler(0, old_sched[0], os.sched_param(old_sched[1]))
        if old_affinity is not None:
            os.sched_setaffinity(0, old_affinity)
        try:
            if sim is not None:
                sim.stop_thread()
        finally:
            for b in (bus, drive_bus):
                if b is not None:
                    b.shutdown()
    if sim is not None:
        for e in sim.events:
            events.add(e["time"], e["kind"], e["node"], _drive_reaction(e["kind"]), e["detail"], source="drive")
        result.plant = sim.history_arrays()
        result.frames["drives"] = {nid: {"sent": sim.frames_sent[nid], "received": sim.frames_received[nid]} for nid in settings.node_ids}
    if injector is not None:
        result.frames["injected"] = injector.summary()
    result.duration = float(duration)
    result.events = sorted(events.items, key=lambda e: (e.time, e.source != "injector"))
    result.faults = faults
    return result


def _drive_reaction(kind: str) -> str:
    return {"drive_fault": "EMCY sent; fault reaction: quick-stop ramp, then brake",
            "quick_stop_at_rest": "at rest on the quick-stop ramp",
            "drive_state": "state machine transition", "nmt": "NMT state change"}.get(kind, "")


class _Clock:
    """HIL time: set per cycle in lockstep; read from perf_counter in real time."""

    def __init__(self) -> None:
        self.t = 0.0
        self.origin: float | None = None

    def now(self) -> float:
        if self.origin is None:
            return self.t
        return time.perf_counter() - self.origin


class _Cycles:
    """The cyclic phase of one run."""

    def __init__(self, machine: Machine, settings: HilSettings, master: Cia402Master, sim: DriveSimulator | None,
                 loop: LoopLike, clock: _Clock, events: _Events, frame_log: FrameLog, duration: float, realtime: bool,
                 on_cycle: Callable[[int, int], None] | None):
        self.machine, self.settings, self.master, self.sim, self.loop = machine, settings, master, sim, loop
        self.clock, self.events, self.log, self.duration, self.realtime = clock, events, frame_log, duration, realtime
        self.on_cycle = on_cycle
        fifo = hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) == getattr(os, "SCHED_FIFO", -1)
        self.sleep_margin = SLEEP_MARGIN_FIFO if fifo else SLEEP_MARGIN
        self.cycle = float(machine.drive_cycle)
        lim = machine.limits
        self.stroke = (lim.stroke_min, lim.stroke_max)
        self.phase = "run"
        self.stop_reason: str | None = None
        self.stop_time: float | None = None
        self.rest_time: float | None = None
        self.end_time: float | None = None
        self.normal_end = False

    def request_stop(self, t: float, reason: str) -> str:
        """Controlled stop of all drives (once); returns the reaction text for the event."""
        if self.phase == "run":
            self.phase = "stopping"
            self.stop_reason, self.stop_time = reason, t
            self.loop.stop(t, reason)
            return "controlled stop of all drives (jerk-limited to rest, then quick stop)"
        return f"already stopping ({self.stop_reason})"

    def run(self) -> HilResult:
        s, master, sim, loop, ev, dt = self.settings, self.master, self.sim, self.loop, self.events, self.cycle
        n_end = int(math.ceil(self.duration / dt - 1e-9))
        ids = s.node_ids
        scale, rated = s.count_scale, s.rated_force
        vmax = self.machine.limits.velocity
        rows: list[list[Any]] = []
        sp_t, sp_theta, sp_dtheta, sp_ff, sp_sent, sp_cw = [], [], [], [], [], []
        periods, starts, works, busy, jitter = [], [], [], [], []
        mpc_cycles: list[bool] = []
        idle = self.log.flush if self.realtime else None
        if self.realtime:
            self.log.defer()  # the CAN log is written in each cycle's idle time
        gap = [0] * 6
        last_sws: list[int] | None = None
        gap_start = [0.0] * 6
        late_on = [False] * 6
        stale_on = [False] * 6
        hb_lost = [False] * 6
        states: list[DriveState | None] = [DriveState.OPERATION_ENABLED] * 6
        fe_on = [False] * 6
        emcy_seen = 0
        reading_gap = 0
        bridged = 0
        Q_applied = np.zeros(6)
        have_Q = [False] * 6
        last_theta: np.ndarray | None = None
        last_fresh_pos = [None] * 6
        est = getattr(loop, "estimator", None)
        gated_before = 0
        clipped = 0
        bus_off_seen = False
        hb_timeout = s.heartbeat_timeout
        master.start()
        wall0 = time.perf_counter()
        if self.realtime:
            self.clock.origin = wall0 + 2 * dt
        k = 0
        while True:
            t = k * dt
            if self.realtime:
                due = self.clock.origin + t
                _wait_until(due, idle, self.sleep_margin)
                start = time.perf_counter()
                jitter.append(start - due)
                self.log.set_time(start - self.clock.origin)
            else:
                start = time.perf_counter()
                self.clock.t = t
                self.log.set_time(t)
            if starts:
                periods.append(start - starts[-1])
            starts.append(start)
            if self.phase == "run" and k >= n_end:
                self.normal_end = True
                self.request_stop(t, "end of run")
            counter = k % s.sync_overflow + 1
            master.begin_cycle(k, counter)
            if sim is not None and not self.realtime:
                sim.pump()
                sim.tick()
            if self.realtime:
                master.collect(deadline=start + s.receive_window * dt)
            else:
                master.collect()
            f1, f2 = master.fresh()
            master.account(fresh=(f1, f2))
            # -- the bus ------------------------------------------------------------------------------
            if master.bus_failure is not None and not bus_off_seen:
                bus_off_seen = True
                reaction = self.request_stop(t, f"bus failure: {master.bus_failure}")
                ev.add(t, "bus_off", None, "master stops transmitting (the drives stop on the master heartbeat timeout); " + reaction,
                       master.bus_failure)
                self.phase = "off"
                self.end_time = t + s.stop_tail
            # -- supervision ------------------------------------------------------------------------------
            sws = master.statusword
            quiet = (sws == last_sws and all(f1) and all(f2) and not any(gap) and not any(master.late) and not any(late_on)
                     and not any(master.repeated) and not any(stale_on))
            if quiet:
                # every drive fresh and reporting the very statuswords already judged: no state
                # change, no following-error edge, no gap, nothing late or stale -- only the forces
                Q_applied[:] = [tq * rated / 1000.0 for tq in master.torque]
            last_sws = list(sws) if all(f1) else None
            for leg in range(0 if quiet else 6):
                nid = ids[leg]
                if f1[leg]:
                    if gap[leg]:
                        ev.add(gap_start[leg], "feedback_gap", nid,
                               f"bridged {gap[leg]} cycle(s) by the estimator's prediction" if gap[leg] <= s.max_gap
                               else f"{gap[leg]} cycle(s); controlled stop after {s.max_gap}")
                    gap[leg] = 0
                    sw = master.statusword[leg]
                    st = state_from_statusword(sw)
                    if st != states[leg]:
                        if self.phase == "run" and st != DriveState.OPERATION_ENABLED:
                            reaction = self.request_stop(t, f"node {nid} in {getattr(st, 'name', st)}")
                        else:
                            reaction = "noted"
                        ev.add(t, "drive_state", nid, reaction, f"statusword 0x{sw:04X}: {getattr(st, 'name', st)}")
                        states[leg] = st
                    fe = bool(sw & (1 << 13))
                    if fe and not fe_on[leg]:
                        ev.add(t, "following_error", nid, "noted (the drive faults after 0x6066)", f"statusword 0x{sw:04X}")
                    fe_on[leg] = fe
                else:
                    if gap[leg] == 0:
                        gap_start[leg] = t
                    gap[leg] += 1
                    if gap[leg] == s.max_gap + 1 and self.phase != "off":
                        reaction = self.request_stop(t, f"no fresh feedback from node {nid} for {gap[leg]} cycles")
                        ev.add(t, "feedback_gap_limit", nid, reaction, f"{gap[leg]} cycles > max_gap = {s.max_gap}")
                if master.late[leg] and not late_on[leg]:
                    ev.add(t, "late_feedback", nid, "not used (older SYNC counter); bridged as a gap")
                late_on[leg] = master.late[leg]
                rep = master.repeated[leg]
                if rep and not stale_on[leg]:
                    ev.add(t, "stale_feedback", nid, "not used (repeated frame); bridged as a gap")
                stale_on[leg] = rep
                if f2[leg]:
                    Q_applied[leg] = master.torque[leg] * rated / 1000.0
                    have_Q[leg] = True
            if self.phase != "off":
                ages = master.heartbeat_age(t)
                for leg in range(6):
                    if ages[leg] > hb_timeout + 1e-9 and not hb_lost[leg]:
                        hb_lost[leg] = True
                        reaction = self.request_stop(t, f"heartbeat of node {ids[leg]} lost")
                        ev.add(t, "heartbeat_timeout", ids[leg], reaction, f"not heard for {ages[leg] * 1e3:.0f} ms > {hb_timeout * 1e3:.0f} ms")
                    elif hb_lost[leg] and ages[leg] <= hb_timeout:
                        hb_lost[leg] = False
                        ev.add(t, "heartbeat_back", ids[leg], "noted (the stop goes on)")
            while emcy_seen < len(master.emcys):
                te, leg, code, reg = master.emcys[emcy_seen]
                emcy_seen += 1
                if code & 0xFF00:
                    reaction = self.request_stop(t, f"EMCY 0x{code:04X} from node {ids[leg]}")
                else:
                    reaction = "noted (error reset)"
                ev.add(t, "emcy", ids[leg], reaction, f"code 0x{code:04X}, error register 0x{reg:02X}")
            # -- the reading ------------------------------------------------------------------------------
            if all(f1):
                pos = [p * scale for p in master.position]
                theta = np.array(pos)
                for leg in range(6):
                    prev = last_fresh_pos[leg]
                    if prev is not None:
                        jump = abs(pos[leg] - prev[1])
                        if jump > vmax * (t - prev[0]) + 1e-3:  # faster than the velocity limit allows
                            ev.add(t, "implausible_position", ids[leg], "passed to the estimator",
                                   f"jump {jump * 1e3:.3f} mm in {round((t - prev[0]) / dt)} cycle(s) from the last plausible reading")
                            continue
                    last_fresh_pos[leg] = (t, pos[leg])
                reading_gap = 0
            else:
                theta = None
                reading_gap += 1
                bridged += 1
            cmd = loop.step(t, theta, Q_applied.copy())
            if est is not None:
                gated = est.rejections - bridged
                if gated > gated_before:
                    ev.add(t, "measurement_rejected", None, "rejected by the estimator (prediction used)",
                           f"{gated - gated_before} reading(s) gated")
                    gated_before = gated
            # -- setpoints --------------------------------------------------------------------------------
            if self.phase == "stopping" and cmd.stopping and float(np.max(np.abs(cmd.dtheta))) <= 1e-9:
                self.phase = "halted"
                self.rest_time = t
                self.end_time = t + (3 * dt if self.normal_end else s.stop_tail)
                ev.add(t, "at_rest", None, "disable operation" if self.normal_end else "quick stop command to all drives",
                       f"setpoints at rest {t - self.stop_time:.3f} s after the stop request")
            if self.phase in ("run", "stopping"):
                cw = Controlword.ENABLE_OPERATION
            elif self.normal_end:
                cw = Controlword.DISABLE_OPERATION
            else:
                cw = Controlword.QUICK_STOP
            wanted = cmd.theta.tolist()
            lo, hi = self.stroke
            sent = [min(max(v, lo), hi) for v in wanted]  # np.clip, for six values
            target = np.array(sent)
            if sent != wanted:
                clipped += 1
                ev.add(t, "setpoint_outside_stroke", None, "clipped into the stroke",
                       f"max excess {float(np.max(np.abs(target - cmd.theta))) * 1e3:.4f} mm")
            if self.phase != "off":
                master.send_setpoints(cw, sent, cmd.Q_ff.tolist())
            works.append(time.perf_counter() - start)
            mpc_cycles.append(getattr(cmd, "mpc", None) is not None)
            if theta is not None:
                last_theta = theta
            plant_q = self._plant_q()
            rows.append(loop.log_row(t, plant_q, last_theta if last_theta is not None else np.full(6, np.nan), Q_applied.copy(), cmd))
            sp_t.append(t)
            sp_theta.append(np.array(cmd.theta, dtype=float))
            sp_dtheta.append(np.array(cmd.dtheta, dtype=float))
            sp_ff.append(np.array(cmd.Q_ff, dtype=float))
            sp_sent.append(target)
            sp_cw.append(int(cw))
            busy.append(time.perf_counter() - start)
            if self.on_cycle is not None:
                self.on_cycle(k, n_end)
            k += 1
            if self.end_time is not None and t >= self.end_time - 1e-12:
                break
            if k > n_end + int(round(30.0 / dt)):
                raise HilError(f"the controlled stop did not come to rest within 30 s after the end of the run (phase {self.phase})")
        wall = time.perf_counter() - wall0
        master.shutdown()
        self.log.flush()
        cycles = k
        timing = _timing(self.realtime, dt, periods, works, busy, jitter, mpc_cycles)
        frames = _frames(master, s)
        bus_load = _bus_load(frame_log=self.log, cycles=cycles, dt=dt, bitrate=s.bitrate)
        stop = {"reason": self.stop_reason, "time": self.stop_time, "at_rest": self.rest_time, "normal_end": self.normal_end,
                "bridged_cycles": bridged, "setpoints_clipped": clipped}
        sp = {"t": np.array(sp_t), "theta": np.array(sp_theta), "dtheta": np.array(sp_dtheta), "Q_ff": np.array(sp_ff),
              "sent": np.array(sp_sent), "controlword": np.array(sp_cw)}
        result = HilResult("realtime" if self.realtime else "lockstep", s, [], [], rows, [], frames, timing, sp, stop, bus_load,
                           None, cycles=cycles, wall_time=wall)
        result.extra["cycle_times"] = {"work": np.array(works), "busy": np.array(busy), "jitter": np.array(jitter),
                                       "nmpc": np.array(mpc_cycles, dtype=bool)}
        return result

    def _plant_q(self) -> np.ndarray | None:
        sim = self.sim
        if sim is None or not sim.history["q"]:
            return None
        return sim.history["q"][-1]


SLEEP_MARGIN = 200e-6
"""Real time: the pacing sleeps until this long before the due time (the sleep overshoots by
~60 us on the development machine), then spins on ``perf_counter``."""


SLEEP_MARGIN_FIFO = 60e-6
"""The same under SCHED_FIFO (no timer slack: the sleep overshoots by ~12 us, 28 us at p99.9)."""


def _wait_until(due: float, idle: Callable[[float], None] | None = None, margin: float = SLEEP_MARGIN) -> None:
    """Until ``due`` (perf_counter s): first ``idle(until)`` (the CAN log's writing), then sleep,
    then spin."""
    clock = time.perf_counter
    if idle is not None and due - clock() > 2 * margin:
        idle(due - 1.5 * margin)
    left = due - clock()
    if left > 1.25 * margin:
        time.sleep(left - margin)
    while clock() < due:
        pass


def _timing(realtime: bool, dt: float, periods: list[float], works: list[float], busy: list[float], jitter: list[float],
            mpc_cycles: list[bool]) -> dict[str, Any]:
    if realtime:
        p = np.array(periods) if periods else np.array([dt])
        j = np.abs(np.array(jitter)) if jitter else np.zeros(1)
        w = np.array(works) if works else np.zeros(1)
        b = np.array(busy) if busy else np.zeros(1)
        misses = int(np.sum(w > dt))
        return {"mode": "realtime", "period_mean": float(p.mean()), "period_min": float(p.min()), "period_max": float(p.max()),
                "jitter_p99": float(np.percentile(j, 99)), "jitter_max": float(j.max()), "deadline_misses": misses,
                "deadline_miss_ratio": misses / max(1, len(w)), "work_mean": float(w.mean()), "work_p99": float(np.percentile(w, 99)),
                "work_max": float(w.max()), "busy_mean": float(b.mean()), "busy_p99": float(np.percentile(b, 99)),
                "busy_over_cycle": int(np.sum(b > dt)),
                **_split(w, mpc_cycles, dt),
                "note": "period: between SYNCs; jitter: SYNC send time - due time; deadline miss: a cycle's work "
                        "(SYNC to the last RPDO sent) longer than the drive cycle; busy: SYNC to the end of the cycle's "
                        "bookkeeping (log row, records), before the idle time in which the CAN log is written"}
    w = np.array(busy) if busy else np.zeros(1)
    return {"mode": "lockstep", "period_mean": float(w.mean()), "period_min": float(w.min()), "period_max": float(w.max()),
            "jitter_p99": float(np.percentile(np.abs(w - w.mean()), 99)), "deadline_misses": int(np.sum(w > dt)),
            "deadline_miss_ratio": float(np.mean(w > dt)),
            "note": "lockstep: wall-clock compute time per simulated drive cycle (no pacing); deadline_misses counts "
                    "cycles that took longer than the drive cycle, as information"}


def _split(w: np.ndarray, mpc_cycles: list[bool], dt: float) -> dict[str, Any]:
    """Work of the cycles that took an NMPC step and of the others (the loop's ``cmd.mpc``)."""
    m = np.array(mpc_cycles[:len(w)], dtype=bool)
    if len(m) != len(w) or not m.any():
        return {}
    out = {}
    for name, sel in (("nmpc", m), ("other", ~m)):
        if sel.any():
            out[f"work_{name}_cycles"] = {"count": int(sel.sum()), "mean": float(w[sel].mean()),
                                          "p99": float(np.percentile(w[sel], 99)), "misses": int(np.sum(w[sel] > dt))}
    return out


def _frames(master: Cia402Master, s: HilSettings) -> dict[str, Any]:
    per = {nid: {"sent": master.sent[nid], "received": master.received[nid], "lost": master.lost[nid], "late": master.late_frames[nid]}
           for nid in s.node_ids}
    return {"sent": sum(v for v in master.sent.values()), "received": sum(master.received.values()) + master.received_other,
            "lost": sum(master.lost.values()), "late": sum(master.late_frames.values()),
            "broadcast_sent": master.sent["broadcast"], "per_node": per,
            "note": "master's view: sent and received by its bus handle; lost = TPDOs expected in their cycle and not "
                    "received fresh in it (late and repeated ones included)"}


def _bus_load(frame_log: FrameLog, cycles: int, dt: float, bitrate: int) -> dict[str, Any]:
    nominal, worst = frame_log.bits
    T = max(cycles, 1) * dt
    return {"bitrate": bitrate, "nominal": nominal / T / bitrate, "worst_case": worst / T / bitrate,
            "note": "bits of every logged frame (11-bit id, classical CAN, 3-bit intermission; worst case with "
                    "maximal bit stuffing) per second of HIL time over the bit rate"}

