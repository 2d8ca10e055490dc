"""Kinematics, wrench matrix and pressure angles against an independent numpy re-derivation.

Reference values: docs/conventions.md §6 (reference machine figures), the numpy module
``reference_numpy`` (Eqs. 1-5, 18-20 re-derived), central finite differences for Jacobians,
and closed-form properties (moment-origin invariance and length^3 scaling of det E).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from tests import reference_numpy as rn
from tests.conftest import REF, reference_box_poses
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from hexapod.models import (
    Design,
    ForwardKinematicsError,
    Geometry,
    Model,
    PoseInputError,
)

DEG = np.pi / 180.0


# -- geometry data and the home pose ---------------------------------------------------------------
def test_reference_geometry_matches_design_numbers(machine):
    """Joint layout of Fig. 2a rebuilt from R_b, R_p, psi_b, psi_p of docs/conventions.md §6."""
    np.testing.assert_allclose(machine.geometry.a, REF.a, atol=1e-15)
    np.testing.assert_allclose(machine.geometry.b, REF.b, atol=1e-15)
    np.testing.assert_allclose(machine.geometry.l, REF.l, atol=1e-15)
    np.testing.assert_allclose(machine.home, REF.home, atol=1e-15)
    # joint 0 at -psi/2, joint 1 at +psi/2 (leg 1 and 2 of the paper)
    np.testing.assert_allclose(np.arctan2(REF.b[0, 1], REF.b[0, 0]), -45 * DEG)
    np.testing.assert_allclose(np.arctan2(REF.a[1, 1], REF.a[1, 0]), 10 * DEG)


def test_home_pose_reference_figures(model_vm, machine):
    """docs/conventions.md §6: theta_i ~ 0.1106 m, det(E) ~ 0.01224 m^3, alpha_i ~ 32.3 deg."""
    out = model_vm.num.analysis(machine.home)
    np.testing.assert_allclose(out["theta"], 0.1106, atol=5e-5)
    assert out["det_E"] == pytest.approx(0.01224, abs=5e-6)
    np.testing.assert_allclose(out["alpha"] / DEG, 32.3, atol=0.05)
    assert np.all(out["reach_margin"] > 0)
    assert model_vm.sigma == 1.0


def test_rotation_convention_fixed_axes(model_vm):
    """R = Rz(yaw) Ry(pitch) Rx(roll): checked through the joint positions A_i = p + R a_i."""
    q = np.array([0.01, -0.02, 0.4, 0.3, -0.2, 0.5])
    A = model_vm.num.platform_points(q)["A"]
    R = rn.rot_z(0.5) @ rn.rot_y(-0.2) @ rn.rot_x(0.3)
    np.testing.assert_allclose(A, q[:3] + REF.a @ R.T, atol=1e-14)


# -- 200 random poses of the reference box -------------------------------------------------------
@pytest.fixture(scope="module")
def box_poses():
    return reference_box_poses(np.random.default_rng(7), 200)


def test_batch_against_numpy(model_vm, box_poses):
    out = model_vm.num.analysis(box_poses)
    wr = model_vm.num.wrench(box_poses)
    A = model_vm.num.platform_points(box_poses)["A"]
    assert out["theta"].shape == (200, 6) and out["det_E"].shape == (200,) and wr["E"].shape == (200, 6, 6)
    for n, q in enumerate(box_poses):
        theta, margin = rn.ik(q, REF.a, REF.b, REF.l)
        E = rn.wrench_matrix(q, REF.a, REF.b, REF.l)
        np.testing.assert_allclose(A[n], rn.platform_points(q, REF.a), atol=1e-14)
        np.testing.assert_allclose(out["theta"][n], theta, atol=1e-13)
        np.testing.assert_allclose(out["reach_margin"][n], margin, atol=1e-13)
        np.testing.assert_allclose(wr["E"][n], E, atol=1e-13)
        assert out["det_E"][n] == pytest.approx(np.linalg.det(E), rel=1e-10, abs=1e-15)
        assert wr["det_E"][n] == pytest.approx(np.linalg.det(E), rel=1e-10, abs=1e-15)
        np.testing.assert_allclose(out["e_z"][n], E[:, 2], atol=1e-14)
        np.testing.assert_allclose(wr["e_z"][n], E[:, 2], atol=1e-14)
        np.testing.assert_allclose(out["alpha"][n], rn.pressure_angles(q, REF.a, REF.b, REF.l), atol=1e-9)


def test_reference_box_inside_every_limit(model_vm, box_poses):
    """docs/conventions.md §6: the +-50 mm / 0.36-0.44 m / +-8 deg box is inside stroke, alpha_KP, eps*."""
    out = model_vm.num.analysis(box_poses)
    assert np.all((out["theta"] >= 0.0) & (out["theta"] <= 0.30))
    assert np.all(out["alpha"] <= REF.alpha_kp)
    assert np.all(out["det_E"] >= REF.eps_star)


def test_single_point_and_batch_shapes(model_vm, box_poses):
    q = box_poses[3]
    one = model_vm.num.analysis(q)
    assert one["theta"].shape == (6,) and np.ndim(one["det_E"]) == 0
    np.testing.assert_allclose(one["theta"], rn.ik(q, REF.a, REF.b, REF.l)[0], atol=1e-13)
    assert float(one["det_E"]) == pytest.approx(rn.det_E(q, REF.a, REF.b, REF.l), rel=1e-10)
    # odd batch size: not a multiple of the VM chunk
    out = model_vm.num.ik(box_poses[:7])
    np.testing.assert_allclose(out["theta"][6], rn.ik(box_poses[6], REF.a, REF.b, REF.l)[0], atol=1e-13)


def test_pressure_excess_smooth_form(model_vm, box_poses):
    """alpha_excess = |V_Ai|^2 cos^2(alpha_KP) - 1 with V_Ai from column i of E^-1 (DESIGN 2)."""
    qs = box_poses[:20]
    out = model_vm.num.pressure(qs)
    for n, q in enumerate(qs):
        A = rn.platform_points(q, REF.a)
        Einv = np.linalg.inv(rn.wrench_matrix(q, REF.a, REF.b, REF.l))
        V = Einv[:3].T + np.cross(Einv[3:].T, A)
        expected = np.sum(V**2, axis=1) * np.cos(REF.alpha_kp) ** 2 - 1
        np.testing.assert_allclose(out["alpha_excess"][n], expected, rtol=1e-9, atol=1e-12)
        # sign agrees with alpha <= alpha_KP
        assert np.all((expected <= 0) == (out["alpha"][n] <= REF.alpha_kp))


# -- forward kinematics ----------------------------------------------------------------------------
@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(
    x=st.floats(-0.05, 0.05),
    y=st.floats(-0.05, 0.05),
    z=st.floats(0.36, 0.44),
    roll=st.floats(-8 * DEG, 8 * DEG),
    pitch=st.floats(-8 * DEG, 8 * DEG),
    yaw=st.floats(-8 * DEG, 8 * DEG),
)
def test_fk_ik_round_trip(model_vm, x, y, z, roll, pitch, yaw):
    q = np.array([x, y, z, roll, pitch, yaw])
    theta, _ = rn.ik(q, REF.a, REF.b, REF.l)
    res = model_vm.forward_kinematics(theta)
    np.testing.assert_allclose(res.q, q, atol=1e-9)
    np.testing.assert_allclose(rn.ik(res.q, REF.a, REF.b, REF.l)[0], theta, atol=1e-11)
    assert res.residual <= 1e-9


def test_fk_unreachable_raises(model_vm):
    """Sliders 0 and 3 1.2 m apart vertically: |C0 C3| <= l + |A0 A3| + l <= 1.0 m, impossible."""
    theta = np.array([0.11, 0.11, 0.11, 1.31, 1.31, 1.31])
    with pytest.raises(ForwardKinematicsError, match="theta"):
        model_vm.forward_kinematics(theta)


def test_fk_bad_input_raises(model_vm):
    with pytest.raises(PoseInputError):
        model_vm.forward_kinematics(np.array([0.1, 0.1, np.nan, 0.1, 0.1, 0.1]))
    with pytest.raises(PoseInputError):
        model_vm.forward_kinematics(np.full(5, 0.1))


# -- Jacobians against central finite differences --------------------------------------------------
@pytest.fixture(scope="module")
def jac_poses():
    return reference_box_poses(np.random.default_rng(11), 4)


def test_jacobian_theta_vs_fd(model_vm, jac_poses):
    for q in jac_poses:
        J = model_vm.num.jacobian_theta(q)["J_theta"]
        J_fd = rn.fd_jacobian(lambda x: rn.ik(x, REF.a, REF.b, REF.l)[0], q)
        np.testing.assert_allclose(J, J_fd, atol=1e-8)


def _sym_jacobian(f: ca.Function) -> ca.Function:
    """casadi.jacobian of every output of a one-input model function, stacked."""
    q = ca.SX.sym("q", 6)
    outs = f(q)
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    stacked = ca.vertcat(*[ca.vec(o) for o in outs])
    return ca.Function("jac_stacked", [q], [ca.jacobian(stacked, q)])


def _np_analysis(q):
    theta, margin = rn.ik(q, REF.a, REF.b, REF.l)
    E = rn.wrench_matrix(q, REF.a, REF.b, REF.l)
    alpha = rn.pressure_angles(q, REF.a, REF.b, REF.l)
    return np.concatenate([theta, margin, [np.linalg.det(E)], alpha, E[:, 2]])


def _np_wrench(q):
    E = rn.wrench_matrix(q, REF.a, REF.b, REF.l)
    return np.concatenate([E.ravel(order="F"), [np.linalg.det(E)], E[:, 2]])


def _np_pressure(q):
    A = rn.platform_points(q, REF.a)
    Einv = np.linalg.inv(rn.wrench_matrix(q, REF.a, REF.b, REF.l))
    V = Einv[:3].T + np.cross(Einv[3:].T, A)
    excess = np.sum(V**2, axis=1) * np.cos(REF.alpha_kp) ** 2 - 1
    return np.concatenate([rn.pressure_angles(q, REF.a, REF.b, REF.l), excess])


@pytest.mark.parametrize(
    "name, np_fun",
    [("analysis", _np_analysis), ("wrench", _np_wrench), ("pressure", _np_pressure), ("ik", None)],
)
def test_symbolic_jacobians_vs_fd(model_vm, jac_poses, name, np_fun):
    if np_fun is None:
        np_fun = lambda x: np.concatenate(rn.ik(x, REF.a, REF.b, REF.l))  # noqa: E731
    jac = _sym_jacobian(getattr(model_vm.sym, name))
    for q in jac_poses:
        J = np.asarray(jac(q))
        J_fd = rn.fd_jacobian(np_fun, q, h=1e-6)
        scale = max(1.0, np.abs(J_fd).max())
        np.testing.assert_allclose(J, J_fd, atol=2e-7 * scale)


# -- constraints becoming active on a pure roll ------------------------------------------------------
def _roll(deg):
    return np.array([0.0, 0.0, 0.40, deg * DEG, 0.0, 0.0])


def test_pure_roll_crossings(model_vm):
    """docs/conventions.md §6: alpha_max reaches 45 deg near 32 deg of roll, det(E) = eps* near 55 deg."""

    def model_alpha(deg):
        return float(np.max(model_vm.num.analysis(_roll(deg))["alpha"]))

    def model_det(deg):
        return float(model_vm.num.wrench(_roll(deg))["det_E"])

    r_alpha = brentq(lambda d: model_alpha(d) - 45 * DEG, 20, 40, xtol=1e-10)
    r_det = brentq(lambda d: model_det(d) - REF.eps_star, 40, 65, xtol=1e-10)
    assert abs(r_alpha - 32) < 1.0
    assert abs(r_det - 55) < 1.0
    np_alpha = brentq(
        lambda d: np.max(rn.pressure_angles(_roll(d), REF.a, REF.b, REF.l)) - 45 * DEG, 20, 40, xtol=1e-10
    )
    np_det = brentq(lambda d: rn.det_E(_roll(d), REF.a, REF.b, REF.l) - REF.eps_star, 40, 65, xtol=1e-10)
    assert r_alpha == pytest.approx(np_alpha, abs=1e-6)
    assert r_det == pytest.approx(np_det, abs=1e-6)
    # between home and the crossing the constraints are satisfied, beyond they are not
    assert model_alpha(r_alpha - 1) < 45 * DEG < model_alpha(r_alpha + 1)
    assert model_det(r_det - 1) > REF.eps_star > model_det(r_det + 1)


# -- pressure angle -> 90 deg as det(E) -> 0 ---------------------------------------------------------
def test_pressure_angle_tends_to_90_deg_near_singularity(machine):
    """psi_p = psi_b + delta at the centred, unrotated pose: det(E) -> 0 and alpha_i -> 90 deg."""
    q = np.array([0.0, 0.0, 0.40, 0.0, 0.0, 0.0])
    psi_b = 90 * DEG
    dets, alphas = [], []
    for delta_deg in (10.0, 3.0, 1.0, 0.3, 0.1):
        design = Design(l=0.35, psi_p=psi_b + delta_deg * DEG, psi_b=psi_b, R_p=0.15, R_b=0.30)
        model = Model(machine.with_geometry(design.geometry()), backend="vm")
        out = model.num.analysis(q)
        a = rn.joint_layout(0.15, psi_b + delta_deg * DEG)
        np.testing.assert_allclose(out["alpha"], rn.pressure_angles(q, a, REF.b, REF.l), atol=1e-6)
        dets.append(abs(float(out["det_E"])))
        alphas.append(float(np.max(out["alpha"])))
    assert all(d1 > d2 for d1, d2 in zip(dets, dets[1:]))
    assert all(a1 < a2 for a1, a2 in zip(alphas, alphas[1:]))
    assert dets[-1] < 1e-9
    assert 90 * DEG - alphas[-1] < 0.2 * DEG
    # at delta = 0 the matrix is singular: alpha is exactly 90 deg and finite (adjugate form)
    design = Design(l=0.35, psi_p=psi_b, psi_b=psi_b, R_p=0.15, R_b=0.30)
    out = Model(machine.with_geometry(design.geometry()), backend="vm").num.analysis(q)
    assert abs(float(out["det_E"])) < 1e-15
    np.testing.assert_allclose(out["alpha"], 90 * DEG, atol=1e-9)


def test_pressure_angle_at_paper_singularity(paper_model):
    """Paper, Section 6: the pressure angle of the linearly dependent sub-chain is pi/2."""
    out = paper_model.num.analysis(np.zeros(6))
    assert np.all(np.isfinite(out["alpha"]))
    np.testing.assert_allclose(out["alpha"], np.pi / 2, atol=1e-6)


# -- invariances of det(E) -----------------------------------------------------------------------
def test_det_independent_of_moment_origin(model_vm, rng):
    qs = reference_box_poses(rng, 10)
    E_all = model_vm.num.wrench(qs)["E"]
    for E in E_all:
        d0 = np.linalg.det(E)
        for _ in range(3):
            o = rng.uniform(-2.0, 2.0, 3)
            E2 = rn.shift_origin(E, o)
            assert np.max(np.abs(E2[:, 3:] - E[:, 3:])) > 1e-2  # the moments did change
            assert np.linalg.det(E2) == pytest.approx(d0, rel=1e-9)


def test_det_scales_with_length_cubed(machine, model_vm, rng):
    qs = reference_box_poses(rng, 5)
    d1 = model_vm.num.wrench(qs)["det_E"]
    g = machine.geometry
    for k in (0.5, 2.0, 3.7):
        scaled = Geometry(a=k * g.a, b=k * g.b, l=k * g.l)
        model = Model(machine.with_geometry(scaled), backend="vm")
        qk = qs.copy()
        qk[:, :3] *= k
        dk = model.num.wrench(qk)["det_E"]
        np.testing.assert_allclose(dk, k**3 * d1, rtol=1e-10)
        expected = [rn.det_E(q, REF.a * k, REF.b * k, REF.l * k) for q in qk]
        np.testing.assert_allclose(dk, expected, rtol=1e-10)
