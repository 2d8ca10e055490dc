"""Dynamical decoupling (Eqs. 14-16).

Reference values: the closed form of Eq. 16 for the paper's Eq. 15 mechanism, np.linalg.det
and np.linalg.inv, and a numpy D = M^(1/2) E_c^-1 G with E_c about the centre of mass.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from tests import reference_numpy as rn
from tests.conftest import REF, reference_box_poses

from hexapod.models import decoupling_from_wrenches, machine_from_dict, Model
from hexapod.models import screws


def _random_mass(rng):
    m = rng.uniform(0.5, 20.0)
    J = rng.uniform(0.01, 0.5, 3)
    return m, J


def _sx_rows(M):
    return [[ca.SX(float(M[i, j])) for j in range(M.shape[1])] for i in range(M.shape[0])]


def test_eq15_determinant_closed_form(rng):
    for _ in range(20):
        m, J = _random_mass(rng)
        E15 = rn.eq15_matrix(m, J)
        expected = 8.0 * np.sqrt(J[0] * J[1] * J[2] / m**3)
        assert np.linalg.det(E15) == pytest.approx(expected, rel=1e-12)
        # the model's determinant routine (memoised Laplace expansion on SX)
        d = float(ca.evalf(screws.determinant(_sx_rows(E15))))
        assert d == pytest.approx(expected, rel=1e-12)


def test_determinant_routines_vs_numpy(rng):
    for _ in range(5):
        M = rng.normal(size=(6, 6))
        d = float(ca.evalf(screws.determinant(_sx_rows(M))))
        assert d == pytest.approx(np.linalg.det(M), rel=1e-10)
        det, adj = screws.det_and_adjugate(_sx_rows(M))
        adj_np = np.array([[float(ca.evalf(x)) for x in row] for row in adj])
        assert float(ca.evalf(det)) == pytest.approx(np.linalg.det(M), rel=1e-10)
        np.testing.assert_allclose(adj_np, np.linalg.det(M) * np.linalg.inv(M), rtol=1e-9, atol=1e-12)


def test_eq15_decoupled(rng):
    for _ in range(10):
        m, J = _random_mass(rng)
        E15 = rn.eq15_matrix(m, J)
        D, index = decoupling_from_wrenches(E15, np.eye(6), m, np.diag(J))
        M_sqrt = np.diag(np.sqrt(np.r_[m, m, m, J]))
        np.testing.assert_allclose(D, M_sqrt @ np.linalg.inv(E15), rtol=1e-10, atol=1e-12)
        N = D.T @ D
        off = N - np.diag(np.diag(N))
        assert np.max(np.abs(off)) < 1e-12 * np.max(np.abs(N))
        assert index == pytest.approx(0.0, abs=1e-10)


def test_coupled_mechanism_has_positive_index(rng):
    """A generic wrench matrix is coupled: index > 0, and equals the numpy RMS cosine."""
    m, J = _random_mass(rng)
    E = rn.eq15_matrix(m, J) + 0.3 * rng.normal(size=(6, 6))
    G = np.diag(rng.uniform(0.5, 1.0, 6))
    D, index = decoupling_from_wrenches(E, G, m, np.diag(J))
    D_np = np.diag(np.sqrt(np.r_[m, m, m, J])) @ np.linalg.inv(E) @ G
    np.testing.assert_allclose(D, D_np, rtol=1e-9, atol=1e-12)
    assert 0.0 < index <= 1.0
    assert index == pytest.approx(rn.rms_column_cosine(D_np), rel=1e-9)


def test_reference_machine_decoupling_matrix(model_vm):
    qs = reference_box_poses(np.random.default_rng(5), 25)
    out = model_vm.num.decoupling(qs)
    for q, D, index in zip(qs, out["D"], out["coupling_index"]):
        D_np = rn.decoupling_matrix(q, REF.a, REF.b, REF.l, REF.com, REF.m, REF.J)
        np.testing.assert_allclose(D, D_np, rtol=1e-9, atol=1e-11)
        assert 0.0 <= index <= 1.0
        assert index == pytest.approx(rn.rms_column_cosine(D_np), rel=1e-9)


def test_decoupling_matrix_gives_kinetic_energy(model_vm):
    """T = 1/2 |D dtheta|^2 + 1/2 m_s |dtheta|^2 (Eq. 13), T from finite differences of a motion."""
    rng = np.random.default_rng(9)
    for q in reference_box_poses(rng, 4):
        dq = rng.normal(size=6) * np.r_[0.1, 0.1, 0.1, 0.5, 0.5, 0.5]
        D = model_vm.num.decoupling(q)["D"]
        h = 1e-6
        dtheta = (rn.ik(q + h * dq, REF.a, REF.b, REF.l)[0] - rn.ik(q - h * dq, REF.a, REF.b, REF.l)[0]) / (2 * h)
        T_np = rn.kinetic_energy_fd(q, dq, REF.a, REF.b, REF.l, REF.com, REF.m, REF.J, REF.m_s)
        T_D = 0.5 * np.sum((D @ dtheta) ** 2) + 0.5 * REF.m_s * dtheta @ dtheta
        assert T_D == pytest.approx(T_np, rel=1e-7)


def test_decoupling_with_offset_centre_of_mass(machine_dict_factory):
    """E_c is taken about the centre of mass, not about P, when the two differ."""
    com = [0.01, -0.02, 0.03]
    model = Model(machine_from_dict(machine_dict_factory(com=com)), backend="vm")
    q = np.array([0.01, 0.02, 0.39, 0.05, -0.03, 0.07])
    D = model.num.decoupling(q)["D"]
    D_np = rn.decoupling_matrix(q, REF.a, REF.b, REF.l, np.array(com), REF.m, REF.J)
    np.testing.assert_allclose(D, D_np, rtol=1e-9, atol=1e-11)
    # and it is a different matrix from the one about P
    D_p = rn.decoupling_matrix(q, REF.a, REF.b, REF.l, np.zeros(3), REF.m, REF.J)
    assert np.max(np.abs(D_p - D_np)) > 1e-3
