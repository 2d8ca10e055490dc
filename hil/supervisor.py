"""The HIL's supervision: what the master sees each cycle becomes events and stop requests.

- feedback is *fresh* when it carries this SYNC's counter and is not a repeat of the previous
  frame. The loop gets the six positions only when all six are fresh; otherwise ``None``: the
  estimator bridges the gap by prediction (counted, and each gap is an event);
- a node without fresh feedback for more than ``max_gap`` cycles, a heartbeat not heard for
  ``heartbeat_timeout``, an EMCY, a drive leaving OPERATION ENABLED, or the bus failing cause a
  controlled stop (``loop.stop``): jerk-limited deceleration to rest by the setpoints, then the
  quick stop command; the run ends ``stop_tail`` after rest;
- late (older counter) and repeated (stale) feedback, readings the estimator rejects (a spike),
  a position jump faster than the velocity limit and a setpoint clipped into the stroke are
  events.

Phases: ``run`` -> ``stopping`` (a stop was requested) -> ``halted`` (the setpoints at rest:
disable operation after a normal end, else quick stop) -> the end; ``off`` when the bus failed
(the master stops transmitting).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from hexapod.controller.loop import CommandLike, LoopLike
from hexapod.controller.runtime import Reading, Supervisor
from hexapod.models import Machine

from .exceptions import HilError
from .master import Cia402Master
from .protocol import SW_FOLLOWING_ERROR, Controlword, DriveState, state_from_statusword
from .settings import HilSettings

__all__ = ["Event", "Events", "HilSupervisor", "Order", "Phase", "REST_CYCLES"]

REST_CYCLES = 5
"""Normal end: readings in a row below ``rest_velocity`` that make the platform at rest."""


class Phase(StrEnum):
    """The phases of a HIL run (module docstring)."""

    RUN = "run"
    STOPPING = "stopping"
    HALTED = "halted"
    OFF = "off"
    """The bus failed: the master no longer transmits."""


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


class Events:
    """The run's events in the order they were seen."""

    def __init__(self) -> None:
        self.items: list[Event] = []

    def add(self, t: float, kind: str, node: int | None, reaction: str, detail: str = "", source: str = "master") -> None:
        self.items.append(Event(t, kind, node, reaction, source, detail))


@dataclass(slots=True)
class Order:
    """What the master sends the drives this cycle."""

    controlword: int
    theta: list[float]
    """Targets, m (inside the stroke)."""
    Q_ff: list[float]
    send: bool
    """False once the bus has failed."""


class HilSupervisor(Supervisor):
    """The watchdogs and the phases of a HIL run (module docstring)."""

    def __init__(self, machine: Machine, settings: HilSettings, master: Cia402Master, loop: LoopLike, duration: float,
                 events: Events):
        self.dt = float(machine.drive_cycle)
        super().__init__(int(math.ceil(duration / self.dt - 1e-9)))
        self.s, self.master, self.loop, self.events = settings, master, loop, events
        lim = machine.limits
        self.stroke, self.vmax = (lim.stroke_min, lim.stroke_max), lim.velocity
        self.phase, self.normal_end = Phase.RUN, False
        self.stop_reason: str | None = None
        self.stop_time = self.rest_time = self.end_time = None
        self.bridged = self.clipped = self._emcy_seen = self._gated = self._bus_errors_seen = 0
        self._bus_off, self._last_sws = False, None
        self._buses_off: set[int] = set()
        """Several buses: the buses seen failed (the others still carry the stop)."""
        self._gap, self._gap_start, self._last_pos = [0] * 6, [0.0] * 6, [None] * 6
        self._late, self._stale, self._hb_lost, self._fe = ([False] * 6 for _ in range(4))
        self._states: list[DriveState | None] = [DriveState.OPERATION_ENABLED] * 6
        self._loss_cycles = max(1, int(round(settings.loss_window / self.dt)))
        self._misses: list[collections.deque[int]] = [collections.deque() for _ in range(6)]
        """Per leg: the cycles without fresh feedback within the loss window."""
        self._loss_hit = [False] * 6
        self._prev_theta: tuple[float, list[float]] | None = None
        self.speed = math.inf
        """The largest actuator speed between the last two readings, m/s."""
        self._settled = 0
        self.disable_time: float | None = None
        self.orders: list[tuple[float, np.ndarray, int]] = []
        """Per cycle: its time, the targets and the controlword sent (those not taken yet:
        :meth:`take_orders`)."""
        self.last_sent: np.ndarray | None = None

    def request_stop(self, t: float, reason: str) -> str:
        """Controlled stop of all drives (once); returns the reaction text for the event."""
        if self.phase == Phase.RUN:
            self.phase = Phase.STOPPING
            self.stop_reason, self.stop_time = reason, t
            self.loop.stop(t, reason)
            return "controlled stop of all drives (jerk-limited to rest, then quick stop)"
        return f"already stopping ({self.stop_reason})"

    def interrupt(self, t: float) -> bool:
        """Ctrl-C: the controlled stop (jerk-limited to rest, then the quick stop), the cycles going
        on through it; while already stopping, the cycles go on as they were."""
        if self.phase == Phase.OFF:
            return False
        self.events.add(t, "interrupted", None, self.request_stop(t, "interrupted"), "Ctrl-C")
        return True

    def begin(self, k: int, t: float) -> None:
        if self.phase == Phase.RUN and self.loop.stopping:
            # the controller stopped itself (its watchdogs: tracking error, estimator restarts;
            # repeated solver failures): the run's stop, with the controller's reason and time
            reason = str(self.loop.stop_reason)
            self.events.add(t, "controller_stop", None, self.request_stop(t, reason), reason, source="controller")
            if self.loop.stop_time is not None:
                self.stop_time = float(self.loop.stop_time)
        if self.phase == Phase.RUN and k >= self.cycles:
            self.normal_end = True
            self.request_stop(t, "end of run")

    # -- what came in ---------------------------------------------------------------------------
    def inspect(self, t: float, reading: Reading) -> Reading:
        m = self.master
        if m.bus_failure is not None and not self._bus_off:
            self._bus_failed(t, m.bus_failure)
        elif len(m.bus_failures) > 1 and len(self._buses_off) < sum(f is not None for f in m.bus_failures):
            self._buses_failed(t)
        f1, f2 = reading.fresh
        sws = m.statusword
        quiet = (sws == self._last_sws and all(f1) and all(f2) and not any(self._gap) and not any(m.late)
                 and not any(self._late) and not any(m.repeated) and not any(self._stale))
        # quiet: every drive fresh and reporting the very statuswords already judged: no state
        # change, no following-error edge, no gap, nothing late or stale
        self._last_sws = list(sws) if all(f1) else None
        if not quiet:
            for leg in range(6):
                self._leg(t, leg, f1[leg])
        if self.phase != Phase.OFF:
            self._heartbeats(t)
        if self._emcy_seen < len(m.emcys):
            self._emcys(t)
        if self._bus_errors_seen < len(m.bus_errors):
            for _, state, detail in m.bus_errors[self._bus_errors_seen:]:
                self.events.add(t, "bus_state", None, "bus-off: the master stops transmitting" if state == "bus-off"
                                else "noted", f"{state}: {detail}")
            self._bus_errors_seen = len(m.bus_errors)
        if reading.theta is None:
            self.bridged += 1
        else:
            pos = reading.theta.tolist()
            self._plausible(t, pos)
            prev = self._prev_theta
            if prev is not None and t > prev[0]:
                self.speed = max(abs(a - b) for a, b in zip(pos, prev[1])) / (t - prev[0])
                self._settled = self._settled + 1 if self.speed < self.s.rest_velocity else 0
            self._prev_theta = (t, pos)
        return reading

    def _bus_failed(self, t: float, why: str) -> None:
        self._bus_off = True
        reaction = self.request_stop(t, f"bus failure: {why}")
        self.events.add(t, "bus_off", None, "master stops transmitting (the drives stop on the master heartbeat timeout); "
                        + reaction, why)
        self.phase = Phase.OFF
        self.end_time = t + self.s.stop_tail

    def _buses_failed(self, t: float) -> None:
        """One bus of several failed: its drives are lost to the master (no setpoints, no
        feedback: they stop on their own, on the RPDO deadline and the master's heartbeat); the
        machine makes its controlled stop on the others."""
        m = self.master
        for bus, why in enumerate(m.bus_failures):
            if why is None or bus in self._buses_off:
                continue
            self._buses_off.add(bus)
            nodes = ", ".join(map(str, m.bus_nodes[bus]))
            reaction = self.request_stop(t, f"bus failure on {m.bus_label(bus)}: {why}")
            self.events.add(t, "bus_off", None, f"the master stops transmitting on bus {bus + 1}; nodes {nodes} lost (they stop "
                            "on their RPDO deadline and the master heartbeat timeout); " + reaction, f"{m.bus_label(bus)}: {why}")

    def _leg(self, t: float, leg: int, fresh: bool) -> None:
        """One drive's feedback: gaps, state changes, following error, late and stale frames."""
        s, m, ev, nid = self.s, self.master, self.events, self.s.node_ids[leg]
        gap = self._gap[leg]
        if fresh:
            if gap:
                ev.add(self._gap_start[leg], "feedback_gap", nid,
                       f"bridged {gap} cycle(s) by the estimator's prediction" if gap <= s.max_gap
                       else f"{gap} cycle(s); controlled stop after {s.max_gap}")
            self._gap[leg] = 0
            sw = m.statusword[leg]
            st = state_from_statusword(sw)
            if st != self._states[leg]:
                name = getattr(st, "name", st)
                if self.phase == Phase.RUN and st != DriveState.OPERATION_ENABLED:
                    reaction = self.request_stop(t, f"node {nid} in {name}")
                else:
                    reaction = "noted"
                ev.add(t, "drive_state", nid, reaction, f"statusword 0x{sw:04X}: {name}")
                self._states[leg] = st
            fe = bool(sw & SW_FOLLOWING_ERROR)
            if fe and not self._fe[leg]:
                ev.add(t, "following_error", nid, "noted (the drive faults after 0x6066)", f"statusword 0x{sw:04X}")
            self._fe[leg] = fe
        else:
            self._missed(t, leg, nid)
            if gap == 0:
                self._gap_start[leg] = t
            gap = self._gap[leg] = gap + 1
            if gap == s.max_gap + 1 and self.phase != Phase.OFF:
                reaction = self.request_stop(t, f"no fresh feedback from node {nid} for {gap} cycles")
                ev.add(t, "feedback_gap_limit", nid, reaction, f"{gap} cycles > max_gap = {s.max_gap}")
        if m.late[leg] and not self._late[leg]:
            ev.add(t, "late_feedback", nid, "not used (older SYNC counter); bridged as a gap")
        self._late[leg] = m.late[leg]
        rep = m.repeated[leg]
        if rep and not self._stale[leg]:
            ev.add(t, "stale_feedback", nid, "not used (repeated frame); bridged as a gap")
        self._stale[leg] = rep

    def _missed(self, t: float, leg: int, nid: int) -> None:
        """The frame-loss watchdog: too many cycles without fresh feedback in the loss window, in
        gaps each short enough to bridge, stop the machine."""
        k = int(round(t / self.dt))
        misses = self._misses[leg]
        misses.append(k)
        while misses[0] <= k - self._loss_cycles:
            misses.popleft()
        # one gap alone is max_gap's business: the watchdog judges misses with fresh feedback between
        n, limit = len(misses), self.s.max_loss * self._loss_cycles
        if n > limit and n > self._gap[leg] + 1 and not self._loss_hit[leg] and self.phase != Phase.OFF:
            self._loss_hit[leg] = True
            reaction = self.request_stop(t, f"frame loss from node {nid}: {n} of {self._loss_cycles} cycles without fresh feedback")
            self.events.add(t, "frame_loss", nid, reaction,
                            f"{n} of the last {self._loss_cycles} cycles ({self.s.loss_window * 1e3:g} ms) > max_loss = {self.s.max_loss:g}")

    def _heartbeats(self, t: float) -> None:
        timeout, ids = self.s.heartbeat_timeout, self.s.node_ids
        ages = [t - (node.nmt.timestamp or 0.0) for node in self.master.nodes]  # s since last heard
        for leg in range(6):
            if ages[leg] > timeout + 1e-9 and not self._hb_lost[leg]:
                self._hb_lost[leg] = True
                reaction = self.request_stop(t, f"heartbeat of node {ids[leg]} lost")
                self.events.add(t, "heartbeat_timeout", ids[leg], reaction,
                                f"not heard for {ages[leg] * 1e3:.0f} ms > {timeout * 1e3:.0f} ms")
            elif self._hb_lost[leg] and ages[leg] <= timeout:
                self._hb_lost[leg] = False
                self.events.add(t, "heartbeat_back", ids[leg], "noted (the stop goes on)")

    def _emcys(self, t: float) -> None:
        emcys, ids = self.master.emcys, self.s.node_ids
        while self._emcy_seen < len(emcys):
            _, leg, code, reg = emcys[self._emcy_seen]
            self._emcy_seen += 1
            reaction = self.request_stop(t, f"EMCY 0x{code:04X} from node {ids[leg]}") if code & 0xFF00 else "noted (error reset)"
            self.events.add(t, "emcy", ids[leg], reaction, f"code 0x{code:04X}, error register 0x{reg:02X}")

    def _plausible(self, t: float, pos: list[float]) -> None:
        """A reading that jumped faster than the velocity limit allows is an event (it is still
        passed to the estimator, whose gate judges it)."""
        for leg in range(6):
            prev = self._last_pos[leg]
            if prev is not None:
                jump = abs(pos[leg] - prev[1])
                if jump > self.vmax * (t - prev[0]) + 1e-3:
                    self.events.add(t, "implausible_position", self.s.node_ids[leg], "passed to the estimator",
                                    f"jump {jump * 1e3:.3f} mm in {round((t - prev[0]) / self.dt)} cycle(s) from the last plausible reading")
                    continue
            self._last_pos[leg] = (t, pos[leg])

    # -- what goes out --------------------------------------------------------------------------
    def order(self, t: float, cmd: CommandLike) -> Order:
        gated = self.loop.estimator_rejections - self.bridged
        if gated > self._gated:
            self.events.add(t, "measurement_rejected", None, "rejected by the estimator (prediction used)",
                            f"{gated - self._gated} reading(s) gated")
            self._gated = gated
        if self.phase == Phase.STOPPING and cmd.stopping and float(np.max(np.abs(cmd.dtheta))) <= 1e-9:
            self.phase = Phase.HALTED
            self.rest_time = t
            if not self.normal_end:
                self.end_time = t + self.s.stop_tail
            self.events.add(t, "at_rest", None, "hold until the platform is at rest, then disable operation" if self.normal_end
                            else "quick stop command to all drives", f"setpoints at rest {t - self.stop_time:.3f} s after the stop request")
        if self.phase == Phase.HALTED and self.normal_end and self.disable_time is None:
            # the platform at rest (measured) before the power stages go off, or the wait's end
            rested = self._settled >= REST_CYCLES
            if rested or t - self.rest_time >= self.s.rest_timeout - 1e-12:
                self.disable_time = t
                self.end_time = t + 3 * self.dt
                self.events.add(t, "disable_operation", None, "disable operation" if rested else
                                "disable operation although still moving (rest_timeout)",
                                f"largest actuator speed {self.speed * 1e3:.3f} mm/s, {t - self.rest_time:.3f} s after the setpoints came to rest")
        if self.phase in (Phase.RUN, Phase.STOPPING) or (self.phase == Phase.HALTED and self.normal_end and self.disable_time is None):
            cw = Controlword.ENABLE_OPERATION
        else:
            cw = Controlword.DISABLE_OPERATION if self.normal_end else Controlword.QUICK_STOP
        wanted = cmd.theta.tolist()
        lo, hi = self.stroke
        sent = [min(max(v, lo), hi) for v in wanted]  # np.clip, for six values
        target = np.array(sent)
        if sent != wanted:
            self.clipped += 1
            self.events.add(t, "setpoint_outside_stroke", None, "clipped into the stroke",
                            f"max excess {float(np.max(np.abs(target - cmd.theta))) * 1e3:.4f} mm")
        self.orders.append((t, target, int(cw)))
        self.last_sent = target
        return Order(cw, sent, cmd.Q_ff.tolist(), self.phase != Phase.OFF)

    def take_orders(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The targets (n, 6) and controlwords (n,) sent in the cycles of ``times`` (the rows
        logged: an order is taken with its cycle's row; a cycle interrupted after its order and
        run again counts with its last order), no longer kept; the orders of later cycles stay."""
        n = len(times)
        sent, cws = np.full((n, 6), np.nan), np.zeros(n, dtype=np.int64)
        if not n:
            return sent, cws
        last = float(times[-1])
        done = 0
        by_time: dict[float, tuple[np.ndarray, int]] = {}
        for t, target, cw in self.orders:
            if t > last:
                break
            by_time[t] = (target, cw)
            done += 1
        del self.orders[:done]
        for i, t in enumerate(times.tolist()):
            got = by_time.get(t)
            if got is not None:
                sent[i], cws[i] = got
        return sent, cws

    def finished(self, k: int, t: float) -> bool:
        if self.end_time is not None and t >= self.end_time - 1e-12:
            return True
        if k > self.cycles + int(round(30.0 / self.dt)):
            raise HilError(f"the controlled stop did not come to rest within 30 s after the end of the run (phase {self.phase})")
        return False

    def abort(self, t: float, reason: str) -> None:
        """The cycles ended at t (Ctrl-C, an error): a quick stop to every drive if the bus still
        takes frames; the run's stop is this one."""
        self.stop_reason, self.stop_time, self.normal_end = reason, t, False
        if self.phase != Phase.OFF and self.last_sent is not None:
            try:
                self.master.send_setpoints(int(Controlword.QUICK_STOP), self.last_sent.tolist(), [0.0] * 6)
                self.events.add(t, "aborted", None, "quick stop command to all drives", reason)
            except Exception as err:  # noqa: BLE001 - the bus may be gone; the run's files are still written
                self.events.add(t, "aborted", None, "quick stop could not be sent", f"{reason}; {err}")
        self.phase = Phase.OFF

    def stop_record(self) -> dict[str, Any]:
        return {"reason": self.stop_reason, "time": self.stop_time, "at_rest": self.rest_time, "disabled": self.disable_time,
                "normal_end": self.normal_end,
                "bridged_cycles": self.bridged, "setpoints_clipped": self.clipped}
