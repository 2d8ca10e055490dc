"""Lagrangian dynamics (Eqs. 11-13) with gravity and slider masses.

Reference values: kinetic energy computed directly from finite differences of a pose
trajectory (1/2 m |v_c|^2 + 1/2 w^T J w + 1/2 m_s sum dtheta^2), potential energy and the static
balance of forces and moments in numpy, actuator rates by finite differences of the numpy IK,
power balance Q . dtheta = d(T + V)/dt, and energy conservation of a numpy RK4 integration.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from tests import reference_numpy as rn
from tests.conftest import REF, reference_box_poses

from hexapod.models import Model, machine_from_dict

SCALE_DQ = np.r_[0.1, 0.1, 0.1, 0.5, 0.5, 0.5]  # m/s, rad/s
SCALE_DDQ = np.r_[1.0, 1.0, 1.0, 5.0, 5.0, 5.0]  # m/s^2, rad/s^2


def _theta_np(q):
    return rn.ik(q, REF.a, REF.b, REF.l)[0]


def _actuator_rates(q, dq, ddq, h=1e-4):
    """dtheta, ddtheta on q(t) = q + t dq + t^2/2 ddq at t = 0 (central differences of numpy IK).

    Equivalent to dtheta = J_theta dq and ddtheta = J_theta ddq + (dJ_theta/dt) dq.
    """
    qp = q + h * dq + 0.5 * h * h * ddq
    qm = q - h * dq + 0.5 * h * h * ddq
    tp, t0, tm = _theta_np(qp), _theta_np(q), _theta_np(qm)
    return (tp - tm) / (2 * h), (tp - 2 * t0 + tm) / (h * h)


def _T_np(q, dq, com=REF.com, m_s=REF.m_s):
    return rn.kinetic_energy_fd(q, dq, REF.a, REF.b, REF.l, com, REF.m, REF.J, m_s)


def _V_np(q, com=REF.com, gravity=rn.GRAVITY):
    return rn.potential_energy(q, REF.a, REF.b, REF.l, com, REF.m, REF.m_s, gravity)


def _Qg_np(q, com=REF.com):
    return rn.static_actuator_forces(q, REF.a, REF.b, REF.l, com, REF.m, REF.m_s)


@pytest.fixture(scope="module")
def states():
    rng = np.random.default_rng(1234)
    qs = reference_box_poses(rng, 10)
    dqs = rng.normal(size=(10, 6)) * SCALE_DQ
    ddqs = rng.normal(size=(10, 6)) * SCALE_DDQ
    return qs, dqs, ddqs


# -- the two forms of Lagrange's equations -------------------------------------------------------
def test_pose_and_actuator_forms_agree(model_vm, states):
    qs, dqs, ddqs = states
    Q_pose = model_vm.num.inverse_dynamics_pose(qs, dqs, ddqs)["Q"]
    rates = [_actuator_rates(q, dq, ddq) for q, dq, ddq in zip(qs, dqs, ddqs)]
    dth = np.array([r[0] for r in rates])
    ddth = np.array([r[1] for r in rates])
    Q_act = model_vm.num.inverse_dynamics_actuator(qs, dth, ddth)["Q"]
    assert Q_pose.shape == (10, 6)
    np.testing.assert_allclose(Q_act, Q_pose, rtol=1e-5, atol=1e-4)  # N; FD error of ddtheta ~1e-7


def test_power_balance(model_vm, states):
    """Q . dtheta = d(T + V)/dt along q(t) = q + t dq + t^2/2 ddq (T, V from numpy)."""
    qs, dqs, ddqs = states
    Q = model_vm.num.inverse_dynamics_pose(qs, dqs, ddqs)["Q"]
    h = 1e-4
    for q, dq, ddq, Qi in zip(qs, dqs, ddqs, Q):
        dth, _ = _actuator_rates(q, dq, ddq)

        def energy(t):
            qt = q + t * dq + 0.5 * t * t * ddq
            return _T_np(qt, dq + t * ddq) + _V_np(qt)

        dE = (energy(h) - energy(-h)) / (2 * h)
        assert Qi @ dth == pytest.approx(dE, rel=1e-5, abs=1e-6)


def test_forward_dynamics_inverts_inverse_dynamics(model_vm, states):
    qs, dqs, ddqs = states
    Q = model_vm.num.inverse_dynamics_pose(qs, dqs, ddqs)["Q"]
    ddq = model_vm.num.forward_dynamics(qs, dqs, Q)["ddq"]
    np.testing.assert_allclose(ddq, ddqs, rtol=1e-8, atol=1e-8)


def test_pose_residual_is_the_lagrange_form(model_vm, states):
    """The body-acceleration form the NMPC uses is the Hessian form of Lagrange's equations."""
    qs, dqs, ddqs = states
    Q = model_vm.num.inverse_dynamics_pose(qs, dqs, ddqs)["Q"]
    r = model_vm.num.pose_residual(qs, dqs, ddqs, Q)["r"]
    np.testing.assert_allclose(r, 0.0, atol=1e-9)  # N (generalized forces of size ~100 N)
    Q_other = Q + np.random.default_rng(5).normal(0.0, 10.0, Q.shape)
    r_other = model_vm.num.pose_residual(qs, dqs, ddqs, Q_other)["r"]
    J = model_vm.num.jacobian_theta(qs)["J_theta"]
    np.testing.assert_allclose(r_other, -np.einsum("nji,nj->ni", J, Q_other - Q), atol=1e-9)


# -- kinetic and potential energy -------------------------------------------------------------------
def test_kinetic_energy_both_forms_vs_direct(model_vm, states):
    qs, dqs, _ = states
    T_pose = model_vm.num.kinetic_energy_pose(qs, dqs)["T"]
    dth = np.array([_actuator_rates(q, dq, np.zeros(6))[0] for q, dq in zip(qs, dqs)])
    T_act = model_vm.num.kinetic_energy_actuator(qs, dth)["T"]  # Eq. 11
    T_np = np.array([_T_np(q, dq) for q, dq in zip(qs, dqs)])
    assert np.all(T_np > 0)
    np.testing.assert_allclose(T_pose, T_np, rtol=1e-8)
    np.testing.assert_allclose(T_act, T_np, rtol=1e-7)


def test_kinetic_energy_offset_centre_of_mass(machine_dict_factory):
    """With the centre of mass away from P, Eq. 11 needs E about the centre of mass."""
    com = np.array([0.01, -0.02, 0.03])
    model = Model(machine_from_dict(machine_dict_factory(com=com)), backend="vm")
    rng = np.random.default_rng(77)
    for q in reference_box_poses(rng, 3):
        dq = rng.normal(size=6) * SCALE_DQ
        dth, _ = _actuator_rates(q, dq, np.zeros(6))
        T_np = _T_np(q, dq, com=com)
        assert float(model.num.kinetic_energy_pose(q, dq)["T"]) == pytest.approx(T_np, rel=1e-8)
        assert float(model.num.kinetic_energy_actuator(q, dth)["T"]) == pytest.approx(T_np, rel=1e-7)
        assert float(model.num.potential_energy(q)["V"]) == pytest.approx(_V_np(q, com=com), rel=1e-12)


def test_potential_energy_vs_numpy(model_vm, states):
    qs, _, _ = states
    V = model_vm.num.potential_energy(qs)["V"]
    np.testing.assert_allclose(V, [_V_np(q) for q in qs], rtol=1e-12)


def test_mass_matrices_symmetric_positive_definite(model_vm, states):
    qs, dqs, _ = states
    M_q = model_vm.num.mass_matrix_pose(qs)["M_q"]
    M_th = model_vm.num.mass_matrix_actuator(qs)["M_theta"]
    for q, dq, Mq, Mt in zip(qs, dqs, M_q, M_th):
        for M in (Mq, Mt):
            np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-12 * np.abs(M).max())
            assert np.linalg.eigvalsh(M).min() > 0
        # quadratic forms are the directly computed kinetic energy
        T = _T_np(q, dq)
        dth, _ = _actuator_rates(q, dq, np.zeros(6))
        assert 0.5 * dq @ Mq @ dq == pytest.approx(T, rel=1e-8)
        assert 0.5 * dth @ Mt @ dth == pytest.approx(T, rel=1e-7)
        # the slider masses alone bound M_theta from below
        assert np.linalg.eigvalsh(Mt - REF.m_s * np.eye(6)).min() > -1e-12


# -- statics -----------------------------------------------------------------------------------------
def test_gravity_compensation_vs_static_balance(model_vm, states):
    qs, _, _ = states
    Q = model_vm.num.gravity_compensation(qs)["Q"]
    np.testing.assert_allclose(Q, [_Qg_np(q) for q in qs], rtol=1e-9, atol=1e-9)


def test_inverse_dynamics_at_rest_is_static_balance(model_vm, states):
    qs, _, _ = states
    zeros = np.zeros_like(qs)
    Q_np = np.array([_Qg_np(q) for q in qs])
    np.testing.assert_allclose(model_vm.num.inverse_dynamics_pose(qs, zeros, zeros)["Q"], Q_np, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(
        model_vm.num.inverse_dynamics_actuator(qs, zeros, zeros)["Q"], Q_np, rtol=1e-9, atol=1e-9
    )
    # home: every actuator carries a sixth of the weight plus its slider (by symmetry)
    Q_home = _Qg_np(REF.home)
    np.testing.assert_allclose(Q_home, Q_home[0], rtol=1e-12)
    assert Q_home.sum() == pytest.approx((REF.m + 6 * REF.m_s) * 9.81, rel=1e-12)


def test_forward_dynamics_at_static_balance_is_zero(model_vm, states):
    qs, _, _ = states
    Q_np = np.array([_Qg_np(q) for q in qs])
    ddq = model_vm.num.forward_dynamics(qs, np.zeros_like(qs), Q_np)["ddq"]
    np.testing.assert_allclose(ddq, 0.0, atol=1e-9)


# -- Jacobians used by the controller's linearisation -------------------------------------------------
def test_forward_dynamics_jacobian_vs_fd(model_vm):
    q, dq, Q = ca.SX.sym("q", 6), ca.SX.sym("dq", 6), ca.SX.sym("Q", 6)
    x = ca.vertcat(q, dq, Q)
    jac = ca.Function("fd_jacobian", [x], [ca.jacobian(model_vm.sym.forward_dynamics(q, dq, Q), x)])
    rng = np.random.default_rng(31)
    q0 = reference_box_poses(rng, 1)[0]
    x0 = np.concatenate([q0, rng.normal(size=6) * SCALE_DQ, _Qg_np(q0) + rng.normal(size=6) * 5.0])
    J = np.asarray(jac(x0))
    J_fd = rn.fd_jacobian(lambda v: model_vm.num.forward_dynamics(v[:6], v[6:12], v[12:])["ddq"], x0, 1e-6)
    np.testing.assert_allclose(J, J_fd, atol=1e-6 * max(1.0, np.abs(J_fd).max()))


def test_gravity_compensation_jacobian_vs_fd(model_vm):
    q = ca.SX.sym("q", 6)
    jac = ca.Function("gc_jacobian", [q], [ca.jacobian(model_vm.sym.gravity_compensation(q), q)])
    q0 = np.array([0.02, -0.03, 0.38, 0.05, -0.04, 0.1])
    J_fd = rn.fd_jacobian(_Qg_np, q0, 1e-6)
    np.testing.assert_allclose(np.asarray(jac(q0)), J_fd, atol=1e-6 * max(1.0, np.abs(J_fd).max()))


# -- simulation ---------------------------------------------------------------------------------------
def _rk4(fd, q0, dq0, Q, dt, steps):
    """Classical RK4 on x = (q, dq), constant actuator forces Q; returns the states."""
    x = np.concatenate([q0, dq0])
    xs = [x]

    def f(x):
        return np.concatenate([x[6:], fd(x[:6], x[6:], Q)["ddq"]])

    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs.append(x)
    return np.array(xs)


def test_simulation_with_gravity_compensation_stays_put(model_vm):
    q0 = np.array([0.02, -0.01, 0.41, 0.03, -0.02, 0.05])
    xs = _rk4(model_vm.num.forward_dynamics, q0, np.zeros(6), _Qg_np(q0), dt=2e-3, steps=100)
    assert np.max(np.abs(xs[:, :6] - q0)) < 1e-9
    np.testing.assert_allclose(xs[:, 6:], 0.0, atol=1e-8)


def test_free_motion_conserves_energy_with_gravity(model_vm):
    rng = np.random.default_rng(2024)
    q0 = REF.home + np.r_[rng.uniform(-0.01, 0.01, 3), rng.uniform(-0.02, 0.02, 3)]
    dq0 = rng.normal(size=6) * SCALE_DQ
    xs = _rk4(model_vm.num.forward_dynamics, q0, dq0, np.zeros(6), dt=1e-3, steps=100)
    T = np.array([_T_np(x[:6], x[6:]) for x in xs])
    V = np.array([_V_np(x[:6]) for x in xs])
    assert V[0] - V[-1] > 0.5  # J: it really fell
    np.testing.assert_allclose(T + V, T[0] + V[0], atol=1e-9 * (T.max() + abs(V).max()))


def test_free_motion_conserves_energy_without_gravity(machine_dict_factory):
    model = Model(machine_from_dict(machine_dict_factory(gravity=[0.0, 0.0, 0.0])), backend="vm")
    rng = np.random.default_rng(99)
    q0 = REF.home + np.r_[rng.uniform(-0.01, 0.01, 3), rng.uniform(-0.02, 0.02, 3)]
    dq0 = rng.normal(size=6) * SCALE_DQ
    xs = _rk4(model.num.forward_dynamics, q0, dq0, np.zeros(6), dt=1e-3, steps=200)
    T = np.array([_T_np(x[:6], x[6:]) for x in xs])
    zero_g = np.zeros(3)
    V = np.array([_V_np(x[:6], gravity=zero_g) for x in xs])
    np.testing.assert_allclose(V, 0.0, atol=1e-15)
    np.testing.assert_allclose(model.num.potential_energy(xs[:, :6])["V"], 0.0, atol=1e-15)
    assert np.max(np.abs(xs[-1, :6] - q0)) > 5e-3  # it really moved
    np.testing.assert_allclose(T, T[0], rtol=1e-7)
