"""The machine TOML: the reference file matches docs/conventions.md §6; bad files are rejected
with the key, the value and what was expected."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from hexapod.models import Design, InputError, load_machine, machine_from_dict, reference_machine_path


def reference_dict() -> dict:
    return tomllib.loads(reference_machine_path().read_text())


def test_reference_machine_is_design_section_3():
    m = load_machine()
    d = m.design
    assert (d.R_b, d.R_p, d.l) == (0.30, 0.15, 0.35)
    assert math.isclose(d.psi_b, math.radians(90)) and math.isclose(d.psi_p, math.radians(20))
    assert (m.limits.stroke_min, m.limits.stroke_max) == (0.0, 0.30)
    assert (m.mass.m, m.mass.J, m.mass.m_s) == (5.0, (0.04, 0.04, 0.07), 0.8)
    lim = m.limits
    assert (lim.velocity, lim.acceleration, lim.jerk, lim.force) == (0.5, 10.0, 500.0, 400.0)
    assert lim.eps_star == 0.004 and math.isclose(lim.alpha_kp, math.radians(45))
    np.testing.assert_array_equal(m.home, [0, 0, 0.40, 0, 0, 0])
    assert m.drive_cycle == 0.002  # the CSP interpolation period of models/machines/reference.toml
    # H1..H4 of Section 3
    assert d.H == pytest.approx((0.35, math.radians(20), math.radians(90), 0.5))


def test_joint_layout_fig2():
    """Joint k at 120 deg * (k // 2) -/+ psi/2 on the circle (docs/conventions.md §3)."""
    g = load_machine().geometry
    for k in range(6):
        expected = math.radians(120 * (k // 2) + (-10 if k % 2 == 0 else 10))
        assert math.isclose(math.atan2(g.a[k, 1], g.a[k, 0]) % (2 * math.pi), expected % (2 * math.pi), abs_tol=1e-12)
        assert math.isclose(math.hypot(*g.a[k, :2]), 0.15)
        expected_b = math.radians(120 * (k // 2) + (-45 if k % 2 == 0 else 45))
        assert math.isclose(math.atan2(g.b[k, 1], g.b[k, 0]) % (2 * math.pi), expected_b % (2 * math.pi), abs_tol=1e-12)


def test_values_with_units_are_converted():
    data = reference_dict()
    data["geometry"]["l"] = "350 mm"
    data["geometry"]["psi_p"] = "0.3490658503988659 rad"
    data["stroke"]["max"] = "30 cm"
    m = machine_from_dict(data)
    assert m.design.l == pytest.approx(0.35)
    assert m.design.psi_p == pytest.approx(math.radians(20))
    assert m.limits.stroke_max == pytest.approx(0.30)


def _set(data: dict, dotted: str, value) -> dict:
    section, key = dotted.split(".")
    if value is _DELETE:
        del data[section][key]
    else:
        data[section][key] = value
    return data


_DELETE = object()


@pytest.mark.parametrize(
    "key, value, words",
    [
        ("geometry.l", 0.0, ["geometry.l", "0.0", "> 0"]),
        ("geometry.l", -0.35, ["geometry.l", "-0.35", "> 0"]),
        ("geometry.R_p", 0, ["geometry.R_p", "> 0"]),
        ("geometry.R_b", -1.0, ["geometry.R_b", "> 0"]),
        ("geometry.psi_p", 130, ["geometry.psi_p", "130", "120 deg"]),
        ("geometry.l", "20 kg", ["geometry.l", "20 kg", "length unit"]),
        ("geometry.psi_b", "90 mm", ["geometry.psi_b", "angle unit"]),
        ("geometry.l", "long", ["geometry.l", "long", "number"]),
        ("geometry.l", True, ["geometry.l", "True"]),
        ("stroke.min", 0.30, ["stroke.min", "stroke.max", "min < max"]),
        ("stroke.max", -0.1, ["stroke.max", "min < max"]),
        ("dynamics.m", 0, ["dynamics.m", "> 0 kg"]),
        ("dynamics.J", [0.04, 0.04], ["dynamics.J", "3 numbers"]),
        ("dynamics.J", [0.01, 0.01, 0.07], ["dynamics.J[2]", "sum of the other two"]),
        ("limits.alpha_kp", 95, ["limits.alpha_kp", "95", "90 deg"]),
        ("limits.eps_star", -0.001, ["limits.eps_star", ">= 0"]),
        ("limits.velocity", 0, ["limits.velocity", "> 0"]),
        ("limits.e_z_min", 1.5, ["limits.e_z_min", "1.5"]),
        ("home.pose", [0, 0, 0.4, 0, 0], ["home.pose", "6 numbers"]),
        ("home.pose", [0.5, 0, 0.4, 0, 0, 0], ["home.pose", "leg 1", "cannot reach"]),
        ("home.pose", [0, 0, 1.5, 0, 0, 0], ["home.pose", "leg 1", "outside the stroke"]),
        ("geometry.l", _DELETE, ["geometry.l: missing"]),
        ("geometry.colour", "red", ["geometry.colour = 'red': unknown key; expected one of R_b"]),
    ],
)
def test_bad_machine_files_are_rejected_with_key_and_value(key, value, words):
    data = _set(reference_dict(), key, value)
    with pytest.raises(InputError) as info:
        machine_from_dict(data)
    msg = str(info.value)
    for w in words:
        assert w in msg, (w, msg)


def test_unknown_section_and_missing_section():
    data = reference_dict()
    data["control"] = {"horizon": 10}
    with pytest.raises(InputError, match=r"^control = \{'horizon': 10\}: unknown key; expected one of name, geometry"):
        machine_from_dict(data)
    data = reference_dict()
    del data["stroke"]
    with pytest.raises(InputError, match=r"^stroke: missing; expected a table \[stroke\]"):
        machine_from_dict(data)


def test_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[geometry\n")
    with pytest.raises(InputError, match=r"bad.toml: not valid TOML"):
        load_machine(bad)
    with pytest.raises(InputError, match="cannot be read"):
        load_machine(tmp_path / "missing.toml")


def test_design_dataclass_validates():
    with pytest.raises(ValueError, match="l = -1"):
        Design(l=-1, psi_p=0.3, psi_b=1.5, R_p=0.15, R_b=0.3)
    d = Design.from_H(0.35, math.radians(20), math.radians(90), 0.5, 0.30)
    assert d.R_p == pytest.approx(0.15) and d.ratio == pytest.approx(0.5)


# -- a sound home pose and the size of eps_star ------------------------------------------------------
@pytest.mark.parametrize("changes, words", [
    # psi_p = psi_b: the joints of a pair lie on lines through the centre, E singular at home
    # (numpy det(E) = 0 there), so sigma would be a sign of round-off
    ({"geometry.psi_p": 90}, ["home.pose", "|det(E)|", "< eps_star = 0.004 m^3", "singular"]),
    # the home pose's pressure angles are 32.31 deg, its e_z 0.8267 (numpy, docs/conventions.md §6)
    ({"limits.alpha_kp": 30}, ["home.pose", "leg 1 pressure angle alpha = 32.315 deg > alpha_kp = 30.000 deg"]),
    ({"limits.e_z_min": 0.9}, ["home.pose", "leg 1 e_z = 0.8267 < e_z_min = 0.9"]),
    ({"limits.eps_star": 0.013}, ["|det(E)| = 0.01224 m^3 < eps_star = 0.013 m^3"]),
    ({"limits.eps_star_rel": 0.5}, ["limits.eps_star, limits.eps_star_rel: expected exactly one", "eps_star = 0.004"]),
    ({"limits.eps_star": _DELETE}, ["limits.eps_star, limits.eps_star_rel: expected exactly one"]),
])
def test_unsound_home_is_refused_naming_the_quantity(changes, words):
    data = reference_dict()
    for key, value in changes.items():
        data = _set(data, key, value)
    with pytest.raises(InputError) as info:
        machine_from_dict(data)
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def test_eps_star_rel_scales_with_the_machine():
    """det(E) is a length^3: a machine k times larger has k^3 times det(E) at its home pose, so an
    absolute eps_star is a different criterion there, a relative one the same."""
    from tests import reference_numpy as rn
    from tests.conftest import REF

    det_home = rn.det_E(REF.home, REF.a, REF.b, REF.l)
    k = 2.0
    for scale in (1.0, k):
        data = reference_dict()
        for key in ("R_b", "R_p", "l"):
            data["geometry"][key] *= scale
        data["stroke"]["max"] *= scale
        data["home"]["pose"][2] *= scale
        del data["limits"]["eps_star"]
        data["limits"]["eps_star_rel"] = 0.25
        m = machine_from_dict(data)
        assert m.limits.eps_star == pytest.approx(0.25 * det_home * scale**3, rel=1e-12)
