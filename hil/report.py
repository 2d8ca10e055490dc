"""The report of a HIL run: ``can.log``, ``loop.csv``, ``summary.json``, ``tracking.png``, ``hil.png``.

>>> paths = run_to_directory(machine, make_loop, settings, out, duration=3.0, plant=plant)

``run_to_directory`` runs :func:`~hexapod.hil.runner.run_hil` with a python-can writer on a
temporary file in ``out`` (the format by the suffix of ``can_log``: ``.log`` candump, ``.asc``,
``.blf``) and writes the other files afterwards, each atomically; the CAN log is renamed into
place last. A run that fails leaves none of its files behind (earlier runs' files stay).

The summary has ``cycles``, ``frames`` (sent, received, lost, late, per node, what the injector
did, what each simulated drive sent and received), ``events`` (time, kind, node, reaction,
source, detail), ``timing`` (period mean/min/max, jitter p99, deadline misses), ``bus_load``,
``stop``, ``setpoints`` (largest velocity, acceleration and jerk of the commanded stream by
finite differences, against the limits) and the tracking and constraint figures of
``hexapod simulate`` (for a :class:`~hexapod.controller.ControlLoop`, the very same
``summarise``) over the requested duration (the controlled stop after it is not tracking).
"""

from __future__ import annotations

import io
import json
import math
import os
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np

from hexapod.models import Machine, Model
from hexapod.models.fileio import atomic_write, atomic_write_text
from hexapod.models.kinematics import rotation_matrix_np

from .runner import HilResult, LoopLike, run_hil

__all__ = ["CAN_LOG_SUFFIXES", "run_to_directory", "summary_of", "setpoint_figures", "tracking_figures", "format_log"]

CAN_LOG_SUFFIXES = (".log", ".asc", ".blf")


def run_to_directory(machine: Machine, make_loop: Callable[[np.ndarray], LoopLike], settings: Any, out: Path, *,
                     duration: float, model: Model, can_log: str = "can.log", extra: dict[str, Any] | None = None,
                     **run_kwargs: Any) -> tuple[HilResult, dict[str, Any], list[Path]]:
    """Run and write the report into ``out``; returns (result, summary, paths written)."""
    out = Path(out)
    suffix = Path(can_log).suffix
    if suffix not in CAN_LOG_SUFFIXES or Path(can_log).name != can_log:
        from .exceptions import HilInputError

        raise HilInputError(f"can log {can_log!r}: expected a file name ending in {', '.join(CAN_LOG_SUFFIXES)}")
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f".{Path(can_log).stem}.{os.getpid()}.partial{suffix}"
    loops: list[LoopLike] = []

    def make(theta0: np.ndarray) -> LoopLike:
        loops.append(make_loop(theta0))
        return loops[-1]

    writer = can.Logger(str(tmp))
    try:
        try:
            result = run_hil(machine, make, settings, duration=duration, can_writer=writer, **run_kwargs)
        finally:
            writer.stop()
        summary = summary_of(result, machine, model, loops[0], extra)
        paths = [out / "loop.csv", out / "summary.json", out / "tracking.png", out / "hil.png", out / can_log]
        atomic_write_text(paths[0], format_log(result))
        atomic_write_text(paths[1], json.dumps(summary, indent=2, allow_nan=False, default=_json_default) + "\n")
        plot_tracking(result, paths[2])
        plot_hil(result, machine, paths[3])
        os.replace(tmp, paths[4])
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return result, summary, paths


def _json_default(v: Any) -> Any:
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON: {v!r}")


def _clean(v: Any) -> Any:
    """JSON without NaN/inf (as null)."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def log_array(result: HilResult) -> np.ndarray:
    """The loop log as floats (an empty solve_time is NaN)."""
    rows = [[math.nan if v == "" else float(v) for v in row] for row in result.log]
    return np.array(rows, dtype=float).reshape(len(rows), len(result.columns))


def format_log(result: HilResult) -> str:
    """loop.csv: the columns of ``hexapod simulate``'s log, one row per drive cycle."""
    cols = result.columns
    ints = {i for i, c in enumerate(cols) if c == "mpc_status"}
    buf = io.StringIO()
    buf.write(",".join(cols) + "\n")
    for row in result.log:
        parts = []
        for i, v in enumerate(row):
            if v == "" or (isinstance(v, float) and not math.isfinite(v)):
                parts.append("")
            elif i in ints:
                parts.append(str(int(v)))
            else:
                parts.append(repr(float(v)))
        buf.write(",".join(parts) + "\n")
    return buf.getvalue()


def _angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(len(a))
    for i, (x, y) in enumerate(zip(a, b)):
        R = rotation_matrix_np(x).T @ rotation_matrix_np(y)
        out[i] = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))
    return out


def tracking_figures(log: np.ndarray, columns: list[str], machine: Machine, model: Model) -> dict[str, Any]:
    """rms/max position and orientation error of the plant against the reference, and the
    largest violation of the stroke, eps* and alpha_KP on the plant's poses (as ``hexapod
    simulate`` defines them)."""
    c = columns.index
    ref = log[:, c("ref_x"):c("ref_x") + 6]
    true = log[:, c("x"):c("x") + 6]
    ok = np.all(np.isfinite(true), axis=1)
    ref, true = ref[ok], true[ok]
    if not len(true):
        return {}
    pos = np.linalg.norm(true[:, :3] - ref[:, :3], axis=1)
    ang = _angle_between(true[:, 3:], ref[:, 3:])
    lim = machine.limits
    an = model.num.analysis(true)
    theta = an["theta"]
    return {
        "rms_position_error": float(np.sqrt(np.mean(pos**2))), "max_position_error": float(np.max(pos)),
        "rms_orientation_error": float(np.sqrt(np.mean(ang**2))), "max_orientation_error": float(np.max(ang)),
        "max_violation": {"stroke": float(np.max(np.maximum(theta - lim.stroke_max, lim.stroke_min - theta))),
                          "eps": float(np.max(lim.eps_star - model.sigma * an["det_E"])),
                          "alpha": float(np.max(an["alpha"]) - lim.alpha_kp)},
        "limits": {"stroke": [lim.stroke_min, lim.stroke_max], "eps_star": lim.eps_star, "alpha_kp": lim.alpha_kp},
    }


def setpoint_figures(result: HilResult, machine: Machine) -> dict[str, Any]:
    """Largest |velocity|, |acceleration| and |jerk| of the commanded setpoints by finite
    differences (of the floats the loop gave), and the extent of the targets sent."""
    sp, dt, lim = result.setpoints, machine.drive_cycle, machine.limits
    th = sp["theta"]
    out: dict[str, Any] = {"limits": {"velocity": lim.velocity, "acceleration": lim.acceleration, "jerk": lim.jerk,
                                      "stroke": [lim.stroke_min, lim.stroke_max]}}
    for name, order in (("max_velocity", 1), ("max_acceleration", 2), ("max_jerk", 3)):
        d = np.diff(th, n=order, axis=0) / dt**order if len(th) > order else np.zeros((1, 6))
        out[name] = float(np.max(np.abs(d))) if d.size else 0.0
    sent = sp["sent"]
    out["sent_min"] = float(np.min(sent)) if sent.size else None
    out["sent_max"] = float(np.max(sent)) if sent.size else None
    return out


def summary_of(result: HilResult, machine: Machine, model: Model, loop: LoopLike, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The summary.json of a run."""
    s = result.settings
    log = log_array(result)
    if len(log):
        log = log[log[:, 0] < result.duration - 1e-12]  # tracking over the requested run, not the stop after it
    summary: dict[str, Any] = {
        "mode": result.mode, "interface": s.interface, "drives": s.drives, "node_ids": list(s.node_ids),
        "drive_cycle": machine.drive_cycle, "cycles": result.cycles, "duration": result.cycles * machine.drive_cycle,
        "wall_time": result.wall_time, "faults": [f.describe() for f in result.faults],
        "frames": result.frames, "events": [e.as_dict() for e in result.events],
        "event_counts": dict(Counter(e.kind for e in result.events)),
        "timing": result.timing, "bus_load": result.bus_load, "stop": result.stop,
        "setpoints": setpoint_figures(result, machine),
    }
    from hexapod.controller.loop import ControlLoop

    if isinstance(loop, ControlLoop):
        from hexapod.controller.simulate import summarise

        force = result.plant["force"] if result.plant else np.zeros((0, 6))
        saturation = int(np.sum(np.any(np.abs(force.reshape(-1, 6)) >= machine.limits.force, axis=1)))
        tracking = summarise(log, machine, model, loop, saturation, result.wall_time)
        for key in ("cycles", "duration", "wall_time"):
            tracking.pop(key, None)
        summary.update(tracking)
    elif len(log):
        summary.update(tracking_figures(log, result.columns, machine, model))
        summary["estimator_rejections"] = int(getattr(getattr(loop, "estimator", None), "rejections", 0))
        summary["bridged_cycles"] = int(getattr(loop, "bridged", 0))
    if extra:
        summary.update(extra)
    return _clean(summary)


def plot_tracking(result: HilResult, path: Path) -> None:
    from hexapod.controller.loop import LOG_COLUMNS
    from hexapod.controller.simulate import plot_tracking_log

    if list(result.columns) != list(LOG_COLUMNS):
        raise ValueError("the HIL loop log does not have the simulation's columns")
    plot_tracking_log(log_array(result), f"HIL {result.mode} over {result.settings.interface}: reference, plant, estimate", path)


def plot_hil(result: HilResult, machine: Machine, path: Path) -> None:
    """Setpoints sent against the stroke, the forces the drives applied, and the events."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sp, lim = result.setpoints, machine.limits
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for i in range(6):
        axes[0].plot(sp["t"], sp["sent"][:, i] * 1e3, lw=1, label=f"node {result.settings.node_ids[i]}")
    for v in (lim.stroke_min, lim.stroke_max):
        axes[0].axhline(v * 1e3, color="r", ls="--", lw=1)
    axes[0].set_ylabel("target sent (mm)")
    axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    if result.plant is not None and len(result.plant["t"]):
        for i in range(6):
            axes[1].plot(result.plant["t"], result.plant["force"][:, i], lw=0.8)
        axes[1].axhline(lim.force, color="r", ls="--", lw=1)
        axes[1].axhline(-lim.force, color="r", ls="--", lw=1)
    axes[1].set_ylabel("drive force (N)")
    kinds = sorted({e.kind for e in result.events})
    for e in result.events:
        y = kinds.index(e.kind)
        axes[2].plot([e.time], [y], "o", ms=3, color={"master": "C0", "drive": "C3", "injector": "k"}.get(e.source, "C2"))
    axes[2].set_yticks(range(len(kinds)))
    axes[2].set_yticklabels(kinds, fontsize=7)
    axes[2].set_xlabel("t (s)")
    axes[2].set_title("events (black: injected, blue: master, red: drives)", fontsize=9)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=90))
    plt.close(fig)
