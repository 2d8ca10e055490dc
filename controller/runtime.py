"""The one closed loop of ``hexapod simulate``, ``hexapod hil`` (lockstep and real time), the tests
and the benchmarks: a controller, a link to the machine, a clock, a supervisor and a recorder.

>>> run_cycles(loop, DirectLink(plant, servo, Q0), Clock(cycle), Supervisor(cycles), recorder := Recorder(loop))

Drive cycle k (:func:`run_cycles`): the clock gives t = k * cycle (lockstep: at once; real time:
when due); the link reads the machine, the supervisor inspects the reading (events, stop
requests), the controller steps, the supervisor turns its command into the order the link
writes, and the recorder keeps the log row. The links are
:class:`hexapod.controller.sim.link.DirectLink` (in process) and :class:`hexapod.hil.link.CanLink`.
"""

from __future__ import annotations

import math
import os
import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from .loop import CommandLike, LoopLike

__all__ = ["Clock", "EndKind", "Ending", "Link", "Reading", "RealtimeClock", "Recorder", "Samples", "Supervisor", "run_cycles", "stats"]


def stats(x: Sequence[float] | np.ndarray, keys: Sequence[str] = ("median", "p99", "max")) -> dict[str, float | None]:
    """The named statistics of x (mean, min, max, median, p99, ...: pN is the Nth percentile);
    None each when x is empty."""
    a = np.asarray(x, dtype=float)
    if not a.size:
        return {k: None for k in keys}
    fn = {"mean": np.mean, "min": np.min, "max": np.max, "median": np.median}
    return {k: float(fn[k](a) if k in fn else np.percentile(a, float(k[1:]))) for k in keys}


@dataclass(slots=True)
class Reading:
    """What the link read from the machine in one cycle."""

    theta: np.ndarray | None
    """The six positions for the controller, m; None without a complete fresh reading (the
    estimator bridges the cycle by prediction)."""
    Q_applied: np.ndarray
    """The forces applied over the last cycle, N."""
    theta_log: np.ndarray
    """The positions logged (the last complete reading; NaN before the first)."""
    fresh: Any = None
    """Link-specific freshness of the reading (the CAN link: which TPDOs came in this cycle)."""


class Link(Protocol):
    """The controller's connection to the six drives: ``write`` sends the supervisor's order and
    returns the forces to log (N); ``pose`` is the simulated machine's (None: a real one)."""

    def start(self) -> None: ...

    def read(self, k: int, t: float) -> Reading: ...

    def write(self, order: Any) -> np.ndarray: ...

    def pose(self) -> np.ndarray | None: ...

    def finish(self) -> None: ...


class Supervisor:
    """A run of ``cycles`` cycles with nothing to watch: the simulated machine in process, whose
    only stop is the controller's own. The HIL's watchdogs are
    :class:`hexapod.hil.supervisor.HilSupervisor`."""

    def __init__(self, cycles: int):
        self.cycles = int(cycles)  # of the requested run (the HIL adds its controlled stop after them)

    def begin(self, k: int, t: float) -> None:
        pass

    def inspect(self, t: float, reading: Reading) -> Reading:
        return reading

    def order(self, t: float, cmd: CommandLike) -> Any:  # what the link writes
        return cmd

    def finished(self, k: int, t: float) -> bool:  # after k cycles, the last at t
        return k >= self.cycles

    def abort(self, t: float, reason: str) -> None:
        """The cycles end at t before their end (:class:`Ending`); the HIL's quick-stops the drives."""

    def interrupt(self, t: float) -> bool:
        """Ctrl-C at t: True to go on cycling through a controlled stop (the HIL's: the machine
        brought to rest, then a quick stop), False to end the cycles now (the simulated machine
        in process, with nothing to protect)."""
        return False


SLEEP_MARGIN, SLEEP_MARGIN_FIFO = 200e-6, 60e-6
"""Real time: the pacing sleeps until this long before the due time (more than the sleep's
overshoot; less under SCHED_FIFO, without timer slack), then spins on ``perf_counter``."""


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


BLOCK_ROWS = 16384
"""Rows a :class:`Recorder` holds before it hands them to its consumers (the summary's
statistics, the plots' decimation) as one block: a run of up to this many cycles is summarised
from one block, exactly as from the whole log."""

FLUSH_ROWS = 100
"""A streamed log is handed to the operating system every this many rows (lockstep; in real
time: in each cycle's idle time): a killed run keeps its log up to the last of them."""


HIST_LOW, HIST_RATIO, HIST_HIGH = 1e-7, 1.001, 100.0
"""The histogram of :class:`Samples` beyond its exact part: geometric bins 0.1 % wide from
0.1 µs to 100 s, one more below (values under 0.1 µs, taken as 0) and one above (taken as 100 s)."""
HIST_BINS = int(math.ceil(math.log(HIST_HIGH / HIST_LOW) / math.log(HIST_RATIO)))

FOLD_TIME = 0.3e-3
"""Real time: the clock folds cycle times only with at least this long left before the next
cycle is due (a fold of :attr:`Samples.FOLD_EVERY` values takes well under it)."""


class Samples:
    """Durations of the cycles (s, >= 0), one a cycle, in bounded memory: count, sum, min and max
    exactly; the values themselves while at most ``exact`` came (None: all are kept), so that the
    statistics of :func:`stats` are exactly numpy's; beyond, the values are folded into a
    histogram (:data:`HIST_RATIO`) and a percentile is the geometric middle of its bin (within
    0.05 % of the exact value; 0 below 0.1 µs). The owner folds when :meth:`due` says so, at a
    time of its choosing (the clock: :data:`Samples.FOLD_EVERY` values of one series before
    waiting for the next cycle); an append folds all only when four times ``exact`` values wait."""

    FOLD_EVERY = 1024
    """Values folded at a time (by the clock) once the exact part is full."""

    def __init__(self, exact: int | None = None):
        self.exact = exact
        self._values = array("d")
        self.hist: np.ndarray | None = None
        self.n = 0  # values folded into the histogram
        self.total, self.low, self.high = 0.0, math.inf, -math.inf

    def append(self, value: float) -> None:
        self._values.append(value)
        if self.exact is not None and len(self._values) >= 4 * max(self.exact, self.FOLD_EVERY):
            self.fold()

    def due(self) -> bool:
        """Values wait to be folded: the exact part is full, or FOLD_EVERY came after it."""
        return self.exact is not None and len(self._values) >= (self.exact if self.hist is None else self.FOLD_EVERY)

    def __len__(self) -> int:
        return self.n + len(self._values)

    def values(self) -> np.ndarray:
        """Every value (only while none was folded: ``exact`` None or not reached)."""
        if self.hist is not None:
            raise RuntimeError("Samples.values: the values beyond the exact part were folded into a histogram")
        return np.array(self._values)

    def fold(self, most: int | None = None) -> None:
        """The values kept (the first ``most`` of them) into the histogram."""
        k = len(self._values) if most is None else min(int(most), len(self._values))
        if not k:
            return
        a = np.array(self._values[:k])
        del self._values[:k]
        if self.hist is None:
            self.hist = np.zeros(HIST_BINS + 2, dtype=np.int64)
        self.n += len(a)
        self.total += float(np.sum(a))
        self.low, self.high = min(self.low, float(np.min(a))), max(self.high, float(np.max(a)))
        self.hist += np.bincount(_bins(a), minlength=len(self.hist))

    def stats(self, keys: Sequence[str], deviation_from: float | None = None) -> dict[str, float | None]:
        """:func:`stats` of the values (of ``|value - deviation_from|`` with that), [0.0] when
        there are none."""
        if self.hist is None:
            a = np.array(self._values) if len(self._values) else np.zeros(1)
            return stats(a if deviation_from is None else np.abs(a - deviation_from), keys)
        self.fold()
        mids = np.concatenate([[0.0], HIST_LOW * HIST_RATIO ** (np.arange(HIST_BINS) + 0.5), [HIST_HIGH]])
        counts = self.hist
        if deviation_from is not None:
            mids = np.abs(mids - deviation_from)
            order = np.argsort(mids, kind="stable")
            mids, counts = mids[order], counts[order]
        out: dict[str, float | None] = {}
        for k in keys:
            if deviation_from is None and k in ("mean", "min", "max"):
                out[k] = {"mean": self.total / self.n, "min": self.low, "max": self.high}[k]
            elif k == "mean":
                out[k] = float(np.sum(mids * counts) / self.n)
            else:
                q = {"median": 50.0, "min": 0.0, "max": 100.0}.get(k)
                out[k] = _hist_percentile(mids, counts, float(k[1:]) if q is None else q, self.n)
        return out


def _bins(a: np.ndarray) -> np.ndarray:
    """The histogram bin of each value (0: below 0.1 µs; HIST_BINS + 1: 100 s and more)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        i = np.floor(np.log(np.maximum(a, 0.0) / HIST_LOW) / math.log(HIST_RATIO)) + 1
    return np.clip(np.nan_to_num(i, nan=0.0, neginf=0.0), 0, HIST_BINS + 1).astype(np.int64)


def _hist_percentile(values: np.ndarray, counts: np.ndarray, p: float, n: int) -> float:
    """numpy's (linear) percentile of ``n`` values given as sorted distinct ``values`` with
    their ``counts``."""
    h = (n - 1) * p / 100.0
    lo, hi = math.floor(h), math.ceil(h)
    cum = np.cumsum(counts)
    a, b = values[np.searchsorted(cum, lo, side="right")], values[np.searchsorted(cum, hi, side="right")]
    return float(a + (b - a) * (h - lo))


class Clock:
    """Lockstep: the run's time is k * cycle, set at the start of cycle k; the wall-clock compute
    time of each cycle is recorded (:class:`Samples`: ``keep`` every value, else exactly the first
    :data:`BLOCK_ROWS` and a histogram beyond, memory that does not grow with the cycles)."""

    realtime = False

    def __init__(self, cycle: float, keep: bool = False):
        self.cycle = float(cycle)
        self.t = 0.0
        self.origin: float | None = None
        self.stamp = self.started = self.wall = 0.0
        """The CAN log's time of this cycle, its perf_counter start, the cycles' wall time (s)."""
        self.keep = bool(keep)
        exact = None if keep else BLOCK_ROWS
        self.works, self.busy, self.jitter, self.periods = (Samples(exact) for _ in range(4))
        """Per cycle, s: SYNC to the order written, to the end of the cycle's bookkeeping; real
        time: |start - due|, start - the last start."""
        self.split = {True: Samples(exact), False: Samples(exact)}
        """The works of the cycles with an NMPC step (True) and of the others."""
        self.misses = {True: 0, False: 0}
        """Works longer than the cycle, of the cycles with an NMPC step and of the others."""
        self.busy_over = 0
        self.nmpc = bytearray()
        """Per cycle (``keep`` only): 1 when it took an NMPC step."""

    def now(self) -> float:  # the run's time, s (what the master and the fault injection see)
        return self.t

    def start(self) -> None:
        self._wall0 = time.perf_counter()

    def tick(self, k: int) -> float:
        t = k * self.cycle
        self.fold_one()
        self.started = time.perf_counter()
        self.t = self.stamp = t
        return t

    def fold_one(self) -> None:
        """Fold :attr:`Samples.FOLD_EVERY` values of the first series whose values are due
        (:meth:`Samples.due`), outside the cycles' work."""
        for series in (self.works, self.busy, self.jitter, self.periods, self.split[True], self.split[False]):
            if series.due():
                series.fold(Samples.FOLD_EVERY)
                return

    def worked(self, mpc: bool = False) -> None:  # the order is written; mpc: the cycle took an NMPC step
        w = time.perf_counter() - self.started
        self.works.append(w)
        self.split[mpc].append(w)
        if w > self.cycle:
            self.misses[mpc] += 1
        if self.keep:
            self.nmpc.append(mpc)

    def done(self) -> None:  # the log row is kept
        b = time.perf_counter() - self.started
        self.busy.append(b)
        if b > self.cycle:
            self.busy_over += 1

    def stop(self) -> None:
        self.wall = time.perf_counter() - self._wall0

    def cycle_times(self) -> dict[str, np.ndarray]:
        """Per cycle (``keep``): work, busy, jitter (signed: start - due), nmpc."""
        return {"work": self.works.values(), "busy": self.busy.values(), "jitter": self.jitter.values(),
                "nmpc": np.array(self.nmpc, dtype=bool)}

    def timing(self) -> dict[str, Any]:
        s = self.busy.stats(("mean", "min", "max"))
        n = len(self.busy)
        return {"mode": "lockstep", "period_mean": s["mean"], "period_min": s["min"], "period_max": s["max"],
                "jitter_p99": self.busy.stats(("p99",), deviation_from=s["mean"])["p99"],
                "deadline_misses": self.busy_over, "deadline_miss_ratio": self.busy_over / max(1, n),
                "note": "lockstep: wall-clock compute time per simulated drive cycle (no pacing); deadline_misses counts "
                        "cycles that took longer than the drive cycle, as information" + _folded(self.busy)}


def _folded(*samples: Samples) -> str:
    return (f"; percentiles of the cycles beyond the first {BLOCK_ROWS} from a histogram in bins 0.1 % wide "
            "(docs/outputs.md)") if any(x.hist is not None for x in samples) else ""


class RealtimeClock(Clock):
    """Real time: cycle k starts when the wall clock reaches origin + k * cycle (sleep, then spin;
    ``idle(until)`` runs in the time left first: the CAN log's writing); the run's time is the
    wall clock from the origin."""

    realtime = True

    def __init__(self, cycle: float, idle: Callable[[float], None] | None = None, keep: bool = False):
        super().__init__(cycle, keep)
        self.idle = idle
        self.margin = SLEEP_MARGIN
        self._last_start: float | None = None
        self._signed = array("d") if keep else None

    def now(self) -> float:
        if self.origin is None:
            return self.t
        return time.perf_counter() - self.origin

    def start(self) -> None:
        fifo = hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) == getattr(os, "SCHED_FIFO", -1)
        self.margin = SLEEP_MARGIN_FIFO if fifo else SLEEP_MARGIN
        super().start()
        self.origin = self._wall0 + 2 * self.cycle

    def tick(self, k: int) -> float:
        t = k * self.cycle
        due = self.origin + t
        if due - time.perf_counter() > FOLD_TIME:  # time to spare before the cycle: a fold
            self.fold_one()
        _wait_until(due, self.idle, self.margin)
        self.started = start = time.perf_counter()
        self.jitter.append(abs(start - due))
        if self._signed is not None:
            self._signed.append(start - due)
        if self._last_start is not None:
            self.periods.append(start - self._last_start)
        self._last_start = start
        self.stamp = start - self.origin
        return t

    def cycle_times(self) -> dict[str, np.ndarray]:
        out = super().cycle_times()
        out["jitter"] = np.array(self._signed if self._signed is not None else [])
        return out

    def timing(self) -> dict[str, Any]:
        dt = self.cycle
        p = self.periods.stats(("mean", "min", "max")) if len(self.periods) else stats([dt], ("mean", "min", "max"))
        j = self.jitter.stats(("p99", "max"))
        ws, bs = self.works.stats(("mean", "p99", "max")), self.busy.stats(("mean", "p99"))
        misses = self.misses[True] + self.misses[False]
        return {"mode": "realtime", "period_mean": p["mean"], "period_min": p["min"], "period_max": p["max"],
                "jitter_p99": j["p99"], "jitter_max": j["max"], "deadline_misses": misses,
                "deadline_miss_ratio": misses / max(1, len(self.works)), "work_mean": ws["mean"], "work_p99": ws["p99"],
                "work_max": ws["max"], "busy_mean": bs["mean"], "busy_p99": bs["p99"], "busy_over_cycle": self.busy_over,
                **self._split(),
                "note": "period: between SYNCs; jitter: SYNC send time - due time; deadline miss: a cycle's work "
                        "(SYNC to the last RPDO sent) longer than the drive cycle; busy: SYNC to the end of the cycle's "
                        "bookkeeping (log row, records), before the idle time in which the CAN log is written"
                        + _folded(self.periods, self.jitter, self.works, self.busy)}

    def _split(self) -> dict[str, Any]:
        """Work of the cycles that took an NMPC step and of the others (the loop's ``cmd.mpc``)."""
        if not len(self.split[True]):
            return {}
        out = {}
        for name, key in (("nmpc", True), ("other", False)):
            sel = self.split[key]
            if len(sel):
                out[f"work_{name}_cycles"] = {"count": len(sel), **sel.stats(("mean", "p99")), "misses": self.misses[key]}
        return out


class EndKind(Enum):
    INTERRUPTED = "interrupted"
    """KeyboardInterrupt (Ctrl-C)."""
    FAILED = "failed"
    """The controller or the simulated machine raised (a solver failure, the plant leaving its
    model's domain)."""


@dataclass(frozen=True)
class Ending:
    """Why the cycles ended before the supervisor ended them, in the cycle of time ``time`` (its
    row not logged when it raised in the cycle's work; an interruption between cycles can leave it
    logged)."""

    kind: EndKind
    time: float
    reason: str


class Recorder:
    """The loop's log rows, whether each cycle took an NMPC step, and (``setpoints=True``) the
    setpoints commanded.

    The rows are gathered in blocks of :data:`BLOCK_ROWS`; each block goes to ``stream`` (a
    :class:`~hexapod.models.fileio.CsvStream`, flushed every :data:`FLUSH_ROWS` rows) and to each
    of ``consumers`` (``consumer(block, columns)``), and is kept for :meth:`log` only with
    ``keep`` (the default without a stream): a streamed run's memory does not grow with its
    rows. ``defer=True`` (real time): :meth:`record` only stores the row; the stream and the
    consumers get it in :meth:`idle` (the cycle's idle time), in small pieces."""

    def __init__(self, loop: LoopLike, setpoints: bool = False, *, stream: Any = None,
                 consumers: Sequence[Callable[[np.ndarray, Sequence[str]], None]] = (), keep: bool | None = None,
                 defer: bool = False, block_rows: int = BLOCK_ROWS, flush_rows: int = FLUSH_ROWS):
        self.loop = loop
        self.columns = list(loop.columns)
        self.stream = stream
        self.consumers = list(consumers)
        self.keep = stream is None if keep is None else bool(keep)
        self.defer = bool(defer)
        self.block_rows, self.flush_rows = int(block_rows), int(flush_rows)
        self.count = 0
        """Rows recorded."""
        self.t_first = self.t_last = math.nan
        """The time of the first and of the last row recorded, s."""
        self.mpc = bytearray()
        """Per cycle (``keep`` only): 1 when it took an NMPC step."""
        self.ending: Ending | None = None
        """Set by :func:`run_cycles` when the cycles ended early (None: the supervisor ended them)."""
        self._sp: tuple[list, list, list, list] | None = ([], [], [], []) if setpoints else None
        self._buf: np.ndarray | None = None
        self._n = self._consumed = 0
        self._start = 0  # the number of the block's first row
        self._kept: list[np.ndarray] = []

    @property
    def rows(self) -> list[list[float]]:
        """The rows kept (``keep``), as lists."""
        return self.log().tolist()

    def record(self, t: float, plant_q: np.ndarray | None, theta: np.ndarray, Q: np.ndarray, cmd: CommandLike) -> None:
        buf = self._buf
        if buf is None:
            buf = self._buf = np.empty((self.block_rows, len(self.columns)))
        buf[self._n] = self.loop.log_row(t, plant_q, theta, Q, cmd)
        if not self.count:
            self.t_first = float(buf[self._n, 0])
        self.t_last = float(buf[self._n, 0])
        self._n += 1
        self.count += 1
        if self.keep:
            self.mpc.append(cmd.mpc is not None)
        if self._sp is not None:
            ts, th, dth, ff = self._sp
            ts.append(t)
            th.append(np.array(cmd.theta, dtype=float))
            dth.append(np.array(cmd.dtheta, dtype=float))
            ff.append(np.array(cmd.Q_ff, dtype=float))
        if self._n == self.block_rows:
            self._end_block()
        elif not self.defer and self.stream is not None and self.count - self.stream.rows >= self.flush_rows:
            self._write()

    def _write(self) -> None:
        """The rows not in the stream yet (the stream's count decides: a Ctrl-C between two
        steps writes no row twice), then a flush."""
        if self.stream is not None:
            done = self.stream.rows - self._start
            if done < self._n:
                self.stream.write(self._buf[done:self._n])
            self.stream.flush()

    def _consume(self, upto: int) -> None:
        if self._consumed < upto:
            block = self._buf[self._consumed:upto]
            for consumer in self.consumers:
                consumer(block, self.columns)
            if self.keep:
                self._kept.append(block.copy())
        self._consumed = upto

    def _end_block(self) -> None:
        self._write()
        self._consume(self._n)
        self._new_block()

    def _new_block(self) -> None:
        self._start += self._n
        self._n = self._consumed = 0

    def idle(self, until: float | None = None, piece: int = 32) -> None:
        """Real time (``defer``): stream the rows recorded since the last call and hand them to
        the consumers ``piece`` rows at a time until ``time.perf_counter()`` passes ``until``."""
        self._write()
        while self._consumed < self._n:
            self._consume(min(self._n, self._consumed + piece))
            if until is not None and time.perf_counter() >= until:
                return
        if self._n:
            self._new_block()

    def finish(self) -> None:
        """Every row recorded to the stream (flushed) and the consumers."""
        if self._buf is not None:
            self._end_block()
        if self.stream is not None:
            self.stream.flush()

    def log(self) -> np.ndarray:
        """(cycles, len(loop.columns)) floats of the rows kept (``keep``); solve_time is NaN
        between NMPC steps."""
        if not self.keep:
            raise RuntimeError("Recorder.log: the rows were streamed, not kept (keep=False)")
        parts = [*self._kept]
        if self._buf is not None and self._consumed < self._n:
            parts.append(self._buf[self._consumed:self._n])
        if not parts:
            return np.zeros((0, len(self.columns)))
        return np.concatenate(parts) if len(parts) > 1 else parts[0].copy()

    def setpoints(self) -> dict[str, np.ndarray]:
        """Per cycle: t, theta, dtheta, Q_ff (what the loop commanded; those not taken yet)."""
        ts, th, dth, ff = self._sp if self._sp is not None else ([], [], [], [])
        return {"t": np.array(ts), "theta": np.array(th).reshape(-1, 6), "dtheta": np.array(dth).reshape(-1, 6),
                "Q_ff": np.array(ff).reshape(-1, 6)}

    def take_setpoints(self) -> dict[str, np.ndarray]:
        """:meth:`setpoints`, no longer kept (a streamed run takes them as it goes)."""
        out = self.setpoints()
        if self._sp is not None:
            self._sp = ([], [], [], [])
        return out


def run_cycles(loop: LoopLike, link: Link, clock: Clock, supervisor: Supervisor, recorder: Recorder,
               on_cycle: Callable[[int, int, CommandLike], None] | None = None) -> int:
    """The closed loop (module docstring) until the supervisor ends it; returns the cycles run.

    A KeyboardInterrupt first asks the supervisor for a controlled stop (:meth:`Supervisor.interrupt`;
    the HIL's goes on cycling until the machine is at rest, then quick-stops); otherwise, or at a
    second one, or at a :class:`~hexapod.models.exceptions.HexapodError`, the cycles end there
    (``recorder.ending``; the loop stops with that reason, the supervisor aborts); the rows before
    that cycle stay in the recorder. An OSError (the streamed log's disk full) stops the loop and
    the supervisor alike, then propagates."""
    from hexapod.models.exceptions import HexapodError

    link.start()
    clock.start()
    tick, begin, inspect, read, step, order, write = (clock.tick, supervisor.begin, supervisor.inspect, link.read, loop.step,
                                                     supervisor.order, link.write)
    k, t = 0, 0.0
    interrupted_at: float | None = None
    try:
        while True:
            try:
                t = tick(k)
                begin(k, t)
                reading = inspect(t, read(k, t))
                cmd = step(t, reading.theta, reading.Q_applied)
                Q = write(order(t, cmd))
                clock.worked(cmd.mpc is not None)
                recorder.record(t, link.pose(), reading.theta_log, Q, cmd)
                clock.done()
                if on_cycle is not None:
                    on_cycle(k, supervisor.cycles, cmd)
                k += 1
                if supervisor.finished(k, t):
                    break
            except KeyboardInterrupt:
                # the first Ctrl-C: a controlled stop where the supervisor has one (the cycles go
                # on from the next whole one); a second, or none to make: the cycles end now
                if interrupted_at is not None or not supervisor.interrupt(t):
                    raise
                interrupted_at = float(t)
                k = recorder.count
        if interrupted_at is not None:
            recorder.ending = Ending(EndKind.INTERRUPTED, interrupted_at, "interrupted")
    except (KeyboardInterrupt, HexapodError) as err:
        interrupted = isinstance(err, KeyboardInterrupt)
        when = float(t) if interrupted_at is None else interrupted_at
        recorder.ending = Ending(EndKind.INTERRUPTED if interrupted else EndKind.FAILED, when,
                                 "interrupted" if interrupted else str(err))
        k = recorder.count
        loop.stop(t, recorder.ending.reason)
        supervisor.abort(t, recorder.ending.reason)
    except OSError as err:  # the log's disk full, a bus's socket: the machine is stopped, then the error goes on
        recorder.ending = Ending(EndKind.FAILED, float(t), str(err))
        loop.stop(t, recorder.ending.reason)
        supervisor.abort(t, recorder.ending.reason)
        raise
    finally:
        clock.stop()
        link.finish()
    recorder.finish()
    return k
