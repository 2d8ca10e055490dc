"""Forward kinematics with its assembly mode, and the assembly modes of one theta.

Independent references: the numpy re-derivation of the inverse kinematics and det(E)
(``reference_numpy``), and a random multi-start of SciPy's least-squares solver on that
numpy IK (a different solver, residual and start set from the model's damped Newton).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.optimize import least_squares
from tests import reference_numpy as rn
from tests.conftest import REF

from hexapod.cli.main import main
from hexapod.models import ForwardKinematicsError, PoseInputError

DEG = np.pi / 180.0


def _ik(q):
    return rn.ik(q, REF.a, REF.b, REF.l)[0]


def _det(q):
    return rn.det_E(q, REF.a, REF.b, REF.l)


def _inside_every_limit(q) -> bool:
    theta, margin = rn.ik(q, REF.a, REF.b, REF.l)
    if not (np.all(margin > 0) and np.all((theta >= 0.0) & (theta <= 0.30))):
        return False
    E = rn.wrench_matrix(q, REF.a, REF.b, REF.l)
    return bool(_det(q) >= REF.eps_star and np.all(rn.pressure_angles(q, REF.a, REF.b, REF.l) <= REF.alpha_kp)
                and np.all(E[:, 2] >= 0.2))


def _wide_limit_poses(n: int, seed: int = 7) -> np.ndarray:
    """n poses inside every limit of the reference machine, drawn from a box wider than the
    workspace (+-120 mm, 0.28-0.52 m, +-30 deg), so many lie close to the limits."""
    rng = np.random.default_rng(seed)
    lo = np.array([-0.12, -0.12, 0.28] + [-30 * DEG] * 3)
    out = []
    while len(out) < n:
        q = lo + (-2 * lo * np.array([1, 1, 0, 1, 1, 1]) + np.array([0, 0, 0.24, 0, 0, 0])) * rng.random(6)
        if _inside_every_limit(q):
            out.append(q)
    return np.array(out)


def test_fk_recovers_poses_inside_every_limit(model_vm):
    """From home, the pose of every theta of 100 poses inside every limit, near the limits too."""
    for q in _wide_limit_poses(100):
        res = model_vm.forward_kinematics(_ik(q))
        np.testing.assert_allclose(res.q, q, atol=1e-9)
        assert res.residual <= 1e-10
        assert res.nominal and res.sigma_det_E > 0
        assert res.det_E == pytest.approx(_det(q), rel=1e-9)
        assert res.residual == pytest.approx(np.max(np.abs(_ik(res.q) - _ik(q))), abs=1e-15)


def test_fk_near_singularity_returns_the_nominal_mode(model_vm):
    """Pure roll of 80 deg lies beyond det(E) = 0 (numpy det < 0): its theta has one solution with
    det > 0 (the nominal mode, 69.4 deg of roll), which FK returns, flagged nominal; started at the
    80 deg pose itself, Newton lands in the other mode and the continuation from home gives the
    nominal one."""
    q80 = np.array([0.0, 0.0, 0.40, 80 * DEG, 0.0, 0.0])
    assert _det(q80) < 0
    theta = _ik(q80)
    for q0 in (None, q80):
        res = model_vm.forward_kinematics(theta, q0=q0)
        assert res.nominal and _det(res.q) > 0
        np.testing.assert_allclose(_ik(res.q), theta, atol=1e-11)
        assert abs(res.q[3] - 80 * DEG) > 5 * DEG  # not the asked-for pose: that one is another mode


def test_fk_in_another_mode_is_an_error_that_says_so(model_vm):
    """A pose past det(E) = 0 near 85 deg of pitch: Newton from it stays in its mode (numpy det < 0),
    the continuation from home cannot reach it, and the error names the mode and sigma*det(E)."""
    q = np.array([-0.0772, -0.0177, 0.2811, -1.3167, -1.4863, 0.7057])
    assert _det(q) < 0
    with pytest.raises(ForwardKinematicsError, match=r"another assembly mode.*sigma\*det\(E\) = -"):
        model_vm.forward_kinematics(_ik(q), q0=q)


def test_fk_no_solution_and_bad_input(model_vm):
    with pytest.raises(ForwardKinematicsError, match="did not converge"):
        model_vm.forward_kinematics(np.array([0.0, 0.0, 0.0, 0.3, 0.3, 0.3]))
    with pytest.raises(PoseInputError, match="q0"):
        model_vm.forward_kinematics(np.full(6, 0.1), q0=np.full(5, 0.1))


def _multistart(theta, n: int, seed: int) -> list[np.ndarray]:
    """Distinct solutions of numpy IK(q) = theta from n random starts of SciPy's least squares."""
    rng = np.random.default_rng(seed)

    def residual(q):
        r = _ik(q) - theta
        return np.where(np.isfinite(r), r, 1.0)

    found: list[np.ndarray] = []
    for _ in range(n):
        q0 = np.r_[rng.uniform(-0.3, 0.3, 2), rng.uniform(0.0, 0.7), rng.uniform(-np.pi, np.pi),
                   rng.uniform(-np.pi / 2, np.pi / 2), rng.uniform(-np.pi, np.pi)]
        sol = least_squares(residual, q0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
        if np.max(np.abs(sol.fun)) < 1e-10 and not any(_same(sol.x, f) for f in found):
            found.append(sol.x)
    return found


def _same(q1, q2, tol: float = 1e-6) -> bool:
    R1, R2 = rn.rotation(q1[3:]), rn.rotation(q2[3:])
    return bool(np.max(np.abs(q1[:3] - q2[:3])) < tol and np.max(np.abs(R1 - R2)) < tol)


@pytest.mark.parametrize("pose", [REF.home, np.array([0.03, -0.02, 0.42, 6 * DEG, -4 * DEG, 9 * DEG])])
def test_assembly_modes_against_random_multistart(model_vm, pose):
    theta = _ik(pose)
    modes = model_vm.assembly_modes(theta)
    independent = _multistart(theta, 60, seed=3)
    assert len(independent) >= 3  # the sample finds several modes: the comparison is not empty
    for q in independent:
        assert any(_same(q, m.q) for m in modes), f"multi-start solution {q} missing from assembly_modes"
    for m in modes:
        np.testing.assert_allclose(_ik(m.q), theta, atol=1e-10)
        assert m.det_E == pytest.approx(_det(m.q), rel=1e-8)
        assert m.nominal == (_det(m.q) > 0)  # sigma = +1 on the reference machine
    assert modes[0].nominal and _same(modes[0].q, pose)
    assert sum(m.nominal for m in modes) == 1
    assert modes[0].violations == [] and all(v for m in modes[1:] for v in [m.violations])
    again = model_vm.assembly_modes(theta)  # deterministic
    assert [m.q.tolist() for m in again] == [m.q.tolist() for m in modes]


def test_cli_fk(capsys):
    theta = _ik(np.array([0.01, 0.02, 0.41, 3 * DEG, -2 * DEG, 5 * DEG]))
    args = ["fk", *map(repr, theta.tolist())]
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    pose = doc["result"]["pose"]
    np.testing.assert_allclose([pose["x"], pose["y"], pose["z"]], [0.01, 0.02, 0.41], atol=1e-9)
    np.testing.assert_allclose([pose["roll_deg"], pose["pitch_deg"], pose["yaw_deg"]], [3, -2, 5], atol=1e-7)
    assert doc["result"]["nominal"] is True
    assert main([*args, "--all", "--json"]) == 0
    modes = json.loads(capsys.readouterr().out)["modes"]
    assert len(modes) >= 3 and modes[0]["nominal"] and not any(m["nominal"] for m in modes[1:])
    assert main([*args, "--all"]) == 0
    assert "all hold" in capsys.readouterr().out.splitlines()[1]
    # outside the stroke, no pose, bad input
    assert main(["fk", "0.1", "0.1", "0.1", "0.1", "0.1", "0.31"]) == 1
    assert "T6 = 0.31 m: outside the stroke [0, 0.3] m" in capsys.readouterr().err
    assert main(["fk", "0", "0", "0", "0.3", "0.3", "0.3"]) == 1
    assert "did not converge" in capsys.readouterr().err
    assert main(["fk", "0", "0", "0", "0.3", "0.3", "0.3", "--all"]) == 1
    assert "no pose found" in capsys.readouterr().err
    assert main(["fk", "0", "0", "x", "0.3", "0.3", "0.3"]) == 2
    assert "T3 = 'x'" in capsys.readouterr().err


def test_fk_batch_matches_numpy_ik(model_vm):
    poses = _wide_limit_poses(40, seed=11)
    thetas = np.array([_ik(q) for q in poses])
    thetas[-1] = [0.0, 0.0, 0.0, 0.3, 0.3, 0.3]  # no pose: reported, not raised
    out = model_vm.forward_kinematics_batch(thetas)
    assert out.ok[:-1].all() and not out.converged[-1] and not out.ok[-1]
    np.testing.assert_allclose(out.q[:-1], poses[:-1], atol=1e-9)
    np.testing.assert_allclose(out.det_E[:-1], [_det(q) for q in poses[:-1]], rtol=1e-9)
    with pytest.raises(PoseInputError, match="theta"):
        model_vm.forward_kinematics_batch(thetas[:, :5])
