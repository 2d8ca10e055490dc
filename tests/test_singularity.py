"""Twists inside singularity (Eqs. 6-10) and the paper's Section 4 worked example.

Reference values: the matrix E printed in Section 4, the partial derivatives of docs/conventions.md
§4 (locked sliders: the paper's numbers; sliders following IK), and central finite
differences of det(E) under the displacement of Eq. 6, computed in plain numpy.
"""

from __future__ import annotations

import numpy as np
import pytest
from tests import reference_numpy as rn
from tests.conftest import PAPER_R, PAPER_S, REF, paper_geometry, reference_box_poses

from hexapod.models import Design, Model

DEG = np.pi / 180.0

# Section 4 of the paper, as printed (3 decimals)
PAPER_E = np.array(
    [
        [0.158, 0, 0.988, 0, 1.618, 0],
        [0.148, -0.148, 0.978, 1.572, 1.083, -0.074],
        [-0.148, -0.148, 0.978, 1.572, -1.083, 0.074],
        [-0.158, 0, 0.988, 0, -1.618, 0],
        [-0.148, 0.148, 0.978, -1.572, -1.083, -0.074],
        [0.148, 0.148, 0.978, -1.572, 1.083, 0.074],
    ]
)
# docs/conventions.md §4, order (dr_x, dr_y, dr_z, dphi_x, dphi_y, dphi_z)
GRAD_LOCKED = np.array([0.0, 0.0024, 0.0, -0.0204, 0.0, 0.0])
GRAD_IK = np.array([0.0, 0.0013, 0.0, -0.0088, 0.0, 0.0])

Q0 = np.zeros(6)


def test_paper_example_reproduces_points(paper_model):
    """At q = 0 the joints are the printed r_i and the sliders the printed s_i."""
    A = paper_model.num.platform_points(Q0)["A"]
    np.testing.assert_allclose(A, PAPER_R, atol=1e-15)
    np.testing.assert_allclose(paper_model.num.ik(Q0)["theta"], PAPER_S[:, 2], atol=1e-12)


def test_paper_example_wrench_matrix(paper_model):
    out = paper_model.num.wrench(Q0)
    # printed to 3 decimals: within half a unit of the last digit
    np.testing.assert_allclose(out["E"], PAPER_E, atol=0.0005 + 1e-12)
    assert abs(float(out["det_E"])) < 1e-12
    # and the same matrix from the numpy re-derivation with the printed points
    E_np = rn.wrench_from_points(PAPER_R, PAPER_S, np.linalg.norm(PAPER_R - PAPER_S, axis=1))
    np.testing.assert_allclose(out["E"], E_np, atol=1e-14)
    assert abs(np.linalg.det(E_np)) < 1e-12


@pytest.mark.parametrize("leg_model, expected", [("locked", GRAD_LOCKED), ("ik", GRAD_IK)])
def test_paper_example_gradient(paper_model, leg_model, expected):
    grad = getattr(paper_model.num, f"det_gradient_{leg_model}")(Q0)["grad"]
    np.testing.assert_allclose(grad, expected, atol=1e-4)
    # finite differences of det(E) under A_i -> A_i + dr + dphi x A_i (numpy)
    l = np.linalg.norm(PAPER_R - PAPER_S, axis=1)
    b = paper_geometry().b
    fd = rn.det_gradient_fd(PAPER_R, b, l, leg_model, C_nominal=PAPER_S)
    np.testing.assert_allclose(grad, fd, atol=1e-9)


def test_leg_models_differ(paper_model):
    """The two leg models are not the same quantity (locked is the paper's, IK the physical one)."""
    g_locked = paper_model.num.det_gradient_locked(Q0)["grad"]
    g_ik = paper_model.num.det_gradient_ik(Q0)["grad"]
    assert np.linalg.norm(g_locked - g_ik) > 1e-3


@pytest.mark.parametrize("leg_model", ["locked", "ik"])
def test_singular_twists(paper_model, leg_model):
    grad, twists = paper_model.singular_twists(Q0, leg_model)
    assert twists.shape == (5, 6)
    assert np.linalg.matrix_rank(twists, tol=1e-10) == 5
    np.testing.assert_allclose(twists @ grad, 0.0, atol=1e-14)
    # with the gradient they span R^6
    assert np.linalg.matrix_rank(np.vstack([twists, grad]), tol=1e-10) == 6
    # moving along a twist keeps det(E) = 0 to first order; along the gradient it does not
    l = np.linalg.norm(PAPER_R - PAPER_S, axis=1)
    b = paper_geometry().b
    t = 1e-4
    g_unit = grad / np.linalg.norm(grad)
    along_grad = rn.displaced_det(PAPER_R, b, l, t * g_unit, leg_model, PAPER_S)
    assert along_grad == pytest.approx(t * np.linalg.norm(grad), rel=1e-2)
    for tw in twists:
        inside = rn.displaced_det(PAPER_R, b, l, t * tw / np.linalg.norm(tw), leg_model, PAPER_S)
        assert abs(inside) < 1e-3 * abs(along_grad)


def test_paper_twists_span_printed_ones(paper_model):
    """What the paper's Section 4 example reproduces, exactly (locked model, as the paper computes):

    - $1..$4, unit dr_x, dr_z, dphi_y, dphi_z, lie in the null space of the gradient;
    - the gradient is (0, g_ry, 0, g_phix, 0, 0) with g_ry = 0.0024, g_phix = -0.0204 as printed;
    - $5 = (0, 4.433, 0, 1, 0, 0) is the null direction in the (dr_y, dphi_x) plane with its
      translation taken at the platform centre P = (0, 0, 4), not at O: dr_P = dr_O + dphi x P
      takes the direction (0, -g_phix/g_ry, 0, 1) about O (8.49) to (0, -g_phix/g_ry - 4, 0, 1)
      about P (4.49). The printed 4.433 is within what the printed partials allow (0.0204 and
      0.0024 to their last digit give 4.33 .. 4.68) but not closer: the model's 4.489 is 1.3 %
      above it. About O the printed $5 is not a null twist (8.49, not 4.433).
    The gradient here is the numpy finite-difference one (independent of the model's).
    """
    l = np.linalg.norm(PAPER_R - PAPER_S, axis=1)
    g = rn.det_gradient_fd(PAPER_R, paper_geometry().b, l, "locked", C_nominal=PAPER_S)
    grad, twists = paper_model.singular_twists(Q0, "locked")
    np.testing.assert_allclose(grad, g, atol=1e-9)
    P = twists.T @ twists  # projector on the null space of the gradient
    for k in (0, 2, 4, 5):  # dr_x, dr_z, dphi_y, dphi_z
        e = np.zeros(6)
        e[k] = 1.0
        np.testing.assert_allclose(P @ e, e, atol=1e-9)
    assert g[1] == pytest.approx(0.0024, abs=5e-5) and g[3] == pytest.approx(-0.0204, abs=5e-5)
    centre = PAPER_R.mean(axis=0)
    np.testing.assert_allclose(centre, [0.0, 0.0, 4.0], atol=1e-15)
    ratio_O = -g[3] / g[1]
    ratio_P = ratio_O - centre[2]  # (dphi_x e_x) x P = (0, -4 dphi_x, 0)
    lo, hi = 0.02035 / 0.00245 - 4.0, 0.02045 / 0.00235 - 4.0  # from the printed partials' last digits
    assert lo < 4.433 < hi and lo < ratio_P < hi
    assert ratio_P == pytest.approx(4.489, abs=1e-3)
    assert abs(ratio_P - 4.433) / 4.433 == pytest.approx(0.0127, abs=5e-4)
    # the printed $5 moved to O is (0, 4.433 + 4, 0, 1, 0, 0): nearly null; as printed about O it is not
    printed_at_O = np.array([0.0, 4.433 + 4.0, 0.0, 1.0, 0.0, 0.0])
    printed_raw = np.array([0.0, 4.433, 0.0, 1.0, 0.0, 0.0])
    cos = lambda v: abs(v @ g) / np.linalg.norm(v) / np.linalg.norm(g)  # noqa: E731
    assert cos(printed_at_O) < 0.002 and cos(printed_raw) > 0.1  # 0.0008 vs 0.104 (6 deg off the null space)


@pytest.mark.parametrize("leg_model", ["locked", "ik"])
def test_gradient_vs_fd_at_regular_poses(model_vm, leg_model):
    """Away from the singularity too: gradient of the reference machine at random poses."""
    qs = reference_box_poses(np.random.default_rng(3), 6)
    grads = getattr(model_vm.num, f"det_gradient_{leg_model}")(qs)["grad"]
    for q, g in zip(qs, grads):
        A = rn.platform_points(q, REF.a)
        theta, _ = rn.ik_from_points(A, REF.b, REF.l)
        fd = rn.det_gradient_fd(A, REF.b, REF.l, leg_model, C_nominal=rn.slider_points(theta, REF.b))
        np.testing.assert_allclose(g, fd, atol=1e-10)


def test_ik_gradient_matches_pose_derivative(model_vm):
    """Sliders following IK: displacing the platform rigidly is what det(E(q)) sees.

    A pure translation dr is exactly the Eq. 6 displacement, so d det / d r_k equals
    d det(E(q)) / d q_k for k = x, y, z (central differences of the numpy det(E(q))).
    """
    q = np.array([0.02, -0.01, 0.41, 3 * DEG, -2 * DEG, 4 * DEG])
    g = model_vm.num.det_gradient_ik(q)["grad"]
    h = 1e-6
    for k in range(3):
        d = np.zeros(6)
        d[k] = h
        fd = (rn.det_E(q + d, REF.a, REF.b, REF.l) - rn.det_E(q - d, REF.a, REF.b, REF.l)) / (2 * h)
        assert g[k] == pytest.approx(fd, abs=1e-10)


# -- the psi_p = psi_b design ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def equal_psi_model(machine):
    design = Design(l=0.35, psi_p=20 * DEG, psi_b=20 * DEG, R_p=0.15, R_b=0.30)
    return Model(machine.with_geometry(design.geometry()), backend="vm")


def test_equal_psi_design_singular_at_centred_unrotated_poses(equal_psi_model):
    """docs/conventions.md §4: every leg in a vertical plane through z, e°_zi = 0, det(E) = 0."""
    zs = np.linspace(0.30, 0.45, 7)
    qs = np.column_stack([np.zeros(7), np.zeros(7), zs, np.zeros((7, 3))])
    out = equal_psi_model.num.wrench(qs)
    np.testing.assert_allclose(out["E"][:, :, 5], 0.0, atol=1e-15)
    np.testing.assert_allclose(out["det_E"], 0.0, atol=1e-15)
    a = rn.joint_layout(0.15, 20 * DEG)
    b = rn.joint_layout(0.30, 20 * DEG)
    for q in qs:
        E = rn.wrench_matrix(q, a, b, REF.l)
        np.testing.assert_allclose(E[:, 5], 0.0, atol=1e-15)
        assert abs(np.linalg.det(E)) < 1e-15
    # the reference machine (psi_p != psi_b) is not singular there
    ref_det = [rn.det_E(q, REF.a, REF.b, REF.l) for q in qs]
    assert min(ref_det) > 1e-3


def test_equal_psi_design_uncontrolled_yaw(equal_psi_model):
    """A rotation about z is a twist of the null space: E (0, 0, 0, 0, 0, 1) = 0."""
    E = equal_psi_model.num.wrench(np.array([0.0, 0.0, 0.4, 0.0, 0.0, 0.0]))["E"]
    np.testing.assert_allclose(E @ np.array([0, 0, 0, 0, 0, 1.0]), 0.0, atol=1e-15)
