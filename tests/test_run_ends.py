"""A closed loop's two ends: a profile from the planner as its reference, and how a run ends
(normal end, a stop, Ctrl-C) in exit status, console line and files (README, docs/controller.md)."""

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
from hexapod.controller.scenario import ProfileReference, load_scenario
from hexapod.models import POSE_NAMES, load_machine

ROOT = Path(__file__).resolve().parents[1]


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    rows = list(csv.reader(io.StringIO(path.read_text())))
    return rows[0], np.array([[float(c) if c else np.nan for c in r] for r in rows[1:]])


@pytest.fixture(scope="module")
def profile(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plan") / "plan"
    assert main(["plan", str(ROOT / "examples" / "plan_two_moves.toml"), "--out", str(out)]) == 0
    return out / "profile.csv"


def test_planned_profile_is_the_loops_reference(profile, tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "figure8", "--reference", str(profile), "--duration", "0.3", "--out", str(out)]) == 0
    head, prof = read_csv(profile)
    cols = [head.index(c) for c in ("t", *POSE_NAMES)]
    t_file, q_file = prof[:, cols[0]], prof[:, cols[1:]]
    lh, log = read_csv(out / "log.csv")
    ref = log[:, [lh.index(f"ref_{c}") for c in POSE_NAMES]]
    # the log's reference at its cycle times: the file's samples (both on the 1 ms grid) ...
    i = np.searchsorted(t_file, log[:, 0])
    assert np.allclose(t_file[i], log[:, 0], atol=1e-12)
    assert np.allclose(ref, q_file[i], rtol=0, atol=1e-12)
    # ... and the plant followed it
    plant = log[:, [lh.index(c) for c in POSE_NAMES[:3]]]
    assert np.max(np.linalg.norm(plant - ref[:, :3], axis=1)) < 1e-3


def test_profile_reference_interpolates_and_holds(profile):
    reference = ProfileReference.read(profile)
    head, prof = read_csv(profile)
    t_file = prof[:, head.index("t")]
    q_file = prof[:, [head.index(c) for c in POSE_NAMES]]
    q, _ = reference(t_file)
    assert np.array_equal(q, q_file)
    mid = 0.5 * (t_file[:-1] + t_file[1:]) + 0.1 * np.diff(t_file)
    q, dq = reference(mid)
    for a in range(6):
        assert np.allclose(q[:, a], np.interp(mid, t_file, q_file[:, a]), rtol=0, atol=1e-15)
    # the rate at interior samples: the central difference of the file's poses
    _, dq = reference(t_file[1:-1])
    central = (q_file[2:] - q_file[:-2]) / (t_file[2:] - t_file[:-2])[:, None]
    assert np.allclose(dq, central, rtol=0, atol=1e-9)
    # after the end: the last pose, at rest
    q, dq = reference(t_file[-1] + 5.0)
    assert np.array_equal(q, q_file[-1]) and not dq.any()


def test_scenario_profile_path_is_relative_to_the_scenario(profile, tmp_path):
    (tmp_path / "p.csv").write_text(profile.read_text())
    (tmp_path / "s.toml").write_text('duration = 0.5\n[reference]\nkind = "profile"\npath = "p.csv"\n')
    scenario = load_scenario(tmp_path / "s.toml")
    assert isinstance(scenario.reference, ProfileReference)
    assert np.array_equal(scenario.reference.q, ProfileReference.read(profile).q)


GOOD = "t,x,y,z,roll,pitch,yaw\n0,0,0,0.4,0,0,0\n0.001,0,0,0.4,0,0,0\n0.002,0,0,0.4,0,0,0\n"


@pytest.mark.parametrize("text, words", [
    ("t,x,y,z,roll,pitch\n0,0,0,0.4,0,0\n0.001,0,0,0.4,0,0\n", ["row 1", "missing yaw"]),
    (GOOD.replace("0.001,0,0,0.4", "0.001,abc,0,0.4"), ["row 3", "column x", "'abc' is not a number"]),
    (GOOD.replace("0.002,0,0,0.4,0,0,0", "0.002,0,0,0.4,0,nan,0"), ["row 4", "column pitch", "not finite"]),
    (GOOD.replace("0.002,0,0,0.4,0,0,0", "0.002,0,0,0.4,0,0,inf"), ["row 4", "column yaw", "not finite"]),
    (GOOD.replace("0.002,", "0.001,"), ["row 4", "column t", "strictly increasing"]),
    (GOOD.replace("0.002,", "0.0005,"), ["row 4", "column t", "strictly increasing"]),
    (GOOD.replace("\n0,", "\n0.5,", 1), ["row 2", "column t", "start at t = 0"]),
    ("t,x,y,z,roll,pitch,yaw\n0,0,0,0.4,0,0,0\n", ["1 data row", "at least 2"]),
    ("t,x,y,z,roll,pitch,yaw\n", ["no data rows"]),
    ("", ["empty"]),
    (GOOD.replace("0.001,0,0,0.4", "0.001,0_1,0,0.4"), ["row 3", "column x", "not a number"]),
    (GOOD.replace("0.001,0,0,0.4,0,0,0", "0.001,0,0,0.4,0,0"), ["row 3", "expected 7 values"]),
])
@pytest.mark.parametrize("command", ["simulate", "hil"])
def test_bad_profile_exits_2_naming_file_row_and_column(tmp_path, capsys, text, words, command):
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    out = tmp_path / "out"
    code = main([command, "figure8", "--reference", str(bad), "--duration", "0.1", "--out", str(out)])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and str(bad) in err, err
    for w in words:
        assert w in err, err
    assert not out.exists()


# -- how a run ends --------------------------------------------------------------------------


def test_normal_run_exits_0_without_stop_line(tmp_path, capsys):
    assert main(["simulate", "figure8", "--duration", "0.2", "--out", str(tmp_path / "o")]) == 0
    out, err = capsys.readouterr()
    assert "STOPPED" not in out and err == ""
    assert "ending" not in (tmp_path / "o" / "summary.json").read_text()


def failing_after(monkeypatch, calls: int) -> None:
    """Every NMPC solve after the first ``calls`` fails (the RTI's QP reports no solution)."""
    from hexapod.controller import mpc

    real = mpc.RTISolver.solve
    count = {"n": 0}

    def solve(self, *args, **kwargs):
        count["n"] += 1
        if count["n"] > calls:
            return mpc.SolveOutcome(None, False, False, "patched failure", 0)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(mpc.RTISolver, "solve", solve)


def test_repeated_solver_failures_stop_the_run_exit_1(tmp_path, capsys, monkeypatch):
    failing_after(monkeypatch, 20)  # NMPC steps every 10 ms: failures from t = 0.2 s
    out_dir = tmp_path / "o"
    code = main(["simulate", "figure8", "--duration", "0.6", "--out", str(out_dir)])
    out, _ = capsys.readouterr()
    assert code == 1
    line = next(x for x in out.splitlines() if x.startswith("STOPPED at t = "))
    assert "repeated solver failures" in line
    summary = json.loads((out_dir / "summary.json").read_text())
    t_stop = float(line.split("t = ")[1].split(" s")[0])
    assert summary["stopped"] and abs(summary["stop_time"] - t_stop) < 1e-3
    assert 0.2 < t_stop < 0.6
    for name in ("log.csv", "tracking.png", "constraints.png"):
        assert (out_dir / name).stat().st_size > 0
    head, log = read_csv(out_dir / "log.csv")
    status = log[:, head.index("mpc_status")]
    assert np.all(status[log[:, 0] > t_stop + 1e-9] == 4)  # in the controlled stop after it


def test_plant_leaving_its_domain_ends_the_log_there_exit_1(tmp_path, capsys, monkeypatch):
    from hexapod.controller.sim import plant as plant_mod

    real = plant_mod.Plant.step

    def step(self, Q, dt=None):
        if self.t >= 0.25 - 1e-9:
            raise plant_mod.PlantError(f"plant at t = {self.t:.6f} s: left the model's domain (patched)")
        return real(self, Q, dt)

    monkeypatch.setattr(plant_mod.Plant, "step", step)
    out_dir = tmp_path / "o"
    code = main(["simulate", "figure8", "--duration", "0.5", "--out", str(out_dir)])
    out, err = capsys.readouterr()
    assert code == 1 and "Traceback" not in err
    assert "STOPPED at t = 0.250 s: plant at t = 0.250000 s: left the model's domain" in out
    _, log = read_csv(out_dir / "log.csv")
    dt = load_machine().drive_cycle
    n = round(0.25 / dt)  # the cycles before the plant's step at 0.25 s
    assert len(log) == n and np.allclose(log[:, 0], np.arange(n) * dt)
    assert json.loads((out_dir / "summary.json").read_text())["ending"] == "failed"


def test_hil_fault_that_stops_exits_1_and_writes_its_files(tmp_path, capsys):
    out_dir = tmp_path / "o"
    code = main(["hil", "figure8", "--duration", "0.4", "--fault", "drive-fault:node=3,at=0.2", "--out", str(out_dir)])
    out, _ = capsys.readouterr()
    assert code == 1, out
    line = next(x for x in out.splitlines() if x.startswith("STOPPED at t = "))
    summary = json.loads((out_dir / "summary.json").read_text())
    assert not summary["stop"]["normal_end"] and summary["stop"]["reason"] in line
    assert 0.2 <= summary["stop"]["time"] < 0.4
    for name in ("loop.csv", "can.log", "tracking.png", "hil.png"):
        assert (out_dir / name).stat().st_size > 0


@pytest.mark.parametrize("command, log_name", [("simulate", "log.csv"), ("hil", "loop.csv")])
def test_sigint_mid_run_exits_130_with_the_log_up_to_then(tmp_path, command, log_name):
    out_dir = tmp_path / "o"
    exe = Path(sys.executable).with_name("hexapod")
    # the compiled functions into the suite's cache, which the child shares: its set-up is short
    assert main([command, "figure8", "--duration", "0.05", "--out", str(tmp_path / "warm")]) == 0
    # SIGINT once the cycles run: the HIL's CAN log (written during the run) past 100 kB;
    # simulate shows nothing until its end, so a fixed wait, longer again if it hit the set-up
    for wait in (6.0, 15.0, 40.0):
        child = subprocess.Popen([str(exe), command, "figure8", "--duration", "60", "--out", str(out_dir)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        start = time.monotonic()
        while time.monotonic() - start < (120 if command == "hil" else wait) and child.poll() is None:
            time.sleep(0.1)
            if command == "hil" and any(p.stat().st_size > 100_000 for p in tmp_path.rglob("*can*.log")
                                           if "warm" not in p.parts):
                break
        child.send_signal(signal.SIGINT)
        out, err = child.communicate(timeout=120)
        if "interrupted at t" in err:
            break
    assert child.returncode == 130, (out, err)
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("interrupted at t = "), err
    t_int = float(lines[0].split("t = ")[1].split(" s")[0])
    assert 0 < t_int < 60
    _, log = read_csv(out_dir / log_name)
    dt = load_machine().drive_cycle
    assert len(log) > 0 and np.allclose(log[:, 0], np.arange(len(log)) * dt)
    summary = json.loads((out_dir / "summary.json").read_text())
    if command == "simulate":
        assert abs(log[-1, 0] + dt - t_int) < 1.5 * dt  # the rows end at the interruption
    else:
        # the HIL goes on through a controlled stop: the setpoints come to rest (within what the
        # jerk-limited stop from full speed takes), then the quick stop's tail
        events = [e for e in summary["events"] if e["kind"] in ("interrupted", "at_rest")]
        assert [e["kind"] for e in events] == ["interrupted", "at_rest"], events
        assert abs(events[0]["time"] - t_int) < 1.5 * dt and 0 <= events[1]["time"] - t_int < 0.5
        assert t_int < log[-1, 0] < events[1]["time"] + 0.5
        assert summary["stop"]["reason"] == "interrupted" and not summary["stop"]["normal_end"]
    assert summary["ending"] == "interrupted" and summary["cycles"] == len(log)
    assert (out_dir / "tracking.png").exists()
    if command == "hil":
        # the drives' last RPDO1s: controlword 0x0002 (quick stop), then NMT pre-operational
        frames = (out_dir / "can.log").read_text().splitlines()[-7:]
        rpdo = [f.split()[2] for f in frames[:6]]
        assert sorted(r.split("#")[0] for r in rpdo) == [f"{0x200 + n:03X}" for n in range(1, 7)]
        assert all(r.split("#")[1].startswith("0200") for r in rpdo) and frames[-1].split()[2] == "000#8000"
