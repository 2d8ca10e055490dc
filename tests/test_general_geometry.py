"""General geometry ([geometry.legs]: per-leg rail origin and direction, platform joint, length).

Independent references: each leg's slider position found by a bracketing root finder (SciPy's
brentq) on |A_i - b_i - theta u_i| = l_i in numpy, the wrench matrix built in numpy from those
points (``reference_numpy.wrench_from_points``), finite differences, and the numpy Newton-Euler
derivation for the dynamics.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.optimize import brentq
from tests import reference_numpy as rn
from tests.conftest import REF, reference_box_poses

from hexapod.models import InputError, Model, machine_from_dict

RNG = np.random.default_rng(17)
U = np.array([0.0, 0.0, 1.0]) + RNG.normal(scale=0.12, size=(6, 3))  # rails tilted by up to ~15 deg
U /= np.linalg.norm(U, axis=1)[:, None]
B = np.column_stack([REF.b[:, :2], np.zeros(6)]) + RNG.normal(scale=0.004, size=(6, 3))
A_JOINTS = REF.a + RNG.normal(scale=0.003, size=(6, 3))
L = REF.l + RNG.normal(scale=0.002, size=6)


def _legs_doc(base: dict, **legs) -> dict:
    data = copy.deepcopy(base)
    data["geometry"]["legs"] = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in legs.items()}
    return data


@pytest.fixture(scope="module")
def general(machine_dict_factory):
    data = _legs_doc(machine_dict_factory(name="inclined"), rail_origin=B, rail_direction=U * 2.0,  # normalised by the loader
                     platform_joint=A_JOINTS, l=L)
    return Model(machine_from_dict(data), backend="vm")


def _ik_np(q):
    """theta_i: the root of |A_i - b_i - theta u_i| = l_i with the slider behind A_i along u_i."""
    A = rn.platform_points(q, A_JOINTS)
    theta = np.empty(6)
    for i in range(6):
        w = A[i] - B[i]
        s = w @ U[i]  # the vertex of the quadratic: roots at s -+ sqrt(...)
        theta[i] = brentq(lambda t: np.sum((w - t * U[i]) ** 2) - L[i] ** 2, s - 2 * L[i], s, xtol=1e-15, rtol=1e-15)
    return theta


def _poses(n):
    return reference_box_poses(np.random.default_rng(3), n)


def test_loader_normalises_and_keeps_the_legs(general):
    g = general.machine.geometry
    np.testing.assert_allclose(np.linalg.norm(g.u, axis=1), 1.0, rtol=1e-15)
    np.testing.assert_allclose(g.u, U, rtol=1e-15, atol=1e-16)
    np.testing.assert_allclose(g.b, B, atol=0)
    assert not g.vertical_rails


def test_legs_table_with_the_shorthand_values_builds_the_same_functions(machine_dict_factory, machine):
    data = _legs_doc(machine_dict_factory(name=machine.name), rail_origin=machine.geometry.b, rail_direction=[[0, 0, 1]] * 6,
                     platform_joint=machine.geometry.a, l=machine.geometry.l)
    legs = Model(machine_from_dict(data), backend="vm")
    plain = Model(machine, backend="vm")
    for name in ("analysis", "forward_dynamics", "decoupling", "pose_residual"):
        assert getattr(legs.sym, name).serialize() == getattr(plain.sym, name).serialize()


def test_ik_e_and_transmission_vs_numpy(general):
    for q in _poses(8):
        theta = _ik_np(q)
        out = general.num.analysis(q)
        np.testing.assert_allclose(out["theta"], theta, atol=1e-13)
        A = rn.platform_points(q, A_JOINTS)
        C = B + theta[:, None] * U
        E = rn.wrench_from_points(A, C, L)
        np.testing.assert_allclose(general.num.wrench(q)["E"], E, atol=1e-13)
        assert out["det_E"] == pytest.approx(np.linalg.det(E), rel=1e-10)
        np.testing.assert_allclose(out["e_z"], np.einsum("ij,ij->i", E[:, :3], U), atol=1e-14)  # G = diag(e_i . u_i)
        J_fd = rn.fd_jacobian(_ik_np, q)
        np.testing.assert_allclose(general.num.jacobian_theta(q)["J_theta"], J_fd, atol=1e-7)


def test_e_xi_equals_g_dtheta(general):
    """E xi = G dtheta on inclined rails: the screw relation with G = diag(e_i . u_i)."""
    q = _poses(1)[0]
    dq = np.array([0.05, -0.02, 0.03, 0.2, -0.1, 0.3])
    dtheta = (_ik_np(q + 1e-6 * dq) - _ik_np(q - 1e-6 * dq)) / 2e-6
    h = 1e-6
    omega = rn.vee(rn.rotation(q[3:] + h * dq[3:]) @ rn.rotation(q[3:] - h * dq[3:]).T) / (2 * h)
    xi = np.concatenate([dq[:3] - np.cross(omega, q[:3]), omega])  # velocity of the body point at O
    out = general.num.wrench(q)
    np.testing.assert_allclose(out["E"] @ xi, out["e_z"] * dtheta, atol=1e-8)


def test_fk_and_assembly_modes_on_inclined_rails(general):
    for q in _poses(5):
        res = general.forward_kinematics(_ik_np(q))
        np.testing.assert_allclose(res.q, q, atol=1e-9)
        assert res.nominal
    modes = general.assembly_modes(_ik_np(_poses(1)[0]), starts=256)
    assert modes[0].nominal and all(np.allclose(_ik_np(m.q), _ik_np(_poses(1)[0]), atol=1e-10) for m in modes)


def test_dynamics_on_inclined_rails_vs_newton_euler(general):
    rng = np.random.default_rng(5)
    for q in _poses(3):
        dq = rng.normal(size=6) * np.r_[0.1, 0.1, 0.1, 0.5, 0.5, 0.5]
        ddq = rng.normal(size=6) * np.r_[1.0, 1.0, 1.0, 5.0, 5.0, 5.0]
        Q = rn.newton_euler_forces(q, dq, ddq, A_JOINTS, B, L, REF.com, REF.m, REF.J, REF.m_s, u=U, leg_ik=_ik_np)
        np.testing.assert_allclose(general.num.inverse_dynamics_pose(q, dq, ddq)["Q"], Q, rtol=1e-7, atol=1e-7)
        _, dth, ddth = rn._path_derivatives(_ik_np, q, dq, ddq)
        np.testing.assert_allclose(general.num.inverse_dynamics_actuator(q, dth, ddth)["Q"], Q, rtol=1e-7, atol=1e-7)
        zero = np.zeros(6)
        Qg = rn.newton_euler_forces(q, zero, zero, A_JOINTS, B, L, REF.com, REF.m, REF.J, REF.m_s, u=U, leg_ik=_ik_np)
        np.testing.assert_allclose(general.num.gravity_compensation(q)["Q"], Qg, rtol=1e-7, atol=1e-7)


def test_height_shortcut_holds_only_on_vertical_rails(model_vm, general):
    """On vertical rails det(E) and alpha do not change when the platform moves along z (every
    slider moves with it); on inclined rails they do, so a sweep may use the shortcut only when
    ``Geometry.vertical_rails``."""
    q = _poses(1)[0]
    dz = np.array([0, 0, 0.03, 0, 0, 0])
    a, b = model_vm.num.analysis(q), model_vm.num.analysis(q + dz)
    assert b["det_E"] == pytest.approx(a["det_E"], rel=1e-12)
    np.testing.assert_allclose(b["alpha"], a["alpha"], atol=1e-12)
    a, b = general.num.analysis(q), general.num.analysis(q + dz)
    assert abs(b["det_E"] - a["det_E"]) > 1e-4 * abs(a["det_E"])
    assert model_vm.machine.geometry.vertical_rails and not general.machine.geometry.vertical_rails


def test_compiled_path_on_general_geometry(general):
    compiled = Model(general.machine, backend="compiled")
    Q = _poses(64)
    a, b = compiled.num.analysis(Q), general.num.analysis(Q)
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("legs, match", [
    ({"rail_direction": [[0, 0, 1]] * 5 + [[0, 0, 0]]}, r"geometry.legs.rail_direction\[5\] = \[0, 0, 0\]: rail of leg 6 has no direction"),
    ({"rail_origin": [[0, 0, 0]] * 5}, r"geometry.legs.rail_origin = .*expected 6 rows"),
    ({"platform_joint": [[0, 0]] * 6}, r"geometry.legs.platform_joint\[0\]"),
    ({"l": [0.35] * 5 + [0.0]}, r"geometry.legs.l\[5\] = 0.0: expected > 0 m"),
    ({"lengths": [0.35] * 6}, r"geometry.legs.lengths = .*unknown key"),
])
def test_loader_refuses_bad_legs(machine_dict_factory, legs, match):
    with pytest.raises(InputError, match=match):
        machine_from_dict(_legs_doc(machine_dict_factory(), **legs))
