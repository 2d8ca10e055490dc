"""Identification of the per-leg geometry (``hexapod calibrate``).

The "true" machine is the reference machine perturbed by about 1 mm and 0.5 deg per leg; its
slider readings for sampled poses come from a bracketing root finder (SciPy's brentq) on each
leg's closure in numpy, not from the model; noise is added to readings and poses. The
identification must recover the perturbation within a few of its own standard deviations, and
report the parameters that poses of one orientation cannot separate.
"""

from __future__ import annotations

import csv
import json
import tomllib

import numpy as np
from scipy.optimize import brentq
from tests import reference_numpy as rn

from hexapod.cli.main import main
from hexapod.models import Geometry, load_machine, machine_from_dict
from hexapod.models.calibration import identify, tangent_basis

DEG = np.pi / 180


def _true_geometry(g0: Geometry, seed: int = 4) -> Geometry:
    rng = np.random.default_rng(seed)
    u = g0.u + rng.normal(scale=0.5 * DEG, size=(6, 3))
    return Geometry(a=g0.a + rng.normal(scale=1e-3, size=(6, 3)), b=g0.b + rng.normal(scale=1e-3, size=(6, 3)),
                    l=g0.l + rng.normal(scale=1e-3, size=6), u=u / np.linalg.norm(u, axis=1)[:, None])


def _readings(q, g: Geometry) -> np.ndarray:
    A = rn.platform_points(q, g.a)
    theta = np.empty(6)
    for i in range(6):
        w = A[i] - g.b[i]
        s = w @ g.u[i]
        theta[i] = brentq(lambda t: np.sum((w - t * g.u[i]) ** 2) - g.l[i] ** 2, s - 2 * g.l[i], s, xtol=1e-15, rtol=1e-15)
    return theta


def _measurements(g: Geometry, n: int, seed: int = 8, tilt: float = 12 * DEG):
    rng = np.random.default_rng(seed)
    lo = np.array([-0.05, -0.05, 0.36, -tilt, -tilt, -tilt])
    hi = np.array([0.05, 0.05, 0.44, tilt, tilt, tilt])
    poses = lo + (hi - lo) * rng.random((n, 6))
    theta = np.array([_readings(q, g) for q in poses])
    noisy_poses = poses + rng.normal(size=poses.shape) * np.r_[5e-6, 5e-6, 5e-6, 1e-5, 1e-5, 1e-5]
    return theta + rng.normal(scale=2e-6, size=theta.shape), noisy_poses


def test_identification_recovers_the_perturbation():
    g0 = load_machine().geometry
    true = _true_geometry(g0)
    theta, poses = _measurements(true, 60)
    res = identify(g0, theta, poses)
    assert res.rank.tolist() == [9] * 6 and res.unidentified == []
    expected = np.zeros((6, 9))
    expected[:, 0:3] = true.b - g0.b
    for i in range(6):
        t = tangent_basis(g0.u[i])
        expected[i, 3:5] = [np.arctan2(true.u[i] @ t[k], true.u[i] @ g0.u[i]) for k in (0, 1)]
    expected[:, 5:8] = true.a - g0.a
    expected[:, 8] = true.l - g0.l
    z = (res.change - expected) / res.std
    assert np.max(np.abs(z)) < 5.0, np.max(np.abs(z))
    assert np.max(np.abs(expected)) > 20 * np.max(res.std)  # the perturbation is well resolved
    assert res.rms_before > 1e-3 and res.rms_after < 1e-5


def test_one_orientation_leaves_joint_and_rail_origin_unseparated():
    """With the same orientation in every pose, A_i - C_i = p + R a_i - b_i - theta u_i fixes
    only R a_i - b_i: three directions per leg are reported as not identified."""
    g0 = load_machine().geometry
    true = _true_geometry(g0)
    theta, poses = _measurements(true, 30, tilt=0.0)
    res = identify(g0, theta, poses)
    assert res.rank.tolist() == [6] * 6
    assert len(res.unidentified) == 18
    for u in res.unidentified:
        assert set(u["combination"]) <= {"rail_origin_x", "rail_origin_y", "rail_origin_z",
                                         "platform_joint_x", "platform_joint_y", "platform_joint_z"}


def test_cli_calibrate(tmp_path, capsys):
    machine = load_machine()
    true = _true_geometry(machine.geometry, seed=5)
    theta, poses = _measurements(true, 40, seed=9)
    path = tmp_path / "tracker.csv"
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([*(f"theta{i}" for i in range(1, 7)), "x", "y", "z", "roll", "pitch", "yaw"])
        for t, q in zip(theta, poses):
            w.writerow([*map(repr, t.tolist()), *map(repr, q[:3].tolist()), *map(repr, np.degrees(q[3:]).tolist())])
    out = tmp_path / "cal"
    assert main(["calibrate", str(path), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "rank of each leg's identification Jacobian (9 parameters): [9, 9, 9, 9, 9, 9]" in text
    calibrated = machine_from_dict(tomllib.loads((out / "machine.toml").read_text()))
    np.testing.assert_allclose(calibrated.geometry.b, true.b, atol=3e-4)
    np.testing.assert_allclose(calibrated.geometry.l, true.l, atol=3e-4)
    summary = json.loads((out / "calibration.json").read_text())
    assert summary["rank"] == [9] * 6 and summary["rms_after"] < 1e-5 < 1e-3 < summary["rms_before"]
    header = (out / "residuals.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "row" and len(header) == 13 and (out / "residuals.png").stat().st_size > 0
    # too few rows, a bad cell: exit 2, nothing written
    short = tmp_path / "short.csv"
    short.write_text("\n".join(path.read_text().splitlines()[:5]) + "\n")
    assert main(["calibrate", str(short), "--out", str(tmp_path / "none")]) == 2
    assert "expected at least 9" in capsys.readouterr().err and not (tmp_path / "none").exists()
    bad = tmp_path / "bad.csv"
    lines = path.read_text().splitlines()
    bad.write_text("\n".join([lines[0], lines[1].replace(lines[1].split(",")[7], "abc", 1), *lines[2:]]) + "\n")
    assert main(["calibrate", str(bad), "--out", str(tmp_path / "none")]) == 2
    assert "row 2, column y: 'abc' is not a number" in capsys.readouterr().err
