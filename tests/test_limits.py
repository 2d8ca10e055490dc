"""The one limit table (models/limits.py) and the one rotation (models/kinematics.py).

References: the limits re-stated in plain numpy on the IK, wrench matrix and pressure angles of
``reference_numpy``; rotation angles against closed forms (a rotation by a known angle about a
known axis).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from tests import reference_numpy as rn

from hexapod.models.kinematics import angle_between, rotation_matrix_np
from hexapod.models.limits import QUANTITIES, first_broken, pose_violations
from hexapod.models.report import analyze_poses


# -- rotations -----------------------------------------------------------------------------------
def test_rotation_rows_same_bits_alone_and_in_a_batch(rng):
    angles = np.vstack([np.zeros((2, 3)), rng.uniform(-4, 4, (500, 3)), rng.normal(0, 1e-9, (20, 3))])
    batch = rotation_matrix_np(angles)
    assert batch.shape == (len(angles), 3, 3)
    assert np.array_equal(batch.view(np.int64), np.array([rotation_matrix_np(a) for a in angles]).view(np.int64))
    np.testing.assert_allclose(batch, [rn.rotation(a) for a in angles], rtol=0, atol=1e-15)


def _axis_angle(u: np.ndarray, t: float) -> np.ndarray:
    """Rodrigues: rotation by t about the unit axis u."""
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * K @ K


def _angles_of(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return np.array([math.atan2(R[2, 1], R[2, 2]), math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0])),
                     math.atan2(R[1, 0], R[0, 0])])


ANGLES = [*np.geomspace(1e-9, 1.0, 10), 1.5, 2.5, 3.0, math.pi - 1e-3, math.pi - 1e-6]


@pytest.mark.parametrize("t", ANGLES)
def test_angle_between_a_rotation_by_a_known_angle(rng, t):
    for _ in range(20):
        a, u = rng.uniform(-0.6, 0.6, 3), rng.normal(size=3)
        b = _angles_of(rn.rotation(a) @ _axis_angle(u / np.linalg.norm(u), t))
        if abs(b[1]) > 1.2:  # far from pitch = +-90 deg, where the angles lose digits
            continue
        assert abs(angle_between(a, b) - t) < 1.5e-15
        assert abs(angle_between(b, a) - t) < 1.5e-15


@pytest.mark.parametrize("axis", range(3))
@pytest.mark.parametrize("t", ANGLES)
def test_angle_between_one_fixed_axis(axis, t):
    b = np.zeros(3)
    b[axis] = t
    assert abs(angle_between(np.zeros(3), b) - t) < 1e-15
    # a roll added to any orientation rotates by that angle (R = Rz Ry Rx(roll)): exactly the
    # difference of the two rolls as stored
    a = np.array([0.3, -0.2, 0.5])
    c = a + [t, 0, 0]
    assert abs(angle_between(a, c) - (c[0] - a[0])) < 1e-15


def test_angle_between_batch_is_row_by_row(rng):
    a, b = rng.uniform(-3, 3, (300, 3)), rng.uniform(-3, 3, (300, 3))
    b[:50] = a[:50] + rng.normal(0, 1e-7, (50, 3))
    batch = angle_between(a, b)
    assert batch.shape == (300,)
    assert np.array_equal(batch, [angle_between(x, y) for x, y in zip(a, b)])


# -- limits --------------------------------------------------------------------------------------
def _expected(q, g, lim, sigma):
    """Violations (quantity, leg) of one pose, from the docstring's rules in plain numpy."""
    theta, margin = rn.ik(q, g.a, g.b, g.l)
    out = [("reach", i + 1) for i in range(6) if margin[i] <= 0]
    out += [("stroke", i + 1) for i in range(6)
            if margin[i] > 0 and not lim.stroke_min <= theta[i] <= lim.stroke_max]
    if np.all(margin > 0):
        E = rn.wrench_matrix(q, g.a, g.b, g.l)
        if sigma * np.linalg.det(E) < lim.eps_star:
            out.append(("sigma_det_E", None))
        out += [("alpha", i + 1) for i, a in enumerate(rn.pressure_angles(q, g.a, g.b, g.l)) if a > lim.alpha_kp]
        out += [("e_z", i + 1) for i in range(6) if E[i, 2] < lim.e_z_min]
    return out


@pytest.fixture(scope="module")
def poses():
    rng = np.random.default_rng(13)
    return np.vstack([
        np.column_stack([rng.uniform(-w, w, (200, 2)), rng.uniform(0.15, 0.7, 200), rng.uniform(-3 * w, 3 * w, (200, 3))])
        for w in (0.3, 0.15, 0.08)
    ] + [[0.0, 0.0, 0.4, 0.0, 0.0, 0.0]])  # the reference home: inside every limit


def _tight(limits):
    """Limits that pass at some poses of the reference box: every first violation occurs."""
    return dataclasses.replace(limits, eps_star=0.0115, alpha_kp=math.radians(36), e_z_min=0.81)


def test_analyze_violations_match_a_plain_numpy_restatement(model_vm, poses):
    lim, g = model_vm.machine.limits, model_vm.machine.geometry
    seen = set()
    for q, r in zip(poses, analyze_poses(model_vm, poses)):
        got = [(v["quantity"], v["leg"]) for v in r["violations"]]
        assert got == _expected(q, g, lim, model_vm.sigma), q
        seen |= {v["quantity"] for v in r["violations"]}
    assert seen == set(QUANTITIES)  # every limit is exercised


def test_first_violations_under_other_limits(model_vm, poses):
    lim, g, sigma = _tight(model_vm.machine.limits), model_vm.machine.geometry, model_vm.sigma
    res = model_vm.num.analysis(poses)
    violations = pose_violations(res, lim, sigma)
    for q, v in zip(poses, violations):
        assert [(d["quantity"], d["leg"]) for d in v] == _expected(q, g, lim, sigma), q
    # the workspace code is the first violation's quantity; every code occurs
    code = first_broken(res, lim, sigma)
    np.testing.assert_array_equal(code, [QUANTITIES.index(v[0]["quantity"]) + 1 if v else 0 for v in violations])
    assert set(code.tolist()) == set(range(len(QUANTITIES) + 1))
