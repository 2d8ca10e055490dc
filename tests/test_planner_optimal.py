"""Tests of hexapod.planner.optimal: the singularity-aware minimum-time trajectory.

Everything the planner returns is checked against something it does not compute itself:

- the limits on every 1 kHz sample with ``model.num.analysis`` (the model's own evaluator, not
  the OCP's constraint functions), and the pressure angles and det(E) of the critical samples
  recomputed in plain numpy from the columns of ``np.linalg.inv(E)`` (``reference_numpy``);
- the actuator velocity, acceleration and jerk by finite differences of the plain-numpy IK
  along the samples (a k-th difference quotient is a weighted mean of the k-th derivative, so it
  cannot exceed the true maximum: the tolerance only covers round-off);
- q against dq, ddq, dddq by central differences, with the truncation bound of a piecewise
  cubic;
- that the shipped case is a real test: both waypoints satisfy every limit, the straight line
  between them breaks alpha_i <= alpha_KP (checked with the model and in plain numpy).
"""

from __future__ import annotations

import numpy as np
import pytest

from hexapod.planner.optimal import OptimalResult, optimal_trajectory
from tests import reference_numpy as rn

# The shipped case (x y z in m, roll pitch yaw in degrees): two tilted poses, each comfortably
# inside every limit (alpha <= 41.8 deg), whose linear interpolation passes alpha_KP = 45 deg on
# about 60 % of the way (46.8 deg in the middle). The same OCP without the alpha constraint
# returns a path up to about 52 deg; the planner's path stays below 44.5 deg (the tightened bound).
CASE_DEG = np.array(
    [
        [0.010, 0.000, 0.420, 5.0, -35.0, 0.0],
        [0.060, 0.010, 0.390, 25.0, 10.0, 35.0],
    ]
)
SAMPLE_RATE = 1000.0


def si(rows_deg: np.ndarray) -> np.ndarray:
    rows = np.array(rows_deg, dtype=float)
    rows[:, 3:] = np.radians(rows[:, 3:])
    return rows


WAYPOINTS = si(CASE_DEG)


@pytest.fixture(scope="module")
def limits(machine):
    return machine.limits


@pytest.fixture(scope="module")
def case(model_vm) -> OptimalResult:
    return optimal_trajectory(model_vm, WAYPOINTS, SAMPLE_RATE)


@pytest.fixture(scope="module")
def case_analysis(model_vm, case):
    return model_vm.num.analysis(case.q)


def numpy_alpha_and_det(q: np.ndarray, ref) -> tuple[np.ndarray, float]:
    """Pressure angles (Eq. 20) from the columns of inv(E) and det(E), plain numpy."""
    A = rn.platform_points(q, ref.a)
    E = rn.wrench_matrix(q, ref.a, ref.b, ref.l)
    Einv = np.linalg.inv(E)
    alpha = np.empty(6)
    for i in range(6):
        V = Einv[:3, i] + np.cross(Einv[3:, i], A[i])  # velocity of A_i on twist i (Eq. 19)
        e = E[i, :3]
        alpha[i] = np.arccos(min(1.0, abs(V @ e) / np.linalg.norm(V)))
    return alpha, float(np.linalg.det(E))


def check_every_limit(model, res, limits) -> None:
    assert np.all(res["reach_margin"] > 0)
    assert np.all(res["theta"] >= limits.stroke_min)
    assert np.all(res["theta"] <= limits.stroke_max)
    assert np.all(model.sigma * res["det_E"] >= limits.eps_star)
    assert np.all(res["alpha"] <= limits.alpha_kp)
    assert np.all(res["e_z"] >= limits.e_z_min)


# -- the case is a real test ---------------------------------------------------------------------------
def test_waypoints_satisfy_every_limit(model_vm, limits):
    check_every_limit(model_vm, model_vm.num.analysis(WAYPOINTS), limits)


def test_straight_line_between_the_waypoints_breaks_alpha(model_vm, limits, ref):
    s = np.linspace(0.0, 1.0, 1001)[:, None]
    line = WAYPOINTS[0] + s * (WAYPOINTS[1] - WAYPOINTS[0])
    res = model_vm.num.analysis(line)
    broken = np.any(res["alpha"] > limits.alpha_kp, axis=1) | (model_vm.sigma * res["det_E"] < limits.eps_star)
    assert broken.any(), "the straight line is feasible: the case no longer tests the planner"
    # the same, independently: the middle of the line in plain numpy
    alpha, _ = numpy_alpha_and_det(line[500], ref)
    assert alpha.max() > limits.alpha_kp + np.radians(1.0)


# -- the optimal trajectory ---------------------------------------------------------------------------
def test_solver_succeeds(case):
    assert case.success, case.message
    assert "Solve_Succeeded" in case.message or "Solved_To_Acceptable_Level" in case.message
    assert case.iterations > 0
    assert len(case.durations) == 1 and 0.05 < case.durations[0] < 60.0


def test_sample_times_and_shapes(case):
    n = case.t.size
    assert case.q.shape == case.dq.shape == case.ddq.shape == case.dddq.shape == (n, 6)
    assert case.segment.shape == (n,) and np.all(case.segment == 0)
    assert case.t[0] == 0.0
    assert case.t[-1] == pytest.approx(sum(case.durations), abs=1e-12)
    np.testing.assert_allclose(np.diff(case.t), 1.0 / SAMPLE_RATE, rtol=0, atol=1e-12)


def test_waypoints_reached_at_rest(case):
    np.testing.assert_allclose(case.q[0], WAYPOINTS[0], atol=1e-6)
    np.testing.assert_allclose(case.q[-1], WAYPOINTS[1], atol=1e-6)
    for k in (0, -1):
        np.testing.assert_allclose(case.dq[k], 0.0, atol=1e-8)
        np.testing.assert_allclose(case.ddq[k], 0.0, atol=1e-6)


def test_every_sample_satisfies_the_geometric_limits(model_vm, case_analysis, limits):
    check_every_limit(model_vm, case_analysis, limits)


def test_pressure_angle_and_det_in_plain_numpy(model_vm, case, case_analysis, limits, ref):
    alpha_model = case_analysis["alpha"]
    picks = {int(np.argmax(alpha_model.max(axis=1))), int(np.argmin(model_vm.sigma * case_analysis["det_E"]))}
    picks |= {int(k) for k in np.linspace(0, case.t.size - 1, 6)}
    for k in sorted(picks):
        alpha, det = numpy_alpha_and_det(case.q[k], ref)
        np.testing.assert_allclose(alpha, alpha_model[k], atol=1e-9)
        assert np.all(alpha <= limits.alpha_kp), (k, np.degrees(alpha))
        assert model_vm.sigma * det >= limits.eps_star
        assert det == pytest.approx(case_analysis["det_E"][k], rel=1e-9)


def test_the_pressure_angle_constraint_is_active(case_analysis, limits):
    """The straight line needs 46.8 deg; the path bends around it and meets the (tightened) limit."""
    assert np.degrees(case_analysis["alpha"].max()) > np.degrees(limits.alpha_kp) - 1.5


def test_actuator_limits_by_finite_differences_of_ik(case, limits, ref):
    theta = np.array([rn.ik(q, ref.a, ref.b, ref.l)[0] for q in case.q])
    dt = 1.0 / SAMPLE_RATE
    tol = 1e-3  # round-off only: a difference quotient is a mean of the derivative
    rates = {
        "velocity": (np.diff(theta, 1, axis=0) / dt, limits.velocity),
        "acceleration": (np.diff(theta, 2, axis=0) / dt**2, limits.acceleration),
        "jerk": (np.diff(theta, 3, axis=0) / dt**3, limits.jerk),
    }
    for name, (fd, limit) in rates.items():
        peak = np.abs(fd).max()
        assert peak <= limit * (1 + tol), f"{name}: {peak:.6g} > {limit:g}"
    # minimum time: some actuator limit is nearly reached
    assert max(np.abs(fd).max() / limit for fd, limit in rates.values()) > 0.9


def test_samples_are_consistent_by_finite_differences(case):
    dt = 1.0 / SAMPLE_RATE
    q, dq, ddq, dddq = case.q, case.dq, case.ddq, case.dddq
    u = np.abs(dddq).max()
    # central differences of a piecewise cubic (jerk constant between jumps):
    # dq error <= dt²/6 max|q'''|, ddq error <= dt/3 max|q'''| (a jerk jump inside the stencil)
    np.testing.assert_allclose((q[2:] - q[:-2]) / (2 * dt), dq[1:-1], rtol=0, atol=dt**2 / 6 * u + 1e-9)
    np.testing.assert_allclose((q[2:] - 2 * q[1:-1] + q[:-2]) / dt**2, ddq[1:-1], rtol=0, atol=dt / 3 * u + 1e-6)
    np.testing.assert_allclose((dq[2:] - dq[:-2]) / (2 * dt), ddq[1:-1], rtol=0, atol=dt / 2 * u + 1e-9)
    # dddq: the one-step quotient of ddq is a mean of the jerk, equal to it between jumps
    fd3 = (ddq[1:] - ddq[:-1]) / dt
    assert np.all(np.abs(fd3) <= u * (1 + 1e-9) + 1e-9)
    exact = np.isclose(fd3, dddq[:-1], rtol=0, atol=1e-6 * u).all(axis=1)
    assert exact.mean() > 0.9


# -- several segments -----------------------------------------------------------------------------------
def test_three_waypoints_rest_at_each_and_appear_once(model_vm, limits):
    waypoints = si(
        [
            [0.0, 0.0, 0.40, 0.0, 0.0, 0.0],
            [0.03, -0.02, 0.42, 5.0, 0.0, 10.0],
            [-0.02, 0.01, 0.38, 0.0, -6.0, 0.0],
        ]
    )
    rate = 250.0
    res = optimal_trajectory(model_vm, waypoints, rate, intervals=16)
    assert res.success, res.message
    assert res.message.count("segment") == 2
    assert len(res.durations) == 2
    # every duration is a whole number of sample periods, so each waypoint is one sample
    n = [round(d * rate) for d in res.durations]
    np.testing.assert_allclose(np.array(res.durations) * rate, n, atol=1e-9)
    assert res.t.size == sum(n) + 1
    np.testing.assert_allclose(np.diff(res.t), 1.0 / rate, atol=1e-12)
    assert res.t[-1] == pytest.approx(sum(res.durations))
    for k, idx in enumerate([0, n[0], n[0] + n[1]]):
        np.testing.assert_allclose(res.q[idx], waypoints[k], atol=1e-6)
        np.testing.assert_allclose(res.dq[idx], 0.0, atol=1e-8)
        np.testing.assert_allclose(res.ddq[idx], 0.0, atol=1e-6)
    np.testing.assert_array_equal(res.segment, np.r_[np.zeros(n[0] + 1, int), np.ones(n[1], int)])
    check_every_limit(model_vm, model_vm.num.analysis(res.q), limits)


# -- bad arguments ------------------------------------------------------------------------------------
GOOD = WAYPOINTS


@pytest.mark.parametrize(
    ("waypoints", "sample_rate", "intervals", "match"),
    [
        (GOOD[:1], 1000.0, 40, r"waypoints: expected shape \(K >= 2, 6\)"),
        (GOOD[:, :5], 1000.0, 40, r"waypoints: expected shape"),
        (GOOD[0], 1000.0, 40, r"waypoints: expected shape"),
        (np.where(np.arange(12).reshape(2, 6) == 7, np.nan, GOOD), 1000.0, 40, r"waypoints\[1\]\[1\] \(y\) = nan"),
        (np.where(np.arange(12).reshape(2, 6) == 2, np.inf, GOOD), 1000.0, 40, r"waypoints\[0\]\[2\] \(z\) = inf"),
        ([["a"] * 6] * 2, 1000.0, 40, r"waypoints: not numeric"),
        (GOOD, 0.0, 40, r"sample_rate = 0.0"),
        (GOOD, -5.0, 40, r"sample_rate = -5.0"),
        (GOOD, float("nan"), 40, r"sample_rate = nan"),
        (GOOD, "fast", 40, r"sample_rate = 'fast'"),
        (GOOD, 1000.0, 1, r"intervals = 1: expected an integer >= 2"),
        (GOOD, 1000.0, 2.5, r"intervals = 2.5"),
        (np.vstack([GOOD[0], GOOD[0]]), 1000.0, 40, r"waypoints\[0\] and waypoints\[1\] are the same pose"),
    ],
)
def test_bad_arguments_raise_value_error(model_vm, waypoints, sample_rate, intervals, match):
    with pytest.raises(ValueError, match=match):
        optimal_trajectory(model_vm, waypoints, sample_rate, intervals)


def test_waypoint_outside_the_limits_names_it(model_vm):
    roll_40 = [0.0, 0.0, 0.40, np.radians(40.0), 0.0, 0.0]  # alpha_KP is reached near 32 deg of roll
    with pytest.raises(ValueError, match=r"waypoints\[1\]: leg \d pressure angle alpha = \d+\.\d+ deg > alpha_KP = 45\.000 deg"):
        optimal_trajectory(model_vm, np.vstack([GOOD[0], roll_40]), 1000.0)


def test_solver_failure_is_reported_not_raised(machine, monkeypatch):
    from hexapod.models import Model
    from hexapod.planner import optimal

    monkeypatch.setitem(optimal.IPOPT_OPTIONS, "max_iter", 2)
    model = Model(machine, backend="vm")  # a fresh model: its problem is built with these options
    res = optimal_trajectory(model, WAYPOINTS, SAMPLE_RATE, intervals=8)
    assert not res.success
    assert "Maximum_Iterations_Exceeded" in res.message
    assert res.iterations == 2
    # still a well-formed, exactly rest-to-rest sampling of what the solver had
    assert res.q.shape == (res.t.size, 6)
    np.testing.assert_allclose(res.q[[0, -1]], WAYPOINTS, atol=1e-6)
    np.testing.assert_allclose(res.dq[[0, -1]], 0.0, atol=1e-8)
