"""The outputs of a closed-loop run, for ``hexapod simulate`` and ``hexapod hil`` alike.

>>> summary = summarise(log, model, loop, saturations)        # the tracking and constraint figures
>>> with ResultSet(out) as rs:
...     write_log(rs, "log.csv", loop.columns, log); rs.write_json("summary.json", summary)
...     save_figure(tracking_figure(log, title), rs.path("tracking.png"))

The summary's constraint figures are re-evaluated on the logged true poses by the model's
analysis function; tests re-check them with an independent numpy implementation. A streamed
run gathers them block by block (:class:`LogSummary`) and plots decimated rows
(:class:`PlotLog`). Both commands write their files through one
:class:`~hexapod.models.fileio.ResultSet` (all of a run or none).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hexapod.models import Model
from hexapod.models.figures import PLOT_ROWS, Envelope, figure, finish, limit_lines, save
from hexapod.models.fileio import ResultSet
from hexapod.models.kinematics import angle_between
from hexapod.models.limits import POSE_CHECKS

from .loop import LOG_COLUMNS
from .runtime import stats

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .loop import LoopLike

__all__ = ["ERROR_COLUMNS", "PLOT_ROWS", "LogSummary", "PlotLog", "constraints_figure", "margins_text", "save_figure", "subplots", "summarise", "tracking_figure", "write_log"]


class LogSummary:
    """The figures of :func:`summarise`, gathered block by block (``add(block, columns)``, a
    :class:`~hexapod.controller.runtime.Recorder` consumer) in memory that does not grow with
    the rows: sums and maxima, and the solve times (one float per NMPC step). From one block
    the figures are those of the whole log to the bit; over several, the RMS values add the
    blocks' sums of squares (equal to a few units in the last place).

    ``until``: only the rows of t < until count (the HIL's requested run, not its stop)."""

    def __init__(self, model: Model, until: float | None = None):
        self.model = model
        self.until = until
        self.rows = 0
        self.known = 0  # rows with a known plant pose
        self._sq = {"pos": 0.0, "ang": 0.0}
        self._max: dict[str, float] = {}
        self._solve = array("d")
        self._slack: float | None = None

    def _peak(self, key: str, value: Any) -> None:
        v = float(np.max(value))
        old = self._max.get(key)
        self._max[key] = v if old is None else float(np.maximum(old, v))  # NaN stays NaN, as np.max

    def add(self, log: np.ndarray, columns: Sequence[str]) -> None:
        if self.until is not None:
            log = log[log[:, 0] < self.until - 1e-12]
        if not len(log):
            return
        c = list(columns).index
        ref, true, est = (log[:, c(n):c(n) + 6] for n in ("ref_x", "x", "est_x"))
        ok = np.all(np.isfinite(true), axis=1)
        ref, true, est = ref[ok], true[ok], est[ok]
        self.rows += len(log)
        if len(true):
            model, lim = self.model, self.model.machine.limits
            pos = np.linalg.norm(true[:, :3] - ref[:, :3], axis=1)
            ang = angle_between(true[:, 3:], ref[:, 3:])
            an = model.num.analysis(true)
            ex = {k.key: k.excess(k.value(an, model.sigma), lim) for k in POSE_CHECKS}
            self.known += len(true)
            self._sq["pos"] += float(np.sum(pos**2))
            self._sq["ang"] += float(np.sum(ang**2))
            self._peak("pos", pos)
            self._peak("ang", ang)
            self._peak("est_pos", np.linalg.norm(est[:, :3] - true[:, :3], axis=1))
            self._peak("est_ang", angle_between(est[:, 3:], true[:, 3:]))
            self._peak("stroke", np.maximum(ex["stroke_max"], ex["stroke_min"]))
            self._peak("eps", ex["sigma_det_E"])
            self._peak("alpha", ex["alpha"])
        solve = log[:, c("solve_time")]
        self._solve.extend(solve[np.isfinite(solve)].tolist())
        slack = float(np.max(log[:, c("slack")]))
        self._slack = slack if self._slack is None else float(np.maximum(self._slack, slack))

    def result(self, loop: LoopLike, saturations: int) -> dict[str, Any]:
        """The summary's figures (:func:`summarise`) of the rows added."""
        lim = self.model.machine.limits
        out: dict[str, Any] = {"rms_position_error": None, "max_position_error": None, "rms_orientation_error": None,
                               "max_orientation_error": None, "max_estimation_error": None, "max_violation": None}
        if self.known:
            m, n = self._max, self.known
            out.update({
                "rms_position_error": math.sqrt(self._sq["pos"] / n), "max_position_error": m["pos"],
                "rms_orientation_error": math.sqrt(self._sq["ang"] / n), "max_orientation_error": m["ang"],
                "max_estimation_error": {"position": m["est_pos"], "orientation": m["est_ang"]},
                "max_violation": {"stroke": m["stroke"], "eps": m["eps"], "alpha": m["alpha"]}})
        out.update({
            "limits": {"stroke": [lim.stroke_min, lim.stroke_max], "eps_star": lim.eps_star, "alpha_kp": lim.alpha_kp},
            "solve_time": stats(np.frombuffer(self._solve, dtype=float) if len(self._solve) else []),
            "max_slack": self._slack if self._slack is not None else 0.0,
            "drive_saturation_cycles": int(saturations),
            **loop.figures()})
        return out


def summarise(log: np.ndarray, model: Model, loop: LoopLike, saturations: int) -> dict[str, Any]:
    """The tracking, estimation and constraint figures of a run's log (``loop.columns``), the
    solve times, and the controller's own figures (``loop.figures()``).

    Tracking and constraints are over the rows with a known plant pose (all rows in simulation;
    none with real drives: then they are None). The same from a streamed run: :class:`LogSummary`."""
    acc = LogSummary(model)
    acc.add(np.asarray(log, dtype=float).reshape(-1, len(loop.columns)), loop.columns)
    return acc.result(loop, saturations)


ERROR_COLUMNS = tuple(f"error_{name}" for name in ("x", "y", "z", "roll", "pitch", "yaw"))
"""The tracking error reference - plant per pose axis (m, rad) a :class:`PlotLog` adds to the
log's columns for its envelope."""


class PlotLog:
    """The rows of a run's plots (a :class:`~hexapod.controller.runtime.Recorder` consumer), in
    memory that does not grow with the rows: an :class:`~hexapod.models.figures.Envelope` of the
    log's columns and of the tracking error reference - plant per axis (NaN from ``until`` on:
    the HIL's controlled stop is not tracking), at most ``limit`` rows. :meth:`envelope` is what
    the PNGs draw (a one-cycle spike of any series is drawn); :meth:`log` every ``stride``-th
    row (whole rows: report.html's scene and finite differences)."""

    def __init__(self, limit: int = PLOT_ROWS, until: float | None = None):
        self.env = Envelope(limit)
        self.until = until
        self.width = len(LOG_COLUMNS)

    @property
    def stride(self) -> int:
        return self.env.size

    @property
    def seen(self) -> int:
        return self.env.seen

    def add(self, block: np.ndarray, columns: Sequence[str] = LOG_COLUMNS) -> None:
        block = np.asarray(block, dtype=float)
        self.width = block.shape[1]
        c = list(columns).index
        ref, true = block[:, c("ref_x"):c("ref_x") + 6], block[:, c("x"):c("x") + 6]
        err = ref - true
        if self.until is not None:
            err[block[:, 0] >= self.until - 1e-12] = np.nan
        self.env.add(np.concatenate([block, err], axis=1))

    def envelope(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows of the log's columns, the tracking error of each row (rows, 6)) to plot."""
        rows = self.env.rows()
        if not len(rows):
            return np.zeros((0, self.width)), np.zeros((0, 6))
        return rows[:, :-6], rows[:, -6:]

    def log(self) -> np.ndarray:
        """Every ``stride``-th row of the log, from its first."""
        rows = self.env.firsts()
        return rows[:, :-6] if len(rows) else np.zeros((0, self.width))

    @classmethod
    def of(cls, log: np.ndarray, columns: Sequence[str] = LOG_COLUMNS, until: float | None = None,
           limit: int = PLOT_ROWS) -> PlotLog:
        """The plot rows of a whole log held in memory (the same as its run's, block by block)."""
        plot = cls(limit, until)
        log = np.asarray(log, dtype=float).reshape(-1, len(columns))
        if len(log):
            plot.add(log, columns)
        return plot


LOG_INT_COLUMNS = ("mpc_status",)
"""The loop log's columns written as integers."""


MARGINS = (("stroke", "stroke", 1e3, "mm", ".1f"), ("eps", "sigma*det(E)", 1.0, "m^3", ".3g"),
           ("alpha", "alpha", 180 / math.pi, "deg", ".1f"))
"""The summary's ``max_violation`` keys as printed: name, factor from SI, unit, format."""


def margins_text(max_violation: dict[str, float] | None) -> str:
    """The summary's largest violations as margins on the console, e.g. "stroke margin 77.0 mm,
    sigma*det(E) margin 0.00812 m^3, alpha margin 10.3 deg: every limit held"; a broken limit as
    "stroke exceeded by 1.2 mm"."""
    if max_violation is None:
        return "limits not checked (the plant's pose is not known)"
    parts, broken = [], []
    for key, name, f, unit, fmt in MARGINS:
        margin = -max_violation[key] * f
        if margin >= 0:
            parts.append(f"{name} margin {margin:{fmt}} {unit}")
        else:
            parts.append(f"{name} exceeded by {-margin:{fmt}} {unit}")
            broken.append(name)
    return ", ".join(parts) + (": every limit held" if not broken else f": LIMIT BROKEN ({', '.join(broken)})")


def write_log(rs: ResultSet, name: str, columns: Sequence[str], log: np.ndarray) -> Path:
    """The loop log as CSV in the result set: one row per drive cycle, floats round-trip exact
    (``repr``), mpc_status as an integer, NaN (no NMPC step, no reading, no known pose) empty.
    A run streams the same bytes: ``rs.stream_csv(name, columns, int_columns=LOG_INT_COLUMNS)``."""
    return rs.write_csv(name, columns, log, int_columns=LOG_INT_COLUMNS)


def save_figure(fig: Figure, path: Path) -> None:
    save(fig, path, dpi=90)


def subplots(rows: int, size: tuple[float, float]) -> tuple[Figure, Any]:
    """A figure without pyplot (no global backend is chosen)."""
    return figure(rows, size=size)


TRACKING_AXES = (("x", "mm", 1e3), ("y", "mm", 1e3), ("z", "mm", 1e3),
                 ("roll", "deg", 180 / math.pi), ("pitch", "deg", 180 / math.pi), ("yaw", "deg", 180 / math.pi))
"""The pose axes of the tracking figure: name, unit on the figure, factor from SI."""


def tracking_figure(log: np.ndarray, title: str, *, duration: float | None = None,
                    error: np.ndarray | None = None) -> Figure:
    """Reference, plant and estimate per axis (left) from a log with :data:`LOG_COLUMNS`, and the
    tracking error reference - plant (right): position per axis in mm, orientation per axis in
    deg. ``duration``: when the run stopped following the reference (the start of ``hil``'s
    controlled stop); the cycles after it are shaded and have no tracking error. ``error``: the
    tracking error of each row (rows, 6), for rows that are an envelope (:meth:`PlotLog.envelope`,
    whose errors are extremes of their own); default reference - plant of each row."""
    from matplotlib.figure import Figure

    c = LOG_COLUMNS.index
    t = log[:, 0]
    fig = Figure(figsize=(14, 11))
    grid = fig.add_gridspec(6, 2, width_ratios=(1.0, 1.1))
    left = [fig.add_subplot(grid[0, 0])]
    left += [fig.add_subplot(grid[k, 0], sharex=left[0]) for k in range(1, 6)]
    errors = [fig.add_subplot(grid[0:3, 1], sharex=left[0]), fig.add_subplot(grid[3:6, 1], sharex=left[0])]
    for ax, (name, unit, f) in zip(left, TRACKING_AXES):
        ax.plot(t, log[:, c(name)] * f, "C0", lw=2.2, alpha=0.55, label="plant")
        ax.plot(t, log[:, c(f"ref_{name}")] * f, "k--", lw=1, label="reference")
        ax.plot(t, log[:, c(f"est_{name}")] * f, "C1:", lw=1.2, label="estimate")
        ax.set_ylabel(f"{name} ({unit})")
    run = t < duration - 1e-12 if duration is not None else np.ones(len(t), dtype=bool)
    for ax, part, unit, what in ((errors[0], TRACKING_AXES[:3], "mm", "position"),
                                 (errors[1], TRACKING_AXES[3:], "deg", "orientation")):
        for k, (name, _, f) in enumerate(part):
            e = (log[run, c(f"ref_{name}")] - log[run, c(name)] if error is None
                 else error[run, ERROR_COLUMNS.index(f"error_{name}")])
            ax.plot(t[run], e * f, f"C{k}", lw=1, label=name)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"{what} error, reference - plant ({unit})")
        ax.legend(loc="upper right", fontsize=8, ncol=3)
        if not np.any(np.isfinite(log[:, c(part[0][0])])):
            ax.text(0.5, 0.5, "plant pose not known (real drives)", transform=ax.transAxes, ha="center")
    errors[0].set_title("tracking error" + (" up to the controlled stop" if not run.all() else ""), fontsize=10)
    if duration is not None and len(t) and t[-1] >= duration:
        for ax in left + errors:
            ax.axvspan(duration, t[-1], color="0.5", alpha=0.15, lw=0, label="controlled stop")
    left[0].legend(loc="upper right", fontsize=8, ncol=4)
    for ax in left + errors:
        ax.grid(alpha=0.3)
    for ax in left[:-1]:
        ax.tick_params(labelbottom=False)
    left[-1].set_xlabel("t (s)")
    errors[1].set_xlabel("t (s)")
    fig.suptitle(title)
    return finish(fig)


def constraints_figure(log: np.ndarray, model: Model, title: str) -> Figure:
    """sigma det(E), the largest pressure angle and the six strokes, each limit drawn where the
    plant's values come near it (:func:`~hexapod.models.figures.limit_lines`)."""
    c = LOG_COLUMNS.index
    t = log[:, 0]
    lim = model.machine.limits
    sigma = np.sign(np.nanmedian(log[:, c("det_E")])) or 1.0
    fig, axes = subplots(3, (9, 8))
    det = sigma * log[:, c("det_E")]
    axes[0].plot(t, det, "C0", lw=1, label="σ·det(E)")
    limit_lines(axes[0], det, [(lim.eps_star, "ε*")], "m³")
    axes[0].set_ylabel("σ·det(E) (m³)")
    alpha = np.degrees(log[:, c("alpha_max")])
    axes[1].plot(t, alpha, "C0", lw=1, label="max αᵢ")
    limit_lines(axes[1], alpha, [(math.degrees(lim.alpha_kp), "α_KP")], "deg")
    axes[1].set_ylabel("max αᵢ (deg)")
    th = log[:, c("theta1"):c("theta1") + 6] * 1e3
    for i in range(6):
        axes[2].plot(t, th[:, i], lw=1, label=f"θ{i + 1}")
    limit_lines(axes[2], th, [(lim.stroke_min * 1e3, "stroke min"), (lim.stroke_max * 1e3, "stroke max")], "mm")
    axes[2].set_ylabel("θ (mm)")
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    fig.suptitle(title)
    return finish(fig)
