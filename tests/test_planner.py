"""The planner: written profiles checked by finite differences of the CSV itself, poses and
theta consistent through an independent numpy IK, waypoints reached, infeasible motions
reported at the right place, bad files rejected."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hexapod.cli.main import main
from hexapod.models import Model, load_machine
from hexapod.planner import load_trajectory, plan_waypoints, trajectory_from_dict, virtual_move
from hexapod.planner.output import PROFILE_COLUMNS
from tests import reference_numpy as rn
from tests.conftest import REF

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
V, A, J = 0.5, 10.0, 500.0  # docs/conventions.md §6


@pytest.fixture(scope="module")
def model():
    return Model(load_machine())


def _read_profile(path: Path):
    header = path.read_text().splitlines()[0].split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    return header, data


@pytest.fixture(scope="module", params=["cartesian", "joint"])
def written(request, tmp_path_factory):
    out = tmp_path_factory.mktemp(request.param)
    code = main(["plan", str(EXAMPLES / "plan_two_moves.toml"), "--planner", request.param, "--out", str(out)])
    return request.param, code, out


def test_profile_columns_and_report(written):
    planner, code, out = written
    assert code == 0
    header, data = _read_profile(out / "profile.csv")
    assert header == PROFILE_COLUMNS and len(header) == 25
    report = json.loads((out / "report.json").read_text())
    assert report["ok"] is True and report["violations"] == [] and report["first_violation"] is None
    assert report["duration"] == pytest.approx(data[-1, 0])
    assert (out / "profile.png").read_bytes()[:4] == b"\x89PNG"
    np.testing.assert_allclose(np.diff(data[:, 0]), 1e-3, atol=1e-12)  # the sample rate of the file
    for key in ("velocity", "acceleration", "jerk", "stroke_min", "stroke_max", "sigma_det_E", "alpha", "e_z"):
        assert "value" in report["maxima"][key] and "limit" in report["maxima"][key]
    # at least 12 significant digits in the file
    first_line = (out / "profile.csv").read_text().splitlines()[1].split(",")
    assert len(first_line[1].replace(".", "").lstrip("0")) >= 12


def test_limits_hold_by_finite_differences_of_the_csv(written):
    _, _, out = written
    _, data = _read_profile(out / "profile.csv")
    t, th, dth, ddth = data[:, 0], data[:, 1:7], data[:, 7:13], data[:, 13:19]
    dt = t[1] - t[0]
    v_fd = np.diff(th, axis=0) / dt
    a_fd = np.diff(dth, axis=0) / dt
    j_fd = np.diff(ddth, axis=0) / dt
    # a finite difference is the mean over one period, so it obeys the bound of the derivative
    assert np.max(np.abs(v_fd)) <= V * (1 + 1e-6)
    assert np.max(np.abs(a_fd)) <= A * (1 + 1e-6)
    assert np.max(np.abs(j_fd)) <= J * (1 + 1e-6)
    assert np.all(th >= 0.0) and np.all(th <= 0.30)
    # the derivative columns are consistent with the positions (mean of neighbours vs FD)
    np.testing.assert_allclose(v_fd, 0.5 * (dth[1:] + dth[:-1]), atol=2e-3)


def test_pose_and_theta_consistent_through_numpy_ik(written):
    _, _, out = written
    _, data = _read_profile(out / "profile.csv")
    for row in data[:: max(1, len(data) // 60)]:
        theta, margin = rn.ik(row[19:25], REF.a, REF.b, REF.l)
        assert np.all(margin > 0)
        np.testing.assert_allclose(row[1:7], theta, atol=1e-10)


def test_waypoints_are_reached(written):
    planner, _, out = written
    _, data = _read_profile(out / "profile.csv")
    report = json.loads((out / "report.json").read_text())
    wp = load_trajectory(EXAMPLES / "plan_two_moves.toml")
    ends = [0.0] + [s["start"] + s["move_duration"] for s in report["segments"]]
    for k, t_end in enumerate(ends):
        i = int(round(t_end * 1000))
        np.testing.assert_allclose(data[i, 19:25], wp.poses[k], atol=1e-9)
        np.testing.assert_allclose(data[i, 7:13], 0.0, atol=1e-9)  # rest at every waypoint of this file
    # the dwell of 0.2 s at waypoint 1 is spent at rest
    s0 = report["segments"][0]
    assert s0["dwell"] == pytest.approx(0.2)
    i0, i1 = int(round((s0["start"] + s0["move_duration"]) * 1000)), int(round(s0["end"] * 1000))
    assert np.ptp(data[i0:i1 + 1, 1:7], axis=0).max() < 1e-12
    # the given duration of 0.8 s is kept
    assert s0["move_duration"] == pytest.approx(0.8)
    if planner == "joint":
        d = report["path_deviation"]
        assert 0 < d["max_position_error"] < 0.01 and d["max_angle_error"] < math.radians(2)


def test_cartesian_timing_is_stretched_until_a_limit_is_active(model, tmp_path):
    """Without a duration the segment takes the shortest time: one limit is reached (to the 0.2 % margin)."""
    wp = trajectory_from_dict({"waypoint": [{"pose": [0, 0, 0.40, 0, 0, 0]}, {"pose": [0.05, -0.03, 0.43, 6, 0, -5]}]})
    plan = plan_waypoints(model, wp, "cartesian")
    assert plan.ok
    p = plan.profile
    dt = 1e-3
    ratios = [np.max(np.abs(np.diff(p.theta, axis=0) / dt)) / V, np.max(np.abs(p.ddtheta)) / A, np.max(np.abs(p.dddtheta)) / J]
    assert max(ratios) > 0.99 and max(ratios) <= 1.0
    # the straight line is followed exactly: every pose is on the segment
    q0, q1 = wp.poses
    s = (p.q[:, 0] - q0[0]) / (q1[0] - q0[0])
    np.testing.assert_allclose(p.q, q0 + s[:, None] * (q1 - q0), atol=1e-15)


def test_infeasible_example_names_segment_and_quantity(tmp_path, capsys):
    out = tmp_path / "bad"
    code = main(["plan", str(EXAMPLES / "plan_infeasible.toml"), "--out", str(out)])
    assert code == 1
    report = json.loads((out / "report.json").read_text())
    assert report["ok"] is False
    first = report["first_violation"]
    assert first["quantity"] == "alpha" and first["segment"] == 1
    assert first["limit"] == pytest.approx(math.radians(45))
    # independent check: at the reported sample the roll is where alpha crosses 45 deg (about 32 deg)
    _, data = _read_profile(out / "profile.csv")
    roll = math.degrees(data[first["sample"], 22])
    assert 30 < roll < 34
    alpha = rn.pressure_angles(data[first["sample"], 19:25], REF.a, REF.b, REF.l)
    assert alpha.max() > math.radians(45)
    alpha_before = rn.pressure_angles(data[first["sample"] - 1, 19:25], REF.a, REF.b, REF.l)
    assert alpha_before.max() <= math.radians(45) + 1e-9
    assert "first violation: alpha" in capsys.readouterr().out


def test_timed_samples_are_followed(tmp_path, model):
    f = tmp_path / "poses.csv"
    ts = np.linspace(0, 2.0, 21)
    rows = ["t,x,y,z,roll,pitch,yaw"] + [f"{t},{0.03 * math.sin(math.pi * t)},0,{0.40 + 0.01 * t},{3 * math.sin(math.pi * t)},0,0" for t in ts]
    f.write_text("\n".join(rows) + "\n")
    out = tmp_path / "timed"
    assert main(["plan", "--poses", str(f), "--out", str(out)]) == 0
    _, data = _read_profile(out / "profile.csv")
    assert data[-1, 0] == pytest.approx(2.0)
    for t in ts:
        i = int(round(t * 1000))
        assert data[i, 19] == pytest.approx(0.03 * math.sin(math.pi * t), abs=1e-12)
        assert math.degrees(data[i, 22]) == pytest.approx(3 * math.sin(math.pi * t), abs=1e-9)


def test_virtual_move(model, capsys):
    ok = virtual_move(model, model.machine.home, np.array([0.03, 0.0, 0.41, 0, math.radians(4), 0]))
    assert ok.ok and ok.profile.duration > 0
    bad = virtual_move(model, model.machine.home, np.array([0, 0, 0.40, math.radians(40), 0, 0]), planner="joint")
    assert not bad.ok and {v["quantity"] for v in bad.violations} >= {"alpha"}
    assert main(["move", "0.03", "0", "0.41", "0", "4", "0"]) == 0
    assert main(["move", "0", "0", "0.40", "40", "0", "0", "--json"]) == 1
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["first_violation"]["quantity"] == "alpha"


@pytest.mark.parametrize(
    "text, words",
    [
        ("[[waypoint]]\npose = [0, 0, 0.4, 0, 0, 0]\n", ["at least two"]),
        ("[[waypoint]]\npose = [0, 0, 0.4, 0, 0]\n[[waypoint]]\npose = [0, 0, 0.4, 0, 0, 0]\n", ["waypoint[0].pose = [0, 0, 0.4, 0, 0]", "6 numbers (x y z in m"]),
        ("[[waypoint]]\npose = [0, 0, 0.4, 0, 0, 0]\n[[waypoint]]\npose = [0, 0, 0.4, 0, 0, 0]\nduration = -1\n", ["waypoint[1].duration", "-1", "> 0"]),
        ("[[waypoint]]\npose = [0, 0, 0.4, 0, 0, 0]\n[[waypoint]]\npose = [0, 0, 0.4, 0, 0, 0]\nspeed = 2\n", ["waypoint[1].speed = 2: unknown key; expected one of pose, duration, dwell"]),
        ("sample_rate = 0\n[[waypoint]]\npose = [0, 0, 0.4, 0, 0, 0]\n[[waypoint]]\npose = [0, 0, 0.4, 0, 0, 0]\n", ["sample_rate", "0"]),
        ("velocity = 1\n", ["traj.toml: velocity = 1: unknown key; expected one of machine, sample_rate"]),
        ("planner = 'fast'\n[[waypoint]]\npose = [0, 0, 0.4, 0, 0, 0]\n[[waypoint]]\npose = [0, 0, 0.4, 0, 0, 0]\n", ["planner", "'fast'"]),
        ("[[waypoint]]\npose = [0, 0, 'a', 0, 0, 0]\n[[waypoint]]\npose = [0, 0, 0.4, 0, 0, 0]\n", ["waypoint[0].pose[2]", "'a'"]),
    ],
)
def test_bad_trajectory_files_exit_2_and_write_nothing(tmp_path, capsys, text, words):
    f = tmp_path / "traj.toml"
    f.write_text(text)
    out = tmp_path / "out"
    assert main(["plan", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and all(w in err for w in words), err
    assert not out.exists()


def test_bad_timed_samples(tmp_path, capsys):
    f = tmp_path / "p.csv"
    f.write_text("t,x,y,z,roll,pitch,yaw\n0,0,0,0.4,0,0,0\n0.5,0,0,0.4,0,0,0\n0.5,0,0,0.41,0,0,0\n")
    assert main(["plan", "--poses", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "row 4" in err and "column t" in err


def test_optimal_example_is_feasible_where_the_straight_line_is_not(tmp_path):
    straight, optimal = tmp_path / "straight", tmp_path / "optimal"
    assert main(["plan", str(EXAMPLES / "plan_optimal.toml"), "--out", str(straight)]) == 1
    r = json.loads((straight / "report.json").read_text())
    assert r["first_violation"]["quantity"] == "alpha"
    assert main(["plan", str(EXAMPLES / "plan_optimal.toml"), "--optimal", "--out", str(optimal)]) == 0
    r = json.loads((optimal / "report.json").read_text())
    assert r["ok"] and r["planner"].startswith("optimal")
    _, data = _read_profile(optimal / "profile.csv")
    wp = load_trajectory(EXAMPLES / "plan_optimal.toml")
    np.testing.assert_allclose(data[0, 19:25], wp.poses[0], atol=1e-9)
    np.testing.assert_allclose(data[-1, 19:25], wp.poses[1], atol=1e-9)
    # independent re-check of every 10th sample: alpha from numpy's inverse of E
    for row in data[::10]:
        assert rn.pressure_angles(row[19:25], REF.a, REF.b, REF.l).max() <= math.radians(45) + 1e-9
    dt = data[1, 0] - data[0, 0]
    assert np.max(np.abs(np.diff(data[:, 1:7], axis=0) / dt)) <= V * (1 + 1e-6)
    assert np.max(np.abs(np.diff(data[:, 7:13], axis=0) / dt)) <= A * (1 + 1e-6)
    assert np.max(np.abs(np.diff(data[:, 13:19], axis=0) / dt)) <= J * (1 + 1e-6)
