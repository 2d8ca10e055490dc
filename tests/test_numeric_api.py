"""The numpy face of the model functions: one point or a batch, checked input."""

from __future__ import annotations

import numpy as np
import pytest

from hexapod.models import Model, PoseInputError, load_machine


@pytest.fixture(scope="module")
def model():
    return Model(load_machine(), backend="vm")


def test_batch_equals_single_points(model):
    rng = np.random.default_rng(7)
    Q = np.array([0, 0, 0.4, 0, 0, 0]) + rng.normal(size=(5, 6)) * [0.01, 0.01, 0.01, 0.05, 0.05, 0.05]
    batch = model.num.wrench(Q)
    assert batch["E"].shape == (5, 6, 6) and batch["det_E"].shape == (5,) and batch["e_z"].shape == (5, 6)
    for k in range(5):
        one = model.num.wrench(Q[k])
        assert one["E"].shape == (6, 6) and np.ndim(one["det_E"]) == 0
        np.testing.assert_array_equal(one["E"], batch["E"][k])
        assert one["det_E"] == batch["det_E"][k]


def test_matrix_orientation_is_row_major_like_numpy(model):
    """E[i] is the wrench of leg i+1: its first three entries are a unit vector."""
    E = model.num.wrench(np.array([0.02, -0.01, 0.41, 0.1, 0.0, -0.05]))["E"]
    np.testing.assert_allclose(np.linalg.norm(E[:, :3], axis=1), 1.0, rtol=0, atol=1e-14)
    # the moment of each row is orthogonal to its direction (Pluecker condition)
    np.testing.assert_allclose(np.sum(E[:, :3] * E[:, 3:], axis=1), 0.0, atol=1e-14)


def test_nan_is_rejected_with_index(model):
    Q = np.tile([0, 0, 0.4, 0, 0, 0.0], (4, 1))
    Q[2, 4] = np.nan
    with pytest.raises(PoseInputError, match=r"q\[2, 4\] \(pitch\) = nan: not finite"):
        model.num.analysis(Q)
    with pytest.raises(PoseInputError, match=r"q\[5\] \(yaw\) = inf"):
        model.num.analysis(np.array([0, 0, 0.4, 0, 0, np.inf]))


@pytest.mark.parametrize("shape", [(5,), (3, 5), (2, 3, 6), (6, 1)])
def test_wrong_shapes_are_rejected(model, shape):
    with pytest.raises(PoseInputError, match=r"q: expected shape \(6,\) or \(N, 6\)"):
        model.num.analysis(np.zeros(shape))


def test_mismatched_batches_and_wrong_arity(model):
    with pytest.raises(PoseInputError, match="batch of 3"):
        model.num.kinetic_energy_pose(np.zeros((2, 6)) + [0, 0, 0.4, 0, 0, 0], np.zeros((3, 6)))
    with pytest.raises(PoseInputError, match="expected 2 inputs"):
        model.num.kinetic_energy_pose(np.zeros(6))


def test_empty_batch(model):
    out = model.num.analysis(np.zeros((0, 6)))
    assert out["theta"].shape == (0, 6) and out["det_E"].shape == (0,)


def test_unknown_function_name(model):
    with pytest.raises(AttributeError, match="no model function 'jacobian'"):
        model.sym.jacobian


@pytest.mark.parametrize("backend", ["vm", "compiled"])
def test_unbatched_inputs_are_shared_by_the_batch(backend):
    model = Model(load_machine(), backend=backend)
    rng = np.random.default_rng(8)
    Q = np.array([0, 0, 0.4, 0, 0, 0]) + rng.normal(size=(4, 6)) * 0.01
    dq = rng.normal(size=6) * 0.1
    T = model.num.kinetic_energy_pose(Q, dq)["T"]
    assert T.shape == (4,)
    for k in range(4):
        assert T[k] == model.num.kinetic_energy_pose(Q[k], dq)["T"]
