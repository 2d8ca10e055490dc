"""The real-time HIL's streamed logs under signals (docs/outputs.md, "Long runs"): ``hexapod hil
--realtime`` as a child process, SIGKILLed or SIGINTed once its cycles run. Nothing here
asserts a timing: the tests wait for the staging folder's log to grow before signalling, and
the only bound on the rows is the physical one (real time cannot log more cycles than the wall
clock has run)."""

from __future__ import annotations

import csv
import io
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hexapod.cli.main import main
from hexapod.controller.loop import LOG_COLUMNS
from hexapod.hil.trace import DRIVE_COLUMNS, SETPOINT_COLUMNS
from hexapod.models.machine import load_machine

EXE = Path(sys.executable).with_name("hexapod")
ROWS = 150  # rows in the staging folder's loop.csv before the signal (0.3 s of 2 ms cycles)


@pytest.fixture(scope="module")
def warm(tmp_path_factory) -> None:
    """The compiled functions in the suite's cache, which the children share (a short set-up)."""
    assert main(["hil", "figure8", "--duration", "0.02", "--out", str(tmp_path_factory.mktemp("warm") / "o")]) == 0


def _rows(path: Path) -> tuple[list[str], list[list[str]]]:
    rows = list(csv.reader(io.StringIO(path.read_text())))
    return rows[0], rows[1:]


def _staged(out: Path, name: str) -> Path | None:
    return next(iter(out.glob(f".staging.*/{name}")), None)


def _start(out: Path, attempts: int = 3) -> tuple[subprocess.Popen, float, int, Path]:
    """The child running a real-time HIL run, once its staged loop.csv holds ROWS rows: (child,
    its start on the monotonic clock, the rows seen then, its output folder). On a loaded
    machine a real-time run can end before that (its drives fault on late setpoints, and with
    no idle time nothing is flushed before the end): then it is run again, into a new folder."""
    for attempt in range(attempts):
        folder = out.with_name(f"{out.name}{attempt}")
        start = time.monotonic()
        child = subprocess.Popen([str(EXE), "hil", "figure8", "--realtime", "--duration", "3", "--out", str(folder)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        seen = 0
        while child.poll() is None and time.monotonic() - start < 120:
            staged = _staged(folder, "loop.csv")
            seen = staged.read_text().count("\n") - 1 if staged is not None else 0
            if seen >= ROWS:
                return child, start, seen, folder
            time.sleep(0.02)
        if child.poll() is None:
            break
        child.communicate(timeout=60)
    return child, start, seen, folder


def test_a_killed_real_time_run_leaves_whole_rows_up_to_its_last_flush(tmp_path, warm):
    child, start, seen, out = _start(tmp_path / "o")
    child.send_signal(signal.SIGKILL)
    elapsed = time.monotonic() - start
    stdout, stderr = child.communicate(timeout=60)
    assert child.returncode == -signal.SIGKILL and seen >= ROWS, f"the run ended before it was killed: {stdout}, {stderr}"
    staged = _staged(out, "loop.csv")
    assert staged is not None and not (out / "loop.csv").exists()
    dt = load_machine().drive_cycle
    for name, columns in (("loop.csv", LOG_COLUMNS), ("setpoints.csv", SETPOINT_COLUMNS), ("drives.csv", DRIVE_COLUMNS)):
        text = (staged.parent / name).read_text()
        assert text.endswith("\n"), name  # whole rows only
        head, rows = _rows(staged.parent / name)
        assert head == list(columns) and all(len(r) == len(head) for r in rows), name
        t = np.array([float(r[0]) for r in rows])
        assert np.all(np.diff(t) > 0), name
        if name != "drives.csv":  # the loop's cycles: t = k * cycle from the first
            assert np.allclose(t, np.arange(len(t)) * dt, rtol=0, atol=1e-12), name
    _, rows = _rows(staged)
    # the file only grows, and real time logs no more cycles than the wall clock ran
    assert seen <= len(rows) <= elapsed / dt
    _, sp = _rows(staged.parent / "setpoints.csv")
    n = min(len(sp), len(rows))  # flushed one after the other: a kill between them leaves them apart
    assert n and [r[0] for r in sp[:n]] == [r[0] for r in rows[:n]]
    can_log = (staged.parent / "can.log").read_text()
    assert can_log.endswith("\n")


def test_ctrl_c_in_a_real_time_run_stops_the_drives_exits_130_and_writes_its_files(tmp_path, warm):
    child, _, seen, out = _start(tmp_path / "o")
    child.send_signal(signal.SIGINT)
    stdout, stderr = child.communicate(timeout=120)
    assert seen >= ROWS, f"the run ended before it was interrupted: {child.returncode}, {stdout[-2000:]}, {stderr[-2000:]}"
    assert child.returncode == 130, (stdout, stderr)
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted at t = "), stderr
    for name in ("loop.csv", "setpoints.csv", "drives.csv", "can.log", "summary.json", "tracking.png", "hil.png",
                 "report.html"):
        assert (out / name).stat().st_size > 0, name
    assert not list(out.glob(".staging.*"))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ending"] == "interrupted" and not summary["stop"]["normal_end"]
    kinds = [e["kind"] for e in summary["events"]]
    assert "interrupted" in kinds
    assert any(e["reaction"] == "quick stop command to all drives" for e in summary["events"]), summary["events"]
    _, rows = _rows(out / "loop.csv")
    _, sp = _rows(out / "setpoints.csv")
    assert summary["cycles"] == len(rows) == len(sp) >= seen
    assert int(sp[-1][-1]) == 0x0002  # the last controlword sent: quick stop
    # each drive's last RPDO1 in the CAN log: controlword 0x0002 (quick stop) first
    last: dict[str, str] = {}
    for line in (out / "can.log").read_text().splitlines():
        cob, _, data = line.split()[2].partition("#")
        if cob in {f"{0x200 + n:03X}" for n in range(1, 7)}:
            last[cob] = data
    assert len(last) == 6 and all(d.startswith("0200") for d in last.values()), last
