"""The per-cycle records of a streamed HIL run, in memory that does not grow with its cycles.

>>> trace = HilTrace(machine, setpoints=rs.stream_csv("setpoints.csv", SETPOINT_COLUMNS, int_columns=SETPOINT_INT_COLUMNS))
>>> run_hil(..., log_stream=..., trace=trace)      # the runner hands it the records as the cycles run
>>> trace.setpoint_figures(), trace.saturations, trace.plot_setpoints()

A run held in memory keeps every cycle's setpoint, target sent, controlword and the simulated
drives' history (:attr:`hexapod.hil.runner.HilResult.setpoints`, ``.plant``). A streamed run
hands them, a few cycles at a time, to a :class:`HilTrace`: it writes them to ``setpoints.csv``
and ``drives.csv`` (docs/outputs.md), gathers the summary's setpoint figures and the force
saturations exactly as from the whole arrays, and keeps the rows of ``hil.png`` as an
:class:`~hexapod.models.figures.Envelope`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hexapod.models import Machine
from hexapod.models.figures import PLOT_ROWS, Envelope

__all__ = ["DRIVE_COLUMNS", "DRIVE_INT_COLUMNS", "SETPOINT_COLUMNS", "SETPOINT_INT_COLUMNS", "HilTrace",
           "setpoint_extremes"]

SETPOINT_COLUMNS = ["t", *(f"target{i}" for i in range(1, 7)), *(f"velocity{i}" for i in range(1, 7)),
                    *(f"Q_ff{i}" for i in range(1, 7)), "controlword"]
"""``setpoints.csv``: per loop cycle, the targets sent (the setpoints clipped into the stroke),
the setpoints' velocities, the force feed-forwards and the controlword."""
SETPOINT_INT_COLUMNS = ("controlword",)

DRIVE_COLUMNS = ["t", *(f"force{i}" for i in range(1, 7)), *(f"state{i}" for i in range(1, 7))]
"""``drives.csv``: per cycle of the simulated drives, the force each applied (its mean over the
cycle's servo periods) and its CiA 402 state."""
DRIVE_INT_COLUMNS = tuple(f"state{i}" for i in range(1, 7))

ORDERS = (("max_velocity", 1), ("max_acceleration", 2), ("max_jerk", 3))


def setpoint_extremes(theta: np.ndarray, sent: np.ndarray, dt: float) -> dict[str, float | None]:
    """Largest |velocity|, |acceleration| and |jerk| of the setpoints ``theta`` (cycles, 6) by
    finite differences over ``dt``, and the extent of the targets ``sent``."""
    acc = _Extremes(dt)
    acc.add(np.asarray(theta, dtype=float).reshape(-1, 6), np.asarray(sent, dtype=float).reshape(-1, 6))
    return acc.result()


class _Extremes:
    """:func:`setpoint_extremes` gathered chunk by chunk: each chunk's differences with the last
    three setpoints before it are those of the whole array, element by element."""

    def __init__(self, dt: float):
        self.dt = float(dt)
        self._tail = np.zeros((0, 6))
        self._max: dict[str, float] = {}
        self.sent_min: float | None = None
        self.sent_max: float | None = None

    def add(self, theta: np.ndarray, sent: np.ndarray) -> None:
        if len(theta):
            for name, order in ORDERS:
                th = np.concatenate([self._tail[len(self._tail) - min(order, len(self._tail)):], theta])
                if len(th) > order:
                    v = float(np.max(np.abs(np.diff(th, n=order, axis=0) / self.dt**order)))
                    old = self._max.get(name)
                    self._max[name] = v if old is None else float(np.maximum(old, v))  # NaN stays NaN, as np.max
            self._tail = np.concatenate([self._tail, theta])[-3:]
        if sent.size:
            lo, hi = float(np.min(sent)), float(np.max(sent))
            self.sent_min = lo if self.sent_min is None else float(np.minimum(self.sent_min, lo))
            self.sent_max = hi if self.sent_max is None else float(np.maximum(self.sent_max, hi))

    def result(self) -> dict[str, float | None]:
        out: dict[str, float | None] = {name: self._max.get(name, 0.0) for name, _ in ORDERS}
        out.update(sent_min=self.sent_min, sent_max=self.sent_max)
        return out


class HilTrace:
    """The setpoints, targets sent and drives' history of a streamed run (module docstring):
    ``setpoints`` and ``drives`` are the :class:`~hexapod.models.fileio.CsvStream` of
    ``setpoints.csv`` and ``drives.csv`` (None: not written); ``limit`` rows of each plot."""

    def __init__(self, machine: Machine, *, setpoints: Any = None, drives: Any = None, limit: int = PLOT_ROWS):
        self.machine = machine
        self.force_limit = float(machine.limits.force)
        self.setpoints_stream, self.drives_stream = setpoints, drives
        self._extremes = _Extremes(machine.drive_cycle)
        self._sent = Envelope(limit)  # t, target x 6
        self._force = Envelope(limit)  # t, force x 6
        self.setpoint_rows = self.drive_rows = 0
        """Cycles handed over so far."""
        self.saturations = 0
        """Drive cycles in which some drive's force reached its limit."""
        self.last_state: np.ndarray | None = None
        """The drives' CiA 402 states of their last cycle."""

    def add_setpoints(self, t: np.ndarray, theta: np.ndarray, dtheta: np.ndarray, Q_ff: np.ndarray, sent: np.ndarray,
                      controlword: np.ndarray) -> None:
        """Loop cycles (t (n,), the setpoints, their velocities and feed-forwards, the targets
        sent (n, 6), the controlwords (n,)), after those added before."""
        n = len(t)
        if not n:
            return
        self._extremes.add(theta, sent)
        self._sent.add(np.column_stack([t, sent]))
        if self.setpoints_stream is not None:
            self.setpoints_stream.write(np.column_stack([t, sent, dtheta, Q_ff, controlword]))
        self.setpoint_rows += n

    def add_drives(self, t: np.ndarray, force: np.ndarray, state: np.ndarray) -> None:
        """Cycles of the simulated drives (t (n,), force and state (n, 6)), after those added before."""
        n = len(t)
        if not n:
            return
        self.saturations += int(np.sum(np.any(np.abs(force) >= self.force_limit, axis=1)))
        self._force.add(np.column_stack([t, force]))
        if self.drives_stream is not None:
            self.drives_stream.write(np.column_stack([t, force, state]))
        self.drive_rows += n
        self.last_state = np.array(state[-1])

    def flush(self) -> None:
        for stream in (self.setpoints_stream, self.drives_stream):
            if stream is not None:
                stream.flush()

    def setpoint_figures(self) -> dict[str, Any]:
        """The summary's ``setpoints`` (:func:`hexapod.hil.report.setpoint_figures`)."""
        lim = self.machine.limits
        return {"limits": {"velocity": lim.velocity, "acceleration": lim.acceleration, "jerk": lim.jerk,
                           "stroke": [lim.stroke_min, lim.stroke_max]}, **self._extremes.result()}

    def plot_setpoints(self) -> dict[str, np.ndarray]:
        """t and sent (the targets) of ``hil.png``: the envelope of the targets sent."""
        rows = self._sent.rows()
        return {"t": rows[:, 0] if len(rows) else np.zeros(0), "sent": rows[:, 1:] if len(rows) else np.zeros((0, 6))}

    def plot_drives(self) -> dict[str, np.ndarray]:
        """t and force of ``hil.png``: the envelope of the drives' forces."""
        rows = self._force.rows()
        return {"t": rows[:, 0] if len(rows) else np.zeros(0), "force": rows[:, 1:] if len(rows) else np.zeros((0, 6))}
