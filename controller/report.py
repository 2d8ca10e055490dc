"""The outputs of a closed-loop run, for ``hexapod simulate`` and ``hexapod hil`` alike.

>>> summary = summarise(log, model, loop, saturations)        # the tracking and constraint figures
>>> with ResultSet(out) as rs:
...     write_log(rs, "log.csv", loop.columns, log); rs.write_json("summary.json", summary)
...     save_figure(tracking_figure(log, title), rs.path("tracking.png"))

The summary's constraint figures are re-evaluated on the logged true poses by the model's
analysis function; tests re-check them with an independent numpy implementation. Both commands
write their files through one :class:`~hexapod.models.fileio.ResultSet` (all of a run or none).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hexapod.models import Model
from hexapod.models.fileio import ResultSet
from hexapod.models.kinematics import angle_between
from hexapod.models.limits import POSE_CHECKS

from .loop import LOG_COLUMNS
from .runtime import stats

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .loop import LoopLike

__all__ = ["constraints_figure", "save_figure", "subplots", "summarise", "tracking_figure", "write_log"]


def summarise(log: np.ndarray, model: Model, loop: LoopLike, saturations: int) -> dict[str, Any]:
    """The tracking, estimation and constraint figures of a run's log (``loop.columns``), the
    solve times, and the controller's own figures (``loop.figures()``).

    Tracking and constraints are over the rows with a known plant pose (all rows in simulation;
    none with real drives: then they are None)."""
    c = list(loop.columns).index
    ref, true, est = (log[:, c(n):c(n) + 6] for n in ("ref_x", "x", "est_x"))
    ok = np.all(np.isfinite(true), axis=1)
    ref, true, est = ref[ok], true[ok], est[ok]
    lim = model.machine.limits
    out: dict[str, Any] = {"rms_position_error": None, "max_position_error": None, "rms_orientation_error": None,
                           "max_orientation_error": None, "max_estimation_error": None, "max_violation": None}
    if len(true):
        pos = np.linalg.norm(true[:, :3] - ref[:, :3], axis=1)
        ang = angle_between(true[:, 3:], ref[:, 3:])
        an = model.num.analysis(true)
        ex = {c.key: c.excess(c.value(an, model.sigma), lim) for c in POSE_CHECKS}
        out.update({
            "rms_position_error": float(np.sqrt(np.mean(pos**2))), "max_position_error": float(np.max(pos)),
            "rms_orientation_error": float(np.sqrt(np.mean(ang**2))), "max_orientation_error": float(np.max(ang)),
            "max_estimation_error": {"position": float(np.max(np.linalg.norm(est[:, :3] - true[:, :3], axis=1))),
                                     "orientation": float(np.max(angle_between(est[:, 3:], true[:, 3:])))},
            "max_violation": {"stroke": float(np.max(np.maximum(ex["stroke_max"], ex["stroke_min"]))),
                              "eps": float(np.max(ex["sigma_det_E"])), "alpha": float(np.max(ex["alpha"]))}})
    solve = log[:, c("solve_time")]
    out.update({
        "limits": {"stroke": [lim.stroke_min, lim.stroke_max], "eps_star": lim.eps_star, "alpha_kp": lim.alpha_kp},
        "solve_time": stats(solve[np.isfinite(solve)]),
        "max_slack": float(np.max(log[:, c("slack")])) if len(log) else 0.0,
        "drive_saturation_cycles": int(saturations),
        **loop.figures()})
    return out


def write_log(rs: ResultSet, name: str, columns: Sequence[str], log: np.ndarray) -> Path:
    """The loop log as CSV in the result set: one row per drive cycle, floats round-trip exact
    (``repr``), mpc_status as an integer, NaN (no NMPC step, no reading, no known pose) empty."""
    return rs.write_csv(name, columns, log, int_columns=("mpc_status",))


def save_figure(fig: Figure, path: Path) -> None:
    fig.savefig(path, format="png", dpi=90)


def subplots(rows: int, size: tuple[float, float]) -> tuple[Figure, Any]:
    """A figure without pyplot (no global backend is chosen)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    return fig, fig.subplots(rows, 1, sharex=True)


def tracking_figure(log: np.ndarray, title: str) -> Figure:
    """Reference, plant and estimate per axis from a log with :data:`LOG_COLUMNS`."""
    c = LOG_COLUMNS.index
    t = log[:, 0]
    fig, axes = subplots(6, (9, 11))
    labels = [("x", "mm", 1e3), ("y", "mm", 1e3), ("z", "mm", 1e3),
              ("roll", "deg", 180 / math.pi), ("pitch", "deg", 180 / math.pi), ("yaw", "deg", 180 / math.pi)]
    for ax, (name, unit, f) in zip(axes, labels):
        ax.plot(t, log[:, c(f"ref_{name}")] * f, "k--", lw=1, label="reference")
        ax.plot(t, log[:, c(name)] * f, "C0", lw=1, label="plant")
        ax.plot(t, log[:, c(f"est_{name}")] * f, "C1:", lw=1, label="estimate")
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def constraints_figure(log: np.ndarray, model: Model, title: str) -> Figure:
    """sigma det(E), the largest pressure angle and the six strokes against their limits."""
    c = LOG_COLUMNS.index
    t = log[:, 0]
    lim = model.machine.limits
    sigma = np.sign(np.nanmedian(log[:, c("det_E")])) or 1.0
    fig, axes = subplots(3, (9, 8))
    axes[0].plot(t, sigma * log[:, c("det_E")], "C0", lw=1, label="sigma det(E)")
    axes[0].axhline(lim.eps_star, color="r", ls="--", lw=1, label="eps*")
    axes[0].set_ylabel("sigma det(E) (m^3)")
    axes[1].plot(t, np.degrees(log[:, c("alpha_max")]), "C0", lw=1, label="max alpha_i")
    axes[1].axhline(math.degrees(lim.alpha_kp), color="r", ls="--", lw=1, label="alpha_KP")
    axes[1].set_ylabel("alpha (deg)")
    th = log[:, c("theta1"):c("theta1") + 6] * 1e3
    for i in range(6):
        axes[2].plot(t, th[:, i], lw=1, label=f"theta{i + 1}")
    for v in (lim.stroke_min, lim.stroke_max):
        axes[2].axhline(v * 1e3, color="r", ls="--", lw=1)
    axes[2].set_ylabel("theta (mm)")
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig
