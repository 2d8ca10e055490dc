"""The hexapod command: analyze and workspace, their outputs and their error discipline."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hexapod.cli.main import main

KEYS = ["pose", "reachable", "theta", "reach_margin", "within_stroke", "E", "det_E", "sigma_det_E",
        "alpha", "e_z", "singular", "violations", "det_gradient", "singular_twists"]


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_table_at_home(capsys):
    code, out, err = run(capsys, "analyze", "--pose", "0", "0", "0.40", "0", "0", "0")
    assert code == 0 and err == ""
    # docs/conventions.md §6: theta_i = 0.1106 m, det(E) = 0.01224 m^3, alpha_i = 32.3 deg
    assert out.count("0.1106") == 6 and "0.0122368" in out and out.count("32.315") >= 6
    assert "every limit holds" in out


def test_json_at_home(capsys):
    code, out, _ = run(capsys, "analyze", "--pose", "0", "0", "0.40", "0", "0", "0", "--json")
    assert code == 0
    r = json.loads(out)
    assert list(r) == KEYS
    assert r["reachable"] and r["within_stroke"] and not r["singular"] and r["violations"] == []
    assert r["theta"] == pytest.approx([0.11065] * 6, abs=1e-5)
    assert r["det_E"] == pytest.approx(0.01224, abs=1e-5)
    assert r["alpha"] == pytest.approx([math.radians(32.3)] * 6, abs=math.radians(0.05))
    assert np.array(r["E"]).shape == (6, 6)
    assert r["det_gradient"] is None and r["singular_twists"] is None


def test_near_singular_pose_reports_gradient_and_twists(capsys):
    # pure roll of 56 deg: det(E) just below eps* = 0.004 (docs/conventions.md §6)
    code, out, _ = run(capsys, "analyze", "--pose", "0", "0", "0.40", "56", "0", "0", "--json")
    r = json.loads(out)
    assert code == 0 and r["singular"] is True
    assert r["sigma_det_E"] < 0.004
    assert {"quantity": "sigma_det_E", "leg": None, "value": r["sigma_det_E"], "limit": 0.004} in r["violations"]
    g = np.array(r["det_gradient"])
    T = np.array(r["singular_twists"])
    assert T.shape == (5, 6) and np.linalg.matrix_rank(T) == 5
    np.testing.assert_allclose(T @ g, 0, atol=1e-12)
    # the gradient agrees with a finite difference of det(E) along a pure x translation
    h = 1e-6
    dets = []
    for dx in (h, -h):
        _, o, _ = run(capsys, "analyze", "--pose", f"{dx:.7f}", "0", "0.40", "56", "0", "0", "--json")
        dets.append(json.loads(o)["det_E"])
    assert g[0] == pytest.approx((dets[0] - dets[1]) / (2 * h), rel=1e-5)


def test_csv_one_object_per_line_in_order(tmp_path, capsys):
    f = tmp_path / "poses.csv"
    f.write_text("x,y,z,roll,pitch,yaw\n0,0,0.40,0,0,0\n0.5,0,0.40,0,0,0\n0,0,0.60,0,0,0\n0,0,0.40,40,0,0\n")
    code, out, _ = run(capsys, "analyze", "--poses", str(f))
    assert code == 0
    lines = [json.loads(line) for line in out.strip().splitlines()]
    assert len(lines) == 4
    assert [r["pose"][0] for r in lines] == [0, 0.5, 0, 0]
    home, far, high, rolled = lines
    assert home["violations"] == []
    # x = 0.5 m: several legs cannot reach (|A_i - B_i| horizontally > l = 0.35 m)
    assert not far["reachable"] and far["E"] is None and None in far["theta"]
    assert all(v["quantity"] == "reach" for v in far["violations"])
    # z = 0.60 m: theta = 0.31 m > stroke max 0.30 m
    assert high["reachable"] and not high["within_stroke"]
    assert {v["quantity"] for v in high["violations"]} == {"stroke"}
    assert all(v["limit"] == 0.30 for v in high["violations"])
    # roll 40 deg: beyond alpha_KP = 45 deg (reached near 32 deg), det still above eps*
    assert {v["quantity"] for v in rolled["violations"]} == {"alpha"}
    assert rolled["pose"][3] == pytest.approx(math.radians(40))


def test_csv_columns_in_any_order(tmp_path, capsys):
    f = tmp_path / "p.csv"
    f.write_text("yaw,pitch,roll,z,y,x\n0,0,5,0.40,0.01,0.02\n")
    _, out, _ = run(capsys, "analyze", "--poses", str(f))
    assert json.loads(out)["pose"] == pytest.approx([0.02, 0.01, 0.40, math.radians(5), 0, 0])


@pytest.mark.parametrize(
    "content, words",
    [
        ("x,y,z,roll,pitch,yaw\n0,0,0.4,0,0,0\n0,0,0.4,0,0\n", ["row 3", "expected 6 values, got 5"]),
        ("x,y,z,roll,pitch,yaw\n0,0,0.4,0,0,0\n0,0,abc,0,0,0\n", ["row 3", "column z", "'abc'"]),
        ("x,y,z,roll,pitch,yaw\n0,0,nan,0,0,0\n", ["row 2", "column z", "not finite"]),
        ("x,y,z,roll,pitch\n0,0,0.4,0,0\n", ["row 1", "missing yaw"]),
        ("x,y,z,roll,pitch,yaw,w\n0,0,0.4,0,0,0,1\n", ["unknown w"]),
        ("x,y,z,roll,pitch,yaw\n", ["no data rows"]),
    ],
)
def test_bad_csv_exits_2_with_one_line_and_no_output(tmp_path, capsys, content, words):
    f = tmp_path / "bad.csv"
    f.write_text(content)
    code, out, err = run(capsys, "analyze", "--poses", str(f))
    assert code == 2 and out == ""
    assert err.count("\n") == 1
    for w in words:
        assert w in err


@pytest.mark.parametrize(
    "argv, words",
    [
        (["analyze", "--pose", "0", "0", "nan", "0", "0", "0"], ["Z", "not finite"]),
        (["analyze", "--pose", "0", "0", "x", "0", "0", "0"], ["Z", "'x'"]),
        (["analyze", "--pose", "0", "0", "0.4", "0", "0"], ["--pose", "6"]),
        (["analyze"], ["--pose", "--poses"]),
        (["analyze", "--pose", "0", "0", "0.4", "0", "0", "0", "--poses", "f.csv"], ["not allowed"]),
    ],
)
def test_bad_arguments_exit_2(capsys, argv, words):
    try:
        code = main(argv)
    except SystemExit as stop:  # argparse's own errors
        code = stop.code
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1
    for w in words:
        assert w in err


def test_bad_machine_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "m.toml"
    from hexapod.models import reference_machine_path

    bad.write_text(reference_machine_path().read_text().replace("l = 0.35", "l = -0.35"))
    code, out, err = run(capsys, "analyze", "--machine", str(bad), "--pose", "0", "0", "0.4", "0", "0", "0")
    assert code == 2 and out == ""
    assert "geometry.l" in err and "-0.35" in err


def test_own_machine_file_is_used(tmp_path, capsys):
    from hexapod.models import reference_machine_path

    f = tmp_path / "m.toml"
    f.write_text(reference_machine_path().read_text().replace("l = 0.35", "l = 0.40"))
    _, out, _ = run(capsys, "analyze", "--machine", str(f), "--pose", "0", "0", "0.4", "0", "0", "0", "--json")
    r = json.loads(out)
    # theta = z - sqrt(l^2 - g^2) with g the horizontal distance A_i B_i at home
    a = np.array([0.15 * np.cos(np.radians(-10)), 0.15 * np.sin(np.radians(-10))])
    b = np.array([0.30 * np.cos(np.radians(-45)), 0.30 * np.sin(np.radians(-45))])
    assert r["theta"][0] == pytest.approx(0.4 - math.sqrt(0.40**2 - np.sum((a - b) ** 2)), abs=1e-12)


def test_workspace_writes_csv_plot_and_home(tmp_path, capsys):
    out_dir = tmp_path / "ws"
    code, out, _ = run(capsys, "workspace", "--out", str(out_dir), "--points", "21")
    assert code == 0
    for name in ("workspace.csv", "workspace.png", "home.json"):
        assert (out_dir / name).stat().st_size > 0 and str(out_dir / name) in out
    rows = (out_dir / "workspace.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 21 * 21
    header = rows[0].split(",")
    centre = dict(zip(header, rows[1 + 10 * 21 + 10].split(",")))
    assert float(centre["x"]) == 0 and float(centre["y"]) == 0 and centre["feasible"] == "1"
    assert float(centre["sigma_det_E"]) == pytest.approx(0.01224, abs=1e-5)
    corner = dict(zip(header, rows[1].split(",")))
    assert corner["reachable"] == "0" and corner["limit"] == "reach"
    assert (out_dir / "workspace.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out_dir / "home.json").read_text())["violations"] == []


def test_workspace_bad_input_keeps_existing_files(tmp_path, capsys):
    out_dir = tmp_path / "ws"
    out_dir.mkdir()
    (out_dir / "workspace.csv").write_text("previous\n")
    code, _, err = run(capsys, "workspace", "--out", str(out_dir), "--half-width", "-1")
    assert code == 2 and "--half-width" in err
    assert (out_dir / "workspace.csv").read_text() == "previous\n"
    assert sorted(p.name for p in out_dir.iterdir()) == ["workspace.csv"]


def test_console_script_exit_status(tmp_path):
    exe = Path(sys.executable).with_name("hexapod")
    ok = subprocess.run([str(exe), "analyze", "--pose", "0", "0", "0.4", "0", "0", "0", "--json"],
                        capture_output=True, text=True, env=dict(os.environ))
    assert ok.returncode == 0 and json.loads(ok.stdout)["reachable"] is True
    bad = subprocess.run([str(exe), "analyze", "--pose", "0", "0", "inf", "0", "0", "0"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stdout == "" and len(bad.stderr.strip().splitlines()) == 1


def test_hil_console_counts_the_cycles_of_the_run_not_the_plotted_rows():
    """The console line of a HIL run comes from the run's cycle count and stop time (a streamed
    run's log in memory holds only the plots' rows): 12 s at 2 ms and a 49-cycle stop."""
    from hexapod.cli.hil import cycles_text

    assert cycles_text(6049, {"time": 12.0, "normal_end": True}, 0.002) == (
        "12.000 s, 6,000 cycles of 2 ms, then the controlled stop: 49 cycles (0.098 s)")
    assert cycles_text(846, {"time": 1.448, "normal_end": False, "reason": "tracking error"}, 0.002) == (
        "stopped at t = 1.448 s (tracking error) after 724 cycles of 2 ms, then the controlled stop: 122 cycles (0.244 s)")
    assert cycles_text(500, {}, 0.002) == "1.000 s, 500 cycles of 2 ms"
