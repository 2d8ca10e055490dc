"""A long run's records in bounded memory (docs/outputs.md, "Long runs"): the plots' envelope
keeps a one-row spike, the cycle times' statistics, and a streamed HIL run's setpoints, targets
and drives' history against the arrays a run held in memory has."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np
import pytest

from hexapod.controller.loop import LOG_COLUMNS
from hexapod.controller.report import PlotLog, constraints_figure, tracking_figure
from hexapod.controller.runtime import BLOCK_ROWS, Samples
from hexapod.hil.trace import HilTrace
from hexapod.models import load_machine
from hexapod.models.figures import Envelope


def _blocks(x: np.ndarray, rng: np.random.Generator, largest: int = 20000):
    i = 0
    while i < len(x):
        n = int(rng.integers(1, largest))
        yield x[i:i + n]
        i += n


@pytest.mark.parametrize("seed", [1, 2])
def test_the_envelope_of_a_million_rows_keeps_a_one_row_spike(seed):
    rng = np.random.default_rng(seed)
    n = 1_000_000 + int(rng.integers(0, 5000))
    x = np.empty((n, 3))
    x[:, 0] = np.arange(n) * 0.001
    x[:, 1] = np.sin(x[:, 0])
    x[:, 2] = rng.normal(size=n) * 1e-3
    x[rng.random(n) < 0.2, 2] = np.nan  # gaps: ignored
    up, down = rng.choice(n, size=2, replace=False)
    x[up, 1], x[down, 2] = 7.5, -3.25
    env = Envelope(10000)
    for block in _blocks(x, rng):
        env.add(block)
    rows = env.rows()
    assert len(rows) <= 10000 and env.seen == n
    assert np.max(rows[:, 1]) == 7.5 and np.nanmin(rows[:, 2]) == -3.25
    # every bucket's extremes (numpy over the buckets of env.size rows) in the rows, in time order
    size = env.size
    assert size & (size - 1) == 0 and 2 * math.ceil(n / size) <= 10000 < 2 * math.ceil(n / (size // 2))
    full = n // size * size
    b = x[:full].reshape(-1, size, 3)
    with np.errstate(invalid="ignore"):
        lo, hi = np.fmin.reduce(b, axis=1), np.fmax.reduce(b, axis=1)
    first, second = rows[0:2 * len(b):2], rows[1:2 * len(b):2]
    assert np.array_equal(np.fmin(first, second), lo, equal_nan=True)
    assert np.array_equal(np.fmax(first, second), hi, equal_nan=True)
    assert np.array_equal(first[:, 0], b[:, 0, 0]) and np.array_equal(second[:, 0], b[:, -1, 0])
    # in the order they came (column 1 has no gaps): the earlier of each bucket's extremes first
    early = np.argmin(b[:, :, 1], axis=1) <= np.argmax(b[:, :, 1], axis=1)
    assert np.array_equal(first[:, 1], np.where(early, lo[:, 1], hi[:, 1]))
    assert np.array_equal(env.firsts(), x[::size], equal_nan=True)


def test_a_short_table_is_plotted_from_every_row():
    x = np.random.default_rng(3).normal(size=(9999, 4))
    env = Envelope(10000)
    for i in range(0, len(x), 1000):
        env.add(x[i:i + 1000])
    assert env.size == 1 and np.array_equal(env.rows(), x) and np.array_equal(env.firsts(), x)


def test_the_pngs_of_a_long_run_draw_a_one_cycle_spike(model_vm):
    """tracking.png and constraints.png (simulate and hil alike) of 200,000 cycles: the spike of
    one cycle in the plant's x and in a slider's position is in the lines drawn."""
    rng = np.random.default_rng(4)
    n, c = 200_000, LOG_COLUMNS.index
    log = np.zeros((n, len(LOG_COLUMNS)))
    log[:, 0] = np.arange(n) * 0.002
    log[:, c("ref_z")] = log[:, c("z")] = log[:, c("est_z")] = 0.4
    log[:, c("det_E")], log[:, c("alpha_max")] = 0.02, 0.3
    log[:, c("theta1"):c("theta1") + 6] = 0.15 + 0.01 * np.sin(log[:, :1] + np.arange(6))
    log[:, c("solve_time")] = np.nan
    k, j = rng.integers(0, n, size=2)
    log[k, c("x")] = 2e-3  # the plant 2 mm off in one cycle: an error of -2 mm
    log[j, c("theta3")] = 0.29
    plot = PlotLog()
    for block in _blocks(log, rng, 16384):
        plot.add(block, LOG_COLUMNS)
    rows, error = plot.envelope()
    assert len(rows) <= 10000
    fig = tracking_figure(rows, "spike", error=error)
    err = next(ax for ax in fig.axes if ax.get_ylabel().startswith("position error"))
    drawn = {ln.get_label(): ln.get_ydata() for ln in err.get_lines() if ln.get_label() in ("x", "y", "z")}
    assert np.min(drawn["x"]) == pytest.approx(-2.0, abs=1e-12)
    fig = constraints_figure(rows, model_vm, "spike")
    theta = next(ax for ax in fig.axes if ax.get_ylabel() == "θ (mm)")
    assert max(np.max(ln.get_ydata()) for ln in theta.get_lines() if ln.get_label() == "θ3") == pytest.approx(290.0)


def test_cycle_times_are_exact_up_to_a_block_and_within_the_histogram_bin_beyond():
    rng = np.random.default_rng(5)
    x = rng.lognormal(math.log(1e-3), 0.6, size=3 * BLOCK_ROWS + 123)
    kept, short, long = Samples(), Samples(exact=BLOCK_ROWS), Samples(exact=BLOCK_ROWS)
    for v in x[:BLOCK_ROWS - 1]:
        short.append(float(v))
    for v in x:
        kept.append(float(v))
        long.append(float(v))
        if long.due():  # what the clock does between cycles
            long.fold()
    keys = ("mean", "min", "max", "median", "p99")
    ref = {"mean": np.mean, "min": np.min, "max": np.max, "median": np.median, "p99": lambda a: np.percentile(a, 99)}
    assert short.stats(keys) == {k: float(ref[k](x[:BLOCK_ROWS - 1])) for k in keys}  # numpy's, to the bit
    assert kept.stats(keys) == {k: float(ref[k](x)) for k in keys}
    got = long.stats(keys)
    assert got["min"] == np.min(x) and got["max"] == np.max(x) and got["mean"] == pytest.approx(np.mean(x), rel=1e-12)
    for k in ("median", "p99"):  # the geometric middle of a bin 0.1 % wide
        assert got[k] == pytest.approx(ref[k](x), rel=5.01e-4)
    m = float(np.mean(x))
    dev = long.stats(("p99",), deviation_from=m)["p99"]
    assert dev == pytest.approx(np.percentile(np.abs(x - m), 99), abs=5.01e-4 * np.max(x))
    assert long.hist is not None and long.hist.sum() == len(x) and len(long._values) == 0


def test_setpoint_figures_and_saturations_gathered_in_pieces_are_numpys_of_the_whole():
    machine = load_machine()
    rng = np.random.default_rng(6)
    n, dt = 5000, machine.drive_cycle
    theta = 0.15 + np.cumsum(np.cumsum(rng.normal(size=(n, 6)) * 1e-6, axis=0), axis=0)
    sent = np.clip(theta, 0.1502, 0.2)
    force = rng.normal(size=(n, 6)) * 100.0
    force[rng.integers(0, n, 7), rng.integers(0, 6, 7)] = machine.limits.force * 1.01
    trace = HilTrace(machine)
    i = 0
    while i < n:
        m = int(rng.integers(1, 9))  # pieces as short as one cycle: differences across them
        t = np.arange(i, min(n, i + m)) * dt
        trace.add_setpoints(t, theta[i:i + m], theta[i:i + m] * 0, theta[i:i + m] * 0, sent[i:i + m], np.full(len(t), 15))
        trace.add_drives(t, force[i:i + m], np.full((len(t), 6), 4))
        i += m
    fig = trace.setpoint_figures()
    for name, order in (("max_velocity", 1), ("max_acceleration", 2), ("max_jerk", 3)):
        assert fig[name] == np.max(np.abs(np.diff(theta, n=order, axis=0) / dt**order)), name
    assert fig["sent_min"] == np.min(sent) and fig["sent_max"] == np.max(sent)
    assert trace.saturations == int(np.sum(np.any(np.abs(force) >= machine.limits.force, axis=1)))
    plot = trace.plot_drives()
    assert np.array_equal(plot["t"], np.arange(n) * dt) and np.array_equal(plot["force"], force)


def _csv(path: Path) -> tuple[list[str], np.ndarray]:
    rows = list(csv.reader(io.StringIO(path.read_text())))
    return rows[0], np.array([[float(v) if v else np.nan for v in r] for r in rows[1:]])


def test_a_streamed_hil_run_writes_what_a_run_held_in_memory_keeps(tmp_path):
    """The same lockstep run twice (deterministic): held in memory (``run_scenario`` without
    ``out``, every array kept) and streamed (with ``out``): setpoints.csv and drives.csv hold the
    held run's arrays, and the summaries' figures of them are the same."""
    from hexapod.controller.scenario import load_scenario
    from hexapod.hil.report import run_scenario

    from hexapod.models import Model

    scenario = load_scenario("figure8")
    model = Model(scenario.machine)
    held = run_scenario(scenario, duration=0.2, model=model)
    streamed = run_scenario(scenario, out=tmp_path / "o", duration=0.2, model=model)
    assert held.result.trace is None and streamed.result.trace is not None
    sp, plant = held.result.setpoints, held.result.plant
    head, rows = _csv(tmp_path / "o" / "setpoints.csv")
    c = head.index
    assert len(rows) == len(sp["t"]) == held.summary["cycles"]
    assert np.array_equal(rows[:, 0], sp["t"]) and np.array_equal(rows[:, c("target1"):c("target6") + 1], sp["sent"])
    assert np.array_equal(rows[:, c("velocity1"):c("velocity6") + 1], sp["dtheta"])
    assert np.array_equal(rows[:, c("Q_ff1"):c("Q_ff6") + 1], sp["Q_ff"])
    assert np.array_equal(rows[:, c("controlword")], sp["controlword"])
    head, rows = _csv(tmp_path / "o" / "drives.csv")
    c = head.index
    assert np.array_equal(rows[:, 0], plant["t"]) and np.array_equal(rows[:, c("force1"):c("force6") + 1], plant["force"])
    assert np.array_equal(rows[:, c("state1"):c("state6") + 1], plant["state"])
    for key in ("setpoints", "drive_saturation_cycles", "rms_position_error", "max_violation", "stop", "frames"):
        assert streamed.summary[key] == held.summary[key], key
