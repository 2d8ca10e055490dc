"""The sweep kernel against the two baselines kept in benchmarks/ (vectorised numpy and the
paper's literal loop), the z-invariance it relies on, and the Pareto definition."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from benchmarks.numpy_reference import NumpyManipulator
from benchmarks.sweep_baselines import criteria_literal, criteria_vectorised
from hexapod.design import PoseGrid, evaluate_design, pareto_mask
from hexapod.models import Design

STROKE = (0.0, 0.30)
AXES_SMALL = [np.linspace(-0.08, 0.08, 5), np.linspace(-0.08, 0.08, 4), np.linspace(0.30, 0.50, 5),
              np.radians(np.linspace(-15, 15, 3)), np.radians(np.linspace(-15, 15, 3)), np.radians(np.linspace(-15, 15, 3))]
DESIGNS = [
    Design.from_H(0.35, math.radians(20), math.radians(90), 0.5, 0.30),   # the reference machine
    Design.from_H(0.30, math.radians(10), math.radians(60), 0.4, 0.30),
    Design.from_H(0.45, math.radians(40), math.radians(110), 0.7, 0.30),
    Design.from_H(0.40, math.radians(30), math.radians(30), 0.6, 0.30),   # psi_p = psi_b: singular slice
    Design.from_H(0.20, math.radians(20), math.radians(90), 0.3, 0.30),   # nothing reachable
]


def _tuple(d: Design):
    return (d.l, d.psi_p, d.psi_b, d.R_p, d.R_b)


def _assert_same(got, want):
    """N_p and N_c identical (ratios of the same integers), D_e within 1e-9 relative."""
    for g, (n_p, n_c, d_e) in zip(got, want, strict=True):
        assert (g.N_p, g.N_c) == (n_p, n_c)
        assert g.D_e == pytest.approx(d_e, rel=1e-9, abs=0)


def test_det_and_alpha_do_not_depend_on_z():
    """Vertical rails: a translation dz leaves det(E) and every alpha_i unchanged (numpy reference)."""
    rng = np.random.default_rng(11)
    m = NumpyManipulator(*_tuple(DESIGNS[0]))
    for _ in range(50):
        q = np.array([*rng.uniform(-0.05, 0.05, 2), rng.uniform(0.3, 0.5), *rng.uniform(-0.2, 0.2, 3)])
        dz = rng.uniform(-0.2, 0.2)
        _, _, det0, a0 = m.one(q)
        _, _, det1, a1 = m.one(q + [0, 0, dz, 0, 0, 0])
        assert det1 == pytest.approx(det0, rel=1e-12, abs=1e-15)
        np.testing.assert_allclose(a1, a0, rtol=0, atol=1e-10)


@pytest.mark.parametrize("alpha_max", [None, math.radians(45)])
@pytest.mark.parametrize("design", DESIGNS, ids=["reference", "small", "large", "psi_equal", "unreachable"])
def test_kernel_equals_vectorised_baseline(design, alpha_max):
    eps = (0.0, 0.002, 0.004, 0.01)
    got = evaluate_design(design, PoseGrid.from_axes(*AXES_SMALL), STROKE, eps, alpha_max)
    want = criteria_vectorised(_tuple(design), AXES_SMALL, STROKE, eps, alpha_max)
    _assert_same(got, want)


def test_kernel_equals_literal_loop_of_the_paper():
    axes = [np.linspace(-0.06, 0.06, 3), np.linspace(-0.06, 0.06, 3), np.linspace(0.30, 0.50, 3),
            np.radians([-10, 0, 10]), np.radians([-10, 10]), np.radians([0, 12])]
    eps = (0.0, 0.006)
    for design in DESIGNS[:3]:
        got = evaluate_design(design, PoseGrid.from_axes(*axes), STROKE, eps, math.radians(50))
        want = criteria_literal(_tuple(design), axes, STROKE, eps, math.radians(50))
        _assert_same(got, want)


def test_no_feasible_pose_gives_zeros():
    got = evaluate_design(DESIGNS[4], PoseGrid.from_axes(*AXES_SMALL), STROKE, (0.0,), None)
    assert (got[0].N_p, got[0].N_c, got[0].D_e) == (0, 0.0, 0.0)


def _pareto_brute(c):
    keep = []
    for i, ci in enumerate(c):
        dominated = any(all(cj[k] >= ci[k] for k in range(3)) and any(cj[k] > ci[k] for k in range(3))
                        for j, cj in enumerate(c) if j != i)
        keep.append(not dominated)
    return np.array(keep)


def test_pareto_definition_by_hand():
    c = np.array([[3, 1.0, 0.1], [3, 1.0, 0.1], [2, 1.0, 0.1], [1, 2.0, 0.05], [0, 0, 0], [1, 2.0, 0.2]])
    # rows 0 and 1 are equal and both kept; 2 is dominated by 0; 3 by 5; 4 by everything
    np.testing.assert_array_equal(pareto_mask(c), [True, True, False, False, False, True])


def test_pareto_against_brute_force_with_ties():
    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 60):
        c = rng.integers(0, 4, size=(n, 3)).astype(float)
        np.testing.assert_array_equal(pareto_mask(c), _pareto_brute(c))


def test_rotations_are_column_major_in_the_grid():
    g = PoseGrid.from_axes([0.0], [0.0], [0.4], [0.1], [0.2], [0.3])
    from benchmarks.numpy_reference import rotation

    np.testing.assert_allclose(g.R[0].reshape(3, 3, order="F"), rotation(0.1, 0.2, 0.3), atol=1e-15)
    assert list(itertools.chain(*g.xy)) == [0.0, 0.0]


def test_many_heights_use_the_array_path_and_agree():
    """More heights than one bit mask holds: the (orientation, position, height) array path."""
    from hexapod.design.kernel import MAX_MASK_HEIGHTS

    axes = [np.linspace(-0.06, 0.06, 3), np.linspace(-0.06, 0.06, 2), np.linspace(0.30, 0.50, MAX_MASK_HEIGHTS + 8),
            np.radians([-10, 10]), np.radians([0.0]), np.radians([-5, 5])]
    eps = (0.0, 0.006)
    for design in DESIGNS[:2]:
        got = evaluate_design(design, PoseGrid.from_axes(*axes), STROKE, eps, math.radians(45))
        want = criteria_vectorised(_tuple(design), axes, STROKE, eps, math.radians(45))
        _assert_same(got, want)
