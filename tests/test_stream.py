"""Long runs stream their logs (docs/outputs.md, "Long runs"): the stream's bytes, the recorder's
blocks, the figures gathered block by block, the plots' decimation, a killed run's log, a full
disk during the run."""

from __future__ import annotations

import csv
import errno
import io
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from hexapod.cli.main import main
from hexapod.controller.loop import LOG_COLUMNS
from hexapod.controller.report import LogSummary, PlotLog
from hexapod.controller.runtime import Recorder
from hexapod.models.fileio import CsvStream, ResultSet, unfinished_runs
from hexapod.models.kinematics import angle_between


def read_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    rows = list(csv.reader(io.StringIO(path.read_text())))
    return rows[0], rows[1:]


def test_a_stream_writes_the_bytes_of_the_whole_table_and_keeps_what_was_flushed(tmp_path):
    rng = np.random.default_rng(3)
    table = rng.normal(size=(250, 4)) * 10.0 ** rng.integers(-9, 9, size=(250, 4))
    table[::7, 1], table[5, 2], table[:, 3] = np.nan, np.inf, rng.integers(0, 5, 250)
    stream = CsvStream(tmp_path / "a.csv", ["a", "b", "c", "k"], int_columns=("k",))
    stream.write(table[:90])
    stream.write(table[90:100].tolist())
    stream.flush()
    on_disk = (tmp_path / "a.csv").read_text()  # before the close: what a killed process leaves
    stream.write(table[100:])
    stream.close()
    # the same text the csv module writes for the whole table at once, cell by cell by hand
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["a", "b", "c", "k"])
    for r in table.tolist():
        w.writerow([repr(v) if np.isfinite(v) else "" for v in r[:3]] + [str(int(r[3]))])
    assert (tmp_path / "a.csv").read_text() == buf.getvalue()
    assert on_disk == "".join(buf.getvalue().splitlines(keepends=True)[:101])


class _RowLoop:
    columns = list(LOG_COLUMNS)

    def __init__(self, log: np.ndarray):
        self.log = log

    def log_row(self, t, plant_q, theta, Q, cmd):
        return self.log[int(round(t))].tolist()


class _Cmd:
    mpc = None


def _fake_log(n: int) -> np.ndarray:
    """A log of n rows: a reference, a plant near it, an estimate near that, NaN solve times
    except every tenth row."""
    rng = np.random.default_rng(7)
    c = LOG_COLUMNS.index
    log = np.zeros((n, len(LOG_COLUMNS)))
    log[:, 0] = np.arange(n) * 0.002
    ref = np.array([0.0, 0.0, 0.4, 0.0, 0.0, 0.0]) + 0.01 * np.sin(np.arange(n)[:, None] * 0.01 + np.arange(6))
    log[:, c("ref_x"):c("ref_x") + 6] = ref
    log[:, c("x"):c("x") + 6] = ref + 1e-4 * rng.normal(size=(n, 6))
    log[:, c("est_x"):c("est_x") + 6] = log[:, c("x"):c("x") + 6] + 1e-5 * rng.normal(size=(n, 6))
    log[:, c("solve_time")] = np.where(np.arange(n) % 10 == 0, rng.uniform(1e-4, 1e-3, n), np.nan)
    log[:, c("slack")] = rng.uniform(0, 1e-3, n)
    return log


def test_the_recorder_streams_in_blocks_and_keeps_no_rows(tmp_path, model_vm):
    n, block = 2500, 1000
    log = _fake_log(n)
    loop = _RowLoop(log)
    figures, plot = LogSummary(model_vm), PlotLog(limit=300)
    with ResultSet(tmp_path / "o") as rs:
        stream = rs.stream_csv("log.csv", LOG_COLUMNS, int_columns=("mpc_status",))
        rec = Recorder(loop, stream=stream, consumers=[figures.add, plot.add], block_rows=block, flush_rows=64)
        for k in range(n):
            rec.record(float(k), None, None, None, _Cmd())
            if k == 700:  # flushed every 64 rows: on disk, whole rows, at most 64 behind
                _, rows = read_rows(rs.staging / "log.csv")
                assert 700 - 64 <= len(rows) <= 701
                assert [float(r[0]) for r in rows] == log[:len(rows), 0].tolist()
            assert rec._buf.shape == (block, len(LOG_COLUMNS))  # one block, whatever the rows
        rec.finish()
        with pytest.raises(RuntimeError, match="streamed"):
            rec.log()
    head, rows = read_rows(tmp_path / "o" / "log.csv")
    assert head == LOG_COLUMNS and len(rows) == n
    back = np.array([[float(x) if x else np.nan for x in r] for r in rows])
    assert np.array_equal(back, log, equal_nan=True)
    # the figures over three blocks: those of the whole log (a plain numpy computation)
    c = LOG_COLUMNS.index
    ref, true, est = (log[:, c(k):c(k) + 6] for k in ("ref_x", "x", "est_x"))
    pos = np.linalg.norm(true[:, :3] - ref[:, :3], axis=1)
    ang = angle_between(true[:, 3:], ref[:, 3:])
    s = figures.result(type("L", (), {"figures": lambda self: {}})(), 0)
    assert s["rms_position_error"] == pytest.approx(np.sqrt(np.mean(pos**2)), rel=1e-13)
    assert s["max_position_error"] == np.max(pos)
    assert s["rms_orientation_error"] == pytest.approx(np.sqrt(np.mean(ang**2)), rel=1e-13)
    assert s["max_estimation_error"]["position"] == np.max(np.linalg.norm(est[:, :3] - true[:, :3], axis=1))
    solve = log[:, c("solve_time")]
    solve = solve[np.isfinite(solve)]
    assert s["solve_time"] == {"median": np.median(solve), "p99": np.percentile(solve, 99), "max": np.max(solve)}
    assert s["max_slack"] == np.max(log[:, c("slack")])
    # the plots' rows: at most the limit; per bucket of stride rows the extremes of each column
    # and of the tracking error (a plain numpy computation); log(): every stride-th row
    rows, error = plot.envelope()
    assert plot.stride == 32 and len(rows) <= 300 < 2 * len(range(0, n, 16))
    lo, hi = _bucket_extremes(np.concatenate([log, ref - true], axis=1), plot.stride)
    got = np.concatenate([rows, error], axis=1)
    assert np.array_equal(np.fmin(got[0::2], got[1::2]), lo, equal_nan=True)
    assert np.array_equal(np.fmax(got[0::2], got[1::2]), hi, equal_nan=True)
    assert np.array_equal(plot.log(), log[::32], equal_nan=True)


def _bucket_extremes(x: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Per bucket of ``size`` rows (the last one shorter), the smallest and largest value of each
    column, NaN ignored (np.nanmin, np.nanmax)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a bucket of NaN only: NaN
        lo = np.array([np.nanmin(x[i:i + size], axis=0) for i in range(0, len(x), size)])
        hi = np.array([np.nanmax(x[i:i + size], axis=0) for i in range(0, len(x), size)])
    return lo, hi


def test_a_short_run_is_summarised_to_the_bit_as_one_block(model_vm):
    log = _fake_log(900)
    one = LogSummary(model_vm)
    one.add(log, LOG_COLUMNS)
    c = LOG_COLUMNS.index
    pos = np.linalg.norm(log[:, c("x"):c("x") + 3] - log[:, c("ref_x"):c("ref_x") + 3], axis=1)
    s = one.result(type("L", (), {"figures": lambda self: {}})(), 0)
    assert s["rms_position_error"] == float(np.sqrt(np.mean(pos**2)))


def _staged_log(out: Path, name: str, rows: int) -> Path | None:
    for p in out.glob(f".staging.*/{name}"):
        if p.stat().st_size and p.read_text().count("\n") > rows:
            return p
    return None


@pytest.mark.parametrize("command, log_name", [("simulate", "log.csv"), ("hil", "loop.csv")])
def test_a_killed_run_leaves_its_log_up_to_the_last_flush(tmp_path, command, log_name):
    exe = Path(sys.executable).with_name("hexapod")
    assert main([command, "figure8", "--duration", "0.05", "--out", str(tmp_path / "warm")]) == 0  # the cache
    out = tmp_path / "o"
    child = subprocess.Popen([str(exe), command, "figure8", "--duration", "60", "--out", str(out)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        start = time.monotonic()
        while _staged_log(out, log_name, 300) is None and time.monotonic() - start < 120 and child.poll() is None:
            time.sleep(0.05)
    finally:
        child.send_signal(signal.SIGKILL)
        child.communicate(timeout=60)
    assert child.returncode == -signal.SIGKILL
    staged = _staged_log(out, log_name, 300)
    assert staged is not None, list(out.rglob("*"))
    assert not (out / log_name).exists()  # nothing renamed into place: the staging folder kept
    text = staged.read_text()
    assert text.endswith("\n")  # whole rows only
    head, rows = read_rows(staged)
    assert head == LOG_COLUMNS and len(rows) >= 300
    # the rows of an uninterrupted run of that many cycles, but for the solve times (wall clock)
    ref = tmp_path / "ref"
    dt = 0.002
    assert main([command, "figure8", "--duration", repr(len(rows) * dt), "--out", str(ref)]) == 0
    _, full = read_rows(ref / log_name)
    keep = [i for i, c in enumerate(head) if c != "solve_time"]
    assert [[r[i] for i in keep] for r in rows] == [[r[i] for i in keep] for r in full[:len(rows)]]
    if command == "hil":  # the CAN log beside it, whole lines up to the same cycle
        can = (staged.parent / "can.log").read_text()
        assert can.endswith("\n") and float(can.splitlines()[-1].split()[0].strip("()")) >= float(rows[-1][0]) - dt
    assert unfinished_runs(out) == [staged.parent]
    if command == "hil":
        return
    # the next run into the folder names what the killed one left, and leaves it
    r = subprocess.run([str(exe), command, "figure8", "--duration", "0.01", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    note = [x for x in r.stderr.splitlines() if x.startswith("hexapod: note:")]
    assert len(note) == 1 and str(staged.parent) in note[0] and log_name in note[0]
    assert staged.read_text() == text


def test_a_full_disk_during_the_run_leaves_nothing_and_exits_2(tmp_path, capsys, monkeypatch):
    from hexapod.models import fileio

    real, calls = fileio._write_fd, {"n": 0}

    def write(fd, data):
        calls["n"] += 1
        if calls["n"] > 3:  # the header and two flushes, then the disk is full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd, data)

    monkeypatch.setattr(fileio, "_write_fd", write)
    out = tmp_path / "o"
    assert main(["simulate", "figure8", "--duration", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "log.csv: cannot be written (No space left on device)" in err, err
    assert not out.exists()


def test_real_time_records_only_and_writes_in_the_idle_time(tmp_path, model_vm):
    n = 700
    log = _fake_log(n)
    figures, plot = LogSummary(model_vm), PlotLog(limit=10 * n)
    with ResultSet(tmp_path / "o") as rs:
        stream = rs.stream_csv("log.csv", LOG_COLUMNS, int_columns=("mpc_status",))
        rec = Recorder(_RowLoop(log), stream=stream, consumers=[figures.add, plot.add], defer=True, block_rows=256)
        for k in range(n):
            rec.record(float(k), None, None, None, _Cmd())
            assert stream.rows == k  # nothing written in the cycle itself
            rec.idle(None if k % 3 else time.perf_counter() - 1.0)  # some idle times already over
            assert stream.flushed == k + 1
        rec.finish()
    _, rows = read_rows(tmp_path / "o" / "log.csv")
    assert np.array_equal(np.array([[float(x) if x else np.nan for x in r] for r in rows]), log, equal_nan=True)
    assert np.array_equal(plot.log(), log, equal_nan=True) and plot.stride == 1
    c = LOG_COLUMNS.index
    pos = np.linalg.norm(log[:, c("x"):c("x") + 3] - log[:, c("ref_x"):c("ref_x") + 3], axis=1)
    s = figures.result(type("L", (), {"figures": lambda self: {}})(), 0)
    assert s["rms_position_error"] == pytest.approx(np.sqrt(np.mean(pos**2)), rel=1e-13) and s["max_position_error"] == np.max(pos)
