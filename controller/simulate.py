"""Closed-loop simulation without CAN: plant, drives, estimator, NMPC, ruckig (DESIGN.md section 4).

>>> result = simulate(load_scenario("figure8"), solver="rti")
>>> result.summary["rms_position_error"], result.log.shape
>>> write_outputs(result, Path("out/figure8"))   # log.csv, summary.json, tracking.png, constraints.png

Per 1 kHz drive cycle: the encoders are read (quantised, noisy), the :class:`ControlLoop`
estimates, runs the NMPC when due and gives the setpoint and feed-forward, the six
:class:`DriveServo` close the position loop with force saturation, and the :class:`Plant`
integrates the model's forward dynamics (RK4) with those forces, the disturbance and the
mismatch. The summary's constraint figures are re-evaluated on the logged true poses by the
model's analysis function; tests re-check them with an independent numpy implementation.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexapod.models import Machine, Model
from hexapod.models.fileio import atomic_write, atomic_write_text

from .loop import LOG_COLUMNS, ControlLoop
from .setpoints import Setpoint
from .sim import DriveServo, Plant
from .scenario import Scenario

__all__ = ["SimulationResult", "simulate", "summarise", "write_outputs"]


@dataclass
class SimulationResult:
    scenario: Scenario
    solver: str
    log: np.ndarray
    """(cycles, len(LOG_COLUMNS)); solve_time is NaN between NMPC steps."""
    summary: dict


def _stats(x: np.ndarray) -> dict:
    """median, p99 and max of x (None each when empty)."""
    if not x.size:
        return {"median": None, "p99": None, "max": None}
    return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(np.max(x))}


def _col(name: str) -> int:
    return LOG_COLUMNS.index(name)


def _rotations(angles: np.ndarray) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) for rows of (roll, pitch, yaw): (n, 3, 3)."""
    cr, sr = np.cos(angles[:, 0]), np.sin(angles[:, 0])
    cp, sp_ = np.cos(angles[:, 1]), np.sin(angles[:, 1])
    cy, sy = np.cos(angles[:, 2]), np.sin(angles[:, 2])
    R = np.empty((len(angles), 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp_ * sr - sy * cr
    R[:, 0, 2] = cy * sp_ * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp_ * sr + cy * cr
    R[:, 1, 2] = sy * sp_ * cr - cy * sr
    R[:, 2, 0] = -sp_
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    return R


def _angle_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle between the orientations (roll, pitch, yaw) a and b, rad, row-wise."""
    Ra, Rb = _rotations(a), _rotations(b)
    trace = np.einsum("nji,nji->n", Ra, Rb)  # trace(Ra^T Rb)
    return np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def summarise(log: np.ndarray, machine: Machine, model: Model, loop: ControlLoop, plant_saturations: int,
              wall: float, extra: dict | None = None) -> dict:
    """The summary of a run (see ``hexapod simulate``)."""
    ref = log[:, _col("ref_x"):_col("ref_x") + 6]
    true = log[:, _col("x"):_col("x") + 6]
    pos_err = np.linalg.norm(true[:, :3] - ref[:, :3], axis=1)
    ang_err = _angle_error(true[:, 3:], ref[:, 3:])
    lim = machine.limits
    an = model.num.analysis(true)
    theta = an["theta"]
    sigma = model.sigma
    stroke = float(np.max(np.maximum(theta - lim.stroke_max, lim.stroke_min - theta)))
    eps = float(np.max(lim.eps_star - sigma * an["det_E"]))
    alpha = float(np.max(an["alpha"]) - lim.alpha_kp)
    solve = log[:, _col("solve_time")]
    solve = solve[np.isfinite(solve)]
    est = log[:, _col("est_x"):_col("est_x") + 6]
    nm = loop.nmpc
    summary = {
        "scenario": loop.scenario.name,
        "solver": nm.method,
        "duration": float(log[-1, 0] - log[0, 0] + loop.cycle) if len(log) else 0.0,
        "cycles": int(len(log)),
        "rms_position_error": float(np.sqrt(np.mean(pos_err**2))),
        "max_position_error": float(np.max(pos_err)),
        "rms_orientation_error": float(np.sqrt(np.mean(ang_err**2))),
        "max_orientation_error": float(np.max(ang_err)),
        "max_estimation_error": {"position": float(np.max(np.linalg.norm(est[:, :3] - true[:, :3], axis=1))),
                                 "orientation": float(np.max(_angle_error(est[:, 3:], true[:, 3:])))},
        "max_violation": {"stroke": stroke, "eps": eps, "alpha": alpha},
        "limits": {"stroke": [lim.stroke_min, lim.stroke_max], "eps_star": lim.eps_star, "alpha_kp": lim.alpha_kp},
        "solve_time": _stats(solve),
        "preparation_time": _stats(np.asarray(getattr(loop, "preparation_times", []), dtype=float)),
        "mpc_steps": int(loop.mpc_steps),
        "mpc_statuses": dict(loop.statuses),
        "failures": int(nm.failures),
        "fallbacks": int(nm.fallbacks),
        "stopped": loop.stopping,
        "stop_reason": loop.stop_reason,
        "stop_time": loop.stop_time,
        "estimator_rejections": int(loop.estimator.rejections),
        "bridged_cycles": int(loop.bridged),
        "estimator_resets": int(loop.estimator_resets),
        "max_slack": float(np.max(log[:, _col("slack")])) if len(log) else 0.0,
        "drive_saturation_cycles": int(plant_saturations),
        "setpoint_targets_clipped": int(loop.setpoints.clipped),
        "wall_time": wall,
    }
    if extra:
        summary.update(extra)
    return summary


def simulate(scenario: Scenario, solver: str = "rti", *, duration: float | None = None, backend: str = "auto",
             loop: ControlLoop | None = None, progress=None) -> SimulationResult:
    """Run the scenario's closed loop for ``duration`` (default: the scenario's) seconds."""
    import time

    machine = scenario.machine
    model = Model(machine, backend=backend)
    rng = np.random.default_rng(scenario.seed)
    q0, _ = scenario.reference(0.0)
    plant = Plant(machine, scenario.plant, rng=rng, q0=q0, backend=backend)
    theta0 = plant.measure()
    if loop is None:
        loop = ControlLoop(model, scenario, solver, theta0=theta0, backend=backend)
    servo = DriveServo(machine.limits, machine.drive_cycle, scenario.servo)
    T = scenario.duration if duration is None else duration
    n = int(round(T / machine.drive_cycle))
    log = np.full((n, len(LOG_COLUMNS)), np.nan)
    Q_applied = loop.nmpc.gravity_compensation(plant.q)
    wall0 = time.perf_counter()
    sol_col = _col("solve_time")
    for k in range(n):
        t = k * machine.drive_cycle
        theta = plant.measure()
        cmd = loop.step(t, theta, Q_applied)
        Q = servo.step(Setpoint(cmd.theta, cmd.dtheta, _ZERO6, False), theta, cmd.Q_ff)
        row = loop.log_row(t, plant.q, theta, Q, cmd)
        row[sol_col] = math.nan if row[sol_col] == "" else row[sol_col]
        log[k] = row
        status = plant.step(Q)
        Q_applied = status.Q_applied
        if progress is not None:
            progress(k, n)
    wall = time.perf_counter() - wall0
    summary = summarise(log, machine, model, loop, plant.saturation_steps, wall)
    return SimulationResult(scenario, solver, log, summary)


_ZERO6 = np.zeros(6)  # the servo uses position and velocity setpoints only


def _format_log(log: np.ndarray) -> str:
    buf = io.StringIO()
    buf.write(",".join(LOG_COLUMNS) + "\n")
    sol = _col("solve_time")
    status = _col("mpc_status")
    for row in log:
        parts = [repr(float(v)) for v in row]
        parts[status] = str(int(row[status]))
        parts[sol] = "" if not math.isfinite(row[sol]) else repr(float(row[sol]))
        buf.write(",".join(parts) + "\n")
    return buf.getvalue()


def write_outputs(result: SimulationResult, out: Path) -> list[Path]:
    """log.csv, summary.json, tracking.png, constraints.png in ``out`` (each written atomically)."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "log.csv", out / "summary.json", out / "tracking.png", out / "constraints.png"]
    atomic_write_text(paths[0], _format_log(result.log))
    atomic_write_text(paths[1], json.dumps(result.summary, indent=2, allow_nan=False, default=_json_default) + "\n")
    plot_tracking(result, paths[2])
    plot_constraints(result, paths[3])
    return paths


def _json_default(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    raise TypeError(f"not JSON: {v!r}")


def plot_tracking_log(log: np.ndarray, title: str, path: Path) -> None:
    """Reference, plant and estimate per axis from a log with :data:`LOG_COLUMNS` (also HIL's)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = log[:, 0]
    fig, axes = plt.subplots(6, 1, figsize=(9, 11), sharex=True)
    labels = [("x", "mm", 1e3), ("y", "mm", 1e3), ("z", "mm", 1e3),
              ("roll", "deg", 180 / math.pi), ("pitch", "deg", 180 / math.pi), ("yaw", "deg", 180 / math.pi)]
    for ax, (name, unit, f) in zip(axes, labels):
        ax.plot(t, log[:, _col(f"ref_{name}")] * f, "k--", lw=1, label="reference")
        ax.plot(t, log[:, _col(name)] * f, "C0", lw=1, label="plant")
        ax.plot(t, log[:, _col(f"est_{name}")] * f, "C1:", lw=1, label="estimate")
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=90))
    plt.close(fig)


def plot_tracking(result: SimulationResult, path: Path) -> None:
    s = result.summary
    plot_tracking_log(result.log, f"{s['scenario']} ({s['solver']}): rms position error "
                      f"{s['rms_position_error'] * 1e3:.3f} mm, orientation {math.degrees(s['rms_orientation_error']):.3f} deg", path)


def plot_constraints(result: SimulationResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = result.log
    t = log[:, 0]
    lim = result.scenario.machine.limits
    sigma = np.sign(np.nanmedian(log[:, _col("det_E")])) or 1.0
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    axes[0].plot(t, sigma * log[:, _col("det_E")], "C0", lw=1, label="sigma det(E)")
    axes[0].axhline(lim.eps_star, color="r", ls="--", lw=1, label="eps*")
    axes[0].set_ylabel("sigma det(E) (m^3)")
    axes[1].plot(t, np.degrees(log[:, _col("alpha_max")]), "C0", lw=1, label="max alpha_i")
    axes[1].axhline(math.degrees(lim.alpha_kp), color="r", ls="--", lw=1, label="alpha_KP")
    axes[1].set_ylabel("alpha (deg)")
    th = log[:, _col("theta1"):_col("theta1") + 6] * 1e3
    for i in range(6):
        axes[2].plot(t, th[:, i], lw=1, label=f"theta{i + 1}")
    for v in (lim.stroke_min, lim.stroke_max):
        axes[2].axhline(v * 1e3, color="r", ls="--", lw=1)
    axes[2].set_ylabel("theta (mm)")
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    fig.suptitle(f"{result.summary['scenario']}: limits (red) and the plant's values")
    fig.tight_layout()
    atomic_write(path, lambda p: fig.savefig(p, format="png", dpi=90))
    plt.close(fig)
