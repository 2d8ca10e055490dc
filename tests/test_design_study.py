"""Study files: grid definitions, and bad files rejected (exit 2, key and value named) before any work."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hexapod.cli.main import main
from hexapod.design import load_study, study_from_dict
from hexapod.models.exceptions import InputError

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def small() -> dict:
    return tomllib.loads((EXAMPLES / "sweep_small.toml").read_text())


def test_grids_are_inclusive_linspace():
    s = load_study(EXAMPLES / "sweep_small.toml")
    np.testing.assert_array_equal(s.design["l"].values, np.linspace(0.30, 0.45, 4))
    np.testing.assert_allclose(s.design["psi_p"].values, np.radians([10, 20, 30, 40]))
    np.testing.assert_allclose(s.poses["yaw"].values, np.radians([-15, -7.5, 0, 7.5, 15]))
    assert s.n_designs == 256 and s.n_poses == 9 * 9 * 5 * 125
    assert s.eps == (0.0, 0.004) and s.alpha_max is None
    # design index order: l slowest, ratio fastest
    assert s.design_values(0) == pytest.approx((0.30, math.radians(10), math.radians(60), 0.4))
    assert s.design_values(1) == pytest.approx((0.30, math.radians(10), math.radians(60), 0.5))
    assert s.design_of(255).R_p == pytest.approx(0.7 * 0.30)


def test_count_one_and_scalar_eps_and_alpha():
    d = small()
    d["design"]["l"] = [0.35, 0.35, 1]
    d["criteria"] = {"eps": 0.002, "alpha_max": 45}
    s = study_from_dict(d)
    assert list(s.design["l"].values) == [0.35]
    assert s.eps == (0.002,) and s.alpha_max == pytest.approx(math.radians(45))


def test_examples_are_valid():
    for f in EXAMPLES.glob("sweep_*.toml"):
        assert load_study(f).n_designs > 0


@pytest.mark.parametrize(
    "section, key, value, words",
    [
        ("design", "l", [0.30, 0.45, 0], ["design.l[2] (count) = 0", ">= 1"]),
        ("design", "l", [0.45, 0.30, 4], ["design.l", "min 0.45 > max 0.3"]),
        ("design", "l", [0.30, 0.45, 1], ["design.l", "count = 1 needs min = max"]),
        ("design", "l", [-0.1, 0.45, 4], ["design.l", "-0.1", "> 0"]),
        ("design", "l", [0.0, 0.45, 4], ["design.l", "0.0", "> 0"]),
        ("design", "ratio", [0.0, 0.7, 4], ["design.ratio", "0.0", "> 0"]),
        ("design", "psi_b", ["a", 110, 4], ["design.psi_b[0] (min)", "'a'", "number"]),
        ("design", "psi_p", [10, 40, 2.5], ["design.psi_p[2] (count) = 2.5", "whole number"]),
        ("design", "psi_p", [10, 40], ["design.psi_p", "[min, max, count]"]),
        ("design", "H5", [1, 2, 3], ["design.H5 = [1, 2, 3]: unknown key; expected one of l, psi_p, psi_b, ratio"]),
        ("poses", "z", [0.5, 0.3, 5], ["poses.z", "min 0.5 > max 0.3"]),
        ("criteria", "eps", [0.0, -0.004], ["criteria.eps[1]", "-0.004", ">= 0"]),
        ("criteria", "eps", "small", ["criteria.eps", "'small'", "number"]),
        ("criteria", "alpha_max", 95, ["criteria.alpha_max", "95", "90 deg"]),
        ("criteria", "weights", 1, ["criteria.weights = 1: unknown key; expected one of eps, alpha_max"]),
    ],
)
def test_bad_study_files(tmp_path, capsys, section, key, value, words):
    d = small()
    d[section][key] = value
    with pytest.raises(InputError) as info:
        study_from_dict(d)
    for w in words:
        assert w in str(info.value), (w, str(info.value))
    # through the command line: exit 2, one line, no output folder created
    path = tmp_path / "study.toml"
    path.write_text(_toml(d))
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and all(w in err for w in words)
    assert not out.exists()


def test_unknown_top_level_key_and_missing_table():
    d = small()
    d["optimizer"] = "ga"
    with pytest.raises(InputError, match=r"^optimizer = 'ga': unknown key; expected one of machine, design, poses, criteria"):
        study_from_dict(d)
    d = small()
    del d["poses"]
    with pytest.raises(InputError, match=r"^poses: missing; expected a table \[poses\]"):
        study_from_dict(d)


def _toml(d: dict) -> str:
    def val(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = [f"machine = {val(d['machine'])}"] if "machine" in d else []
    for section in ("design", "poses", "criteria"):
        lines.append(f"[{section}]")
        lines += [f"{k} = {val(v)}" for k, v in d.get(section, {}).items()]
    return "\n".join(lines) + "\n"
