"""The NMPC: its linearisation against finite differences, RTI against IPOPT on a converged
problem, the fallback path under forced solver failures, and the closed loop of every shipped
scenario with its constraints re-checked on the logged true poses by the independent numpy
re-derivation (tests/reference_numpy.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.sparse as sp
from tests import reference_numpy as rn
from tests.conftest import REF

from hexapod.cli.main import main
from hexapod.controller.loop import LOG_COLUMNS
from hexapod.controller.mpc import NMPC, IpoptSolver, MPCStatus, RTISolver, SolveOutcome
from hexapod.controller.ocp import OCP, SLACK_SLOTS
from hexapod.controller.scenario import load_scenario, scenario_from_dict
from hexapod.models.exceptions import InputError
from hexapod.controller.settings import MPCSettings
from hexapod.controller.simulate import simulate
from hexapod.models import Model, load_machine

HOME = np.r_[0.0, 0.0, 0.40, 0.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def model():
    return Model(load_machine())


@pytest.fixture(scope="module")
def ocp(model):
    return OCP(model, MPCSettings(horizon=8, eps_abs=1e-8, eps_rel=1e-8, max_iter=20000))


def test_closed_form_pressure_jacobian_matches_numpy_finite_differences(model):
    """The OCP's d(alpha row)/dq (dOmega = -X dE Omega) against central differences of the
    numpy reference's rows |V_i|^2 cos^2(alpha_lim) - 1 = cos^2(alpha_lim) / cos^2(alpha_i) - 1."""
    import casadi as ca

    from hexapod.controller.ocp import _pressure_jacobian
    from tests.conftest import reference_box_poses

    alpha_lim = math.radians(43.0)
    q = ca.SX.sym("q", 6)
    J = ca.Function("J", [q], [_pressure_jacobian(model, q, alpha_lim)])

    def rows(p):
        return math.cos(alpha_lim) ** 2 / np.cos(rn.pressure_angles(p, REF.a, REF.b, REF.l)) ** 2 - 1.0

    rng = np.random.default_rng(7)
    for p in reference_box_poses(rng, 12):
        h = 1e-6
        fd = np.column_stack([(rows(p + h * e) - rows(p - h * e)) / (2 * h) for e in np.eye(6)])
        got = np.array(J(p))
        np.testing.assert_allclose(got, fd, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(fd).max()))


def _random_w(ocp, rng):
    w = np.zeros(ocp.nw)
    q = HOME + rng.normal(0, [0.01, 0.01, 0.01, 0.05, 0.05, 0.05], (ocp.N + 1, 6))
    w[ocp.iq] = q
    w[ocp.idq] = rng.normal(0, 0.1, (ocp.N + 1, 6))
    w[ocp.iQ] = rng.normal(16, 5, (ocp.N, 6))
    w[ocp.islack] = rng.random((ocp.N, len(SLACK_SLOTS)))
    return w


def test_linearisation_matches_finite_differences(ocp):
    """A w (QP rows) equals g(w_bar) + J (w - w_bar) to first order, J by central differences."""
    rng = np.random.default_rng(3)
    w_bar = _random_w(ocp, rng)
    x_hat = w_bar[ocp.stages[0].x]
    Ax, lo, hi = ocp.linearise(w_bar, x_hat)
    A = ocp.A_pattern.copy()
    A.data = Ax
    dw = rng.normal(0, 1, ocp.nw) * 1e-6
    lin = A @ dw  # change of every row predicted by the linearisation
    r0, c0 = ocp.stage_residuals(w_bar)
    rp, cp = ocp.stage_residuals(w_bar + dw)
    rm, cm = ocp.stage_residuals(w_bar - dw)
    dr = (rp - rm) / 2
    dc = (cp - cm) / 2
    for k in range(ocp.N):
        np.testing.assert_allclose(lin[ocp.rows_res[k]], dr[k], rtol=1e-5, atol=1e-10)
    for k in range(1, ocp.N + 1):
        rows = ocp.rows_con[k - 1]
        slack = dw[ocp.stages[k].s]
        expected = []
        for (ci, terms, _, _), row in zip(ocp.con_spec, rows):
            value = dc[k, ci]
            for slot, sign in terms:
                group = SLACK_SLOTS[slot].split("_")[0]
                value += sign * getattr(ocp.settings, f"{group}_slack_scale") * slack[slot]
            expected.append(value)
        np.testing.assert_allclose(lin[rows], expected, rtol=1e-5, atol=1e-10)


def test_linearised_rows_equal_the_nonlinear_rows_at_the_linearisation_point(ocp):
    """A w_bar - b (b: the bound shifts of OCP.linearise) is each linearised row's nonlinear value
    at w_bar: the dynamics residual r, and c plus the row's slack terms, from the stage values
    function (IPOPT's), independent of the bound shifts' layout."""
    rng = np.random.default_rng(8)
    for _ in range(2):
        w_bar = _random_w(ocp, rng)
        Ax, b = ocp.linearised_values(w_bar)
        A = sp.csc_matrix((Ax, ocp.A_pattern.indices, ocp.A_pattern.indptr), shape=ocp.A_pattern.shape)
        value = np.zeros(ocp.m)
        value[ocp.lin_rows] = (A @ w_bar)[ocp.lin_rows] - b
        r, c = ocp.stage_residuals(w_bar)
        for k in range(ocp.N):
            np.testing.assert_allclose(value[ocp.rows_res[k]], r[k], rtol=1e-9, atol=1e-9)
        for k in range(1, ocp.N + 1):
            s = w_bar[ocp.stages[k].s]
            expected = [c[k, ci] + sum(sign * ocp.slot_scale[sl] * s[sl] for sl, sign in terms)
                        for ci, terms, _, _ in ocp.con_spec]
            np.testing.assert_allclose(value[ocp.rows_con[k - 1]], expected, rtol=1e-9, atol=1e-12)


def test_constraint_values_match_numpy(ocp):
    """c = (IK, sigma det E, alpha excess, J_theta dq, reach margin) against numpy."""
    rng = np.random.default_rng(4)
    w = _random_w(ocp, rng)
    _, c = ocp.stage_residuals(w)
    lim = ocp.machine.limits
    alpha_lim = lim.alpha_kp - ocp.settings.alpha_backoff
    sigma = ocp.model.sigma
    for k in range(1, ocp.N + 1):
        q, dq = w[ocp.iq[k]], w[ocp.idq[k]]
        theta = rn.ik(q, REF.a, REF.b, REF.l)[0]
        np.testing.assert_allclose(c[k, 0:6], theta, atol=1e-12)
        assert c[k, 6] == pytest.approx(sigma * rn.det_E(q, REF.a, REF.b, REF.l), rel=1e-10)
        alpha = rn.pressure_angles(q, REF.a, REF.b, REF.l)
        # the smooth form is <= 0 exactly when alpha_i <= the limit: 1/cos^2 alpha_i * cos^2 lim - 1
        np.testing.assert_allclose(c[k, 7:13], np.cos(alpha_lim) ** 2 / np.cos(alpha) ** 2 - 1, atol=1e-9)
        J = rn.fd_jacobian(lambda x: rn.ik(x, REF.a, REF.b, REF.l)[0], q)
        np.testing.assert_allclose(c[k, 13:19], J @ dq, rtol=1e-6, atol=1e-9)


def test_rti_iterated_agrees_with_ipopt(model):
    """Full SQP steps of the RTI at a fixed state converge to IPOPT's solution of the same OCP,
    with the pressure-angle limit active (roll 30 deg, reference at 36 deg: alpha hits 45 deg
    near 32 deg)."""
    settings = MPCSettings(horizon=8, eps_abs=1e-9, eps_rel=1e-9, max_iter=50000)
    ocp = OCP(model, settings)
    x_hat = np.r_[0.0, 0.0, 0.40, math.radians(30.0), 0, 0, np.zeros(6)]
    q_ref = np.tile(np.r_[0.0, 0.0, 0.40, math.radians(36.0), 0, 0], (ocp.N + 1, 1))
    nm = NMPC(model, settings, "rti", ocp=ocp)
    qvec = ocp.cost_vector(q_ref, np.zeros_like(q_ref), nm.gravity_compensation(x_hat[:6]))
    guess = ocp.initial_guess(x_hat, nm.gravity_compensation(x_hat[:6]))
    rti = RTISolver(ocp)
    w = guess
    for _ in range(25):
        out = rti.solve(x_hat, w, qvec)
        assert out.ok
        step = np.max(np.abs(out.w - w))
        w = out.w
    assert step < 1e-7
    ip = IpoptSolver(ocp).solve(x_hat, guess, qvec)
    assert ip.ok and ip.accurate
    np.testing.assert_allclose(w[ocp.iq], ip.w[ocp.iq], atol=1e-6)      # m, rad
    np.testing.assert_allclose(w[ocp.iQ], ip.w[ocp.iQ], atol=1e-3)      # N
    _, c = ocp.stage_residuals(ip.w)
    assert np.max(c[1:, 7:13]) > -1e-6, "the alpha limit should be active in this problem"
    viol = ocp.violation(w, x_hat)
    assert viol["dynamics"] < 1e-6 and viol["kinematics"] < 1e-9


def test_fallback_then_controlled_stop(model, monkeypatch):
    settings = MPCSettings(failure_limit=3)
    nm = NMPC(model, settings, "rti")
    x = np.r_[HOME, np.zeros(6)]
    q_ref = np.tile(HOME + np.r_[0.005, 0, 0, 0, 0, 0], (nm.N + 1, 1))
    dq_ref = np.zeros_like(q_ref)
    first = nm.step(x, q_ref, dq_ref)
    assert first.status == MPCStatus.SOLVED
    plan = nm.solution

    def failing(x_hat, w, qvec):
        return SolveOutcome(None, False, False, "forced failure", 0)

    monkeypatch.setattr(nm.solver, "solve", failing)
    statuses = []
    for k in range(4):
        st = nm.step(x, q_ref, dq_ref)
        statuses.append(st.status)
        assert np.all(np.isfinite(st.Q)) and np.all(np.abs(st.Q) <= nm.force_limit)
        if st.status == MPCStatus.FALLBACK:
            # the previous plan, shifted by k + 1 intervals
            np.testing.assert_allclose(st.Q, np.clip(plan[nm.ocp.iQ][k + 1], -400, 400))
    assert statuses == [MPCStatus.FALLBACK] * 2 + [MPCStatus.STOP] * 2
    assert [s.label for s in statuses] == ["fallback", "fallback", "stop", "stop"]
    assert nm.failures == 4 and nm.fallbacks == 2


def test_osqp_iteration_limit_is_a_failure_not_a_silent_command(model):
    nm = NMPC(model, MPCSettings(max_iter=1, failure_limit=2), "rti")
    x = np.r_[HOME, np.zeros(6)]
    q_ref = np.tile(HOME + np.r_[0.02, 0, 0, 0.1, 0, 0], (nm.N + 1, 1))
    st = nm.step(x, q_ref, np.zeros_like(q_ref))
    assert st.status == MPCStatus.STOP  # no previous plan to fall back on
    np.testing.assert_allclose(st.Q, nm.gravity_compensation(HOME))


def test_a_linearisation_that_is_not_finite_is_a_failure(ocp):
    """A point where the linearisation is not finite -- a NaN force (only the bounds' shifts are
    NaN: the residual's Jacobian does not depend on Q), a NaN pose (everything), a pose the legs
    cannot reach (the IK's square root) -- is refused by both phases: no preparation, a failed
    solve, and OSQP keeps the last good data (the next good point solves as before)."""
    solver = RTISolver(ocp)
    x_hat = np.r_[HOME, np.zeros(6)]
    q_ref = np.tile(HOME + np.r_[0.003, 0.0, 0.002, 0.0, 0.0, 0.0], (ocp.N + 1, 1))
    qvec = ocp.cost_vector(q_ref, np.zeros_like(q_ref), np.zeros(6))
    good = ocp.initial_guess(x_hat, np.full(6, 16.0))
    reference = solver.solve(x_hat, good.copy(), qvec)
    assert reference.ok
    E, l, u = solver._E.copy(), solver._l.copy(), solver._u.copy()
    bad_force, bad_pose, unreachable = good.copy(), good.copy(), good.copy()
    bad_force[ocp.stages[3].Q[2]] = np.nan
    bad_pose[ocp.stages[5].x[1]] = np.nan
    unreachable[ocp.stages[4].x[0]] = 1.0   # 1 m sideways: farther than a leg reaches
    for w in (bad_force, bad_pose, unreachable):
        assert not solver.prepare(w)
        out = solver.solve(x_hat, w, qvec)
        assert not out.ok and out.w is None and out.status == "linearisation not finite"
        np.testing.assert_array_equal(solver._E, E)
        np.testing.assert_array_equal(solver._l, l)
        np.testing.assert_array_equal(solver._u, u)
    solver.reset()
    again = solver.solve(x_hat, good.copy(), qvec)
    assert again.ok
    np.testing.assert_allclose(again.w, reference.w, rtol=1e-6, atol=1e-6)   # within the tolerance of the solve


# -- closed loop ------------------------------------------------------------------------------
def _true_limits(log, machine, sigma, every=5):
    """Max violations of stroke, eps and alpha on the logged true poses, by numpy."""
    lim = machine.limits
    q_cols = [LOG_COLUMNS.index(a) for a in ("x", "y", "z", "roll", "pitch", "yaw")]
    stroke = eps = alpha = -np.inf
    alpha_max = -np.inf
    for row in log[::every]:
        q = row[q_cols]
        theta, _ = rn.ik(q, REF.a, REF.b, REF.l)
        stroke = max(stroke, np.max(theta - lim.stroke_max), np.max(lim.stroke_min - theta))
        eps = max(eps, lim.eps_star - sigma * rn.det_E(q, REF.a, REF.b, REF.l))
        a = np.max(rn.pressure_angles(q, REF.a, REF.b, REF.l))
        alpha = max(alpha, a - lim.alpha_kp)
        alpha_max = max(alpha_max, a)
    return stroke, eps, alpha


@pytest.fixture(scope="module")
def runs():
    cache = {}

    def run(name, **kw):
        if name not in cache:
            cache[name] = simulate(load_scenario(name), "rti", **kw)
        return cache[name]

    return run


@pytest.mark.parametrize("name", ["figure8", "constraints", "singularity", "stroke", "disturbance", "mismatch"])
def test_constraints_hold_in_closed_loop(runs, model, name):
    duration = {"figure8": 6.0, "mismatch": 5.0}.get(name)
    res = runs(name, duration=duration)
    machine = res.scenario.machine
    stroke, eps, alpha = _true_limits(res.log, machine, model.sigma)
    assert stroke <= 0 and eps <= 0 and alpha <= 0, (stroke, eps, alpha)
    s = res.summary
    assert s["max_violation"]["stroke"] <= 0 and s["max_violation"]["eps"] <= 0 and s["max_violation"]["alpha"] <= 0
    assert not s["stopped"] and s["failures"] == 0
    assert np.all(np.isfinite(res.log[:, LOG_COLUMNS.index("Q1"):LOG_COLUMNS.index("Q1") + 6]))
    assert np.all(np.abs(res.log[:, LOG_COLUMNS.index("Q1"):LOG_COLUMNS.index("Q1") + 6]) <= machine.limits.force)


def test_figure8_tracking(runs):
    s = runs("figure8", duration=6.0).summary
    assert s["rms_position_error"] < 0.3e-3 and s["max_position_error"] < 0.6e-3
    assert s["rms_orientation_error"] < math.radians(0.1) and s["max_orientation_error"] < math.radians(0.2)
    assert s["max_estimation_error"]["position"] < 20e-6


def test_constraints_scenario_alpha_is_the_active_limit(runs):
    """alpha_KP = 45 deg is reached near 32 deg of roll; roll stops there; x, y, z still track."""
    res = runs("constraints")
    log = res.log
    roll = log[:, LOG_COLUMNS.index("roll")]
    amax = log[:, LOG_COLUMNS.index("alpha_max")]
    lim = res.scenario.machine.limits.alpha_kp
    assert amax.max() > lim - math.radians(0.5)
    # numpy: pure roll about the home pose reaches alpha = 45 deg at 32.3 deg
    assert 30.0 < math.degrees(roll.max()) < 33.0
    pos = np.linalg.norm(log[:, 7:10] - log[:, 1:4], axis=1)
    assert pos.max() < 0.5e-3   # the other axes keep tracking while roll is held
    assert np.degrees(np.abs(log[:, 11:13] - log[:, 5:7])).max() < 0.5


def test_singularity_scenario_eps_is_the_active_limit(runs, model):
    res = runs("singularity")
    log = res.log
    sdet = model.sigma * log[:, LOG_COLUMNS.index("det_E")]
    lim = res.scenario.machine.limits
    assert sdet.min() < lim.eps_star + 2e-4
    roll = math.degrees(log[:, LOG_COLUMNS.index("roll")].max())
    assert 52.0 < roll < 56.0   # numpy: sigma det(E) = eps* at 54.7 deg of pure roll
    assert log[:, LOG_COLUMNS.index("alpha_max")].max() < lim.alpha_kp


# -- files and the command line ---------------------------------------------------------------------
@pytest.mark.parametrize("change, fragment", [
    ({"bogus": 1}, "bogus = 1: unknown key; expected one of name, machine"),
    ({"reference": {"kind": "spiral"}}, "reference.kind = 'spiral'"),
    ({"reference": {"kind": "ramp", "axis": "w", "target": 1}}, "reference.axis = 'w'"),
    ({"mpc": {"horizon": 1}}, "mpc.horizon = 1"),
    ({"mpc": {"horizon": 2.5}}, "mpc.horizon = 2.5"),
    ({"mpc": {"rate": 300}}, "mpc.rate = 300 Hz"),
    ({"plant": {"encoder_noise": -1}}, "plant.encoder_noise = -1"),
    ({"limits": {"alpha_kp": 95}}, "limits.alpha_kp = 95"),
    ({"duration": 0}, "duration = 0"),
])
def test_bad_scenarios_rejected(change, fragment):
    base = {"name": "x", "reference": {"kind": "hold"}}
    base.update(change)
    with pytest.raises(InputError, match=fragment.replace("(", r"\(").replace(".", r"\.")):
        scenario_from_dict(base)


def test_simulate_cli_writes_the_log(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "disturbance", "--duration", "0.3", "--out", str(out)]) == 0
    header = (out / "log.csv").read_text().splitlines()
    assert header[0].split(",") == LOG_COLUMNS
    from hexapod.models import load_machine

    assert len(header) == 1 + round(0.3 / load_machine().drive_cycle)  # the header, one row per drive cycle
    summary = json.loads((out / "summary.json").read_text())
    for key in ("rms_position_error", "max_position_error", "rms_orientation_error", "max_orientation_error",
                "max_violation", "solve_time", "mpc_steps", "failures", "fallbacks", "estimator_rejections"):
        assert key in summary
    assert summary["mpc_steps"] == 30
    assert (out / "tracking.png").stat().st_size > 0 and (out / "constraints.png").stat().st_size > 0
    row = header[1].split(",")
    assert row[LOG_COLUMNS.index("solve_time")] != "" and header[2].split(",")[LOG_COLUMNS.index("solve_time")] == ""


def test_simulate_cli_bad_scenario_exits_2_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[mpc]\nhorizon = 0\n')
    out = tmp_path / "out"
    assert main(["simulate", str(bad), "--out", str(out)]) == 2
    assert "mpc.horizon = 0" in capsys.readouterr().err
    assert not out.exists()



def test_angle_error_against_rotation_matrices():
    from hexapod.models.kinematics import angle_between, rotation_matrix_np

    rng = np.random.default_rng(9)
    a, b = rng.normal(0, 0.5, (20, 3)), rng.normal(0, 0.5, (20, 3))
    expected = []
    for x, y in zip(a, b):
        R = rn.rotation(x).T @ rn.rotation(y)
        expected.append(math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    np.testing.assert_allclose(angle_between(a, b), expected, atol=1e-12)
    np.testing.assert_allclose(rotation_matrix_np(a), [rn.rotation(x) for x in a], rtol=0, atol=1e-15)


def test_simulate_machine_override_keeps_scenario_limits(tmp_path):
    """--machine replaces the machine; the scenario's [limits] (alpha_kp = 80) still apply."""
    from hexapod.models.machine import reference_machine_path

    text = reference_machine_path().read_text().replace("eps_star = 0.004", "eps_star = 0.003")
    machine = tmp_path / "machine.toml"
    machine.write_text(text)
    out = tmp_path / "sim"
    assert main(["simulate", "singularity", "--machine", str(machine), "--duration", "0.05", "--out", str(out)]) == 0
    limits = json.loads((out / "summary.json").read_text())["limits"]
    assert limits["eps_star"] == pytest.approx(0.003)
    assert limits["alpha_kp"] == pytest.approx(math.radians(80.0))


def test_loop_references_table_equals_direct_evaluation(model):
    """The tabulated NMPC references equal the scenario's reference at t + k dt, on and off the grid."""
    from hexapod.controller.loop import ControlLoop

    sc = load_scenario("figure8")
    loop = ControlLoop(model, sc, "rti", theta0=rn.ik(HOME, REF.a, REF.b, REF.l)[0])
    dt, N = loop.nmpc.dt, loop.nmpc.N
    for t in (0.0, 0.99, 1.0, 2.37, 0.9955):
        q, dq = loop.references(t)
        q_d, dq_d = sc.reference(t + dt * np.arange(N + 1))
        np.testing.assert_allclose(q, q_d, rtol=0, atol=1e-12)
        np.testing.assert_allclose(dq, dq_d, rtol=0, atol=1e-12)


def test_prepared_step_is_the_same_qp_as_an_unprepared_one(model, ocp):
    """The feedback phase after NMPC.prepare solves the QP an unprepared step builds when the
    estimate equals the predicted state (same linearisation point): the same command; a reset
    or a fallback discards the preparation; IPOPT has none."""
    s = ocp.settings
    q_ref = np.tile(HOME + np.r_[0.004, -0.003, 0.005, 0.02, 0.0, -0.01], (s.horizon + 1, 1))
    dq_ref = np.zeros_like(q_ref)
    x0 = np.r_[HOME, np.zeros(6)]
    a, b = NMPC(model, s, "rti", ocp=ocp), NMPC(model, s, "rti", ocp=ocp)
    sa, sb = a.step(x0, q_ref, dq_ref), b.step(x0, q_ref, dq_ref)
    np.testing.assert_array_equal(sa.Q, sb.Q)
    for _ in range(3):
        x_pred = sb.plan[1].copy()              # the estimate arrives exactly as predicted
        assert b.prepare()
        sb = b.step(x_pred, q_ref, dq_ref)
        sa = a.step(x_pred, q_ref, dq_ref)
        assert sb.extra["prepared"] and not sa.extra["prepared"] and sb.extra["preparation_time"] > 0
        np.testing.assert_allclose(sb.Q, sa.Q, rtol=0, atol=1e-9 * ocp.force_limit)
        np.testing.assert_allclose(sb.plan, sa.plan, rtol=0, atol=1e-12)
    assert b.prepare()
    b.reset()
    assert not b.step(x0, q_ref, dq_ref).extra["prepared"]
    # a preparation made for one plan is not used after the plan changed (a fallback shifts it)
    assert b.prepare()
    b._w = b._w[ocp.shift_index]
    assert not b.step(x0, q_ref, dq_ref).extra["prepared"]
    ip = NMPC(model, s, "ipopt", ocp=ocp)
    ip.step(x0, q_ref, dq_ref)
    assert not ip.prepare()


def test_first_slack_is_the_first_row_of_slacks(ocp):
    rng = np.random.default_rng(11)
    for _ in range(5):
        w = rng.normal(0.0, 1.0, ocp.nw)
        np.testing.assert_array_equal(ocp.first_slack(w), ocp.slacks(w)[0])


def test_rti_multipliers_are_the_unscaled_problems(model, ocp):
    """The RTI keeps OSQP's multipliers in the rows' own units (rows are rescaled at every
    linearisation): with them the unscaled QP's stationarity P w + q + A^T y = 0 holds, and each
    multiplier has the sign its active bound needs (numpy on the unscaled data)."""

    solver = RTISolver(ocp)
    x_hat = np.r_[HOME + np.r_[0.003, 0.0, -0.002, 0.0, 0.25, 0.0], np.zeros(6)]  # pitch near alpha_KP
    q_ref = np.tile(HOME + np.r_[0.0, 0.0, 0.0, 0.0, 0.6, 0.0], (ocp.N + 1, 1))
    qvec = ocp.cost_vector(q_ref, np.zeros_like(q_ref), np.zeros(6))
    w = ocp.initial_guess(x_hat, np.zeros(6))
    for _ in range(3):
        guess = w.copy()
        out = solver.solve(x_hat, guess, qvec)
        assert out.ok
        w = out.w
    Ax, lo, hi = ocp.linearise(guess, x_hat)
    A = sp.csc_matrix((Ax, ocp.A_pattern.indices, ocp.A_pattern.indptr), shape=ocp.A_pattern.shape)
    y = solver._y
    grad = ocp.P @ w + qvec + A.T @ y
    assert np.max(np.abs(grad * solver._D)) < 1e-5 * max(1.0, np.max(np.abs(qvec * solver._D)))
    r = A @ w
    tol = 1e-6 * np.maximum(1.0, np.abs(r))
    small = 1e-6 * np.max(np.abs(y))
    # OSQP's sign convention: y > 0 pushes on an upper bound, y < 0 on a lower one
    assert np.all(y[r < hi - tol] <= small)   # upper bound not active
    assert np.all(y[r > lo + tol] >= -small)  # lower bound not active
    alpha_rows = np.concatenate([rc[7:13] for rc in ocp.rows_con])
    assert np.max(y[alpha_rows]) > 0  # the alpha limit is active in this problem


def test_rti_rows_rescaled_at_each_linearisation(ocp):
    """The matrix and bounds OSQP gets at a linearisation are diag(E) A diag(D) and E lo, E hi
    with E = 1 / (largest |entry| of each row of A D). The RTI's come from the compiled call,
    which scales the rows itself; here numpy scales every row of OCP.linearise's matrix, which
    CasADi's virtual machine evaluates stage by stage. Infinite bounds are +-OSQP_INFTY. (The
    bounds differ in the last digits: the C code and numpy sum J z in other orders.)"""
    import osqp

    solver = RTISolver(ocp)
    pat = ocp.A_pattern
    infty = osqp.constant("OSQP_INFTY")
    rng = np.random.default_rng(5)
    for _ in range(3):
        w = _random_w(ocp, rng)
        x_hat = w[ocp.stages[0].x]
        scaled = solver._linearise(w)
        Ax, lo, hi = ocp.linearise(w, x_hat)
        AD = (sp.csc_matrix((Ax, pat.indices, pat.indptr), shape=pat.shape) @ sp.diags(solver._D)).toarray()
        E = 1.0 / np.max(np.abs(AD), axis=1)
        got = sp.csc_matrix((scaled, pat.indices, pat.indptr), shape=pat.shape).toarray()
        np.testing.assert_allclose(got, E[:, None] * AD, rtol=1e-13, atol=0)
        np.testing.assert_allclose(solver._E, E, rtol=1e-15, atol=0)
        rows = np.setdiff1d(np.arange(ocp.m), ocp.rows_init)   # x_0 = x_hat: set by the solve
        np.testing.assert_allclose(solver._l[rows], np.maximum(lo * E, -infty)[rows], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(solver._u[rows], np.minimum(hi * E, infty)[rows], rtol=1e-12, atol=1e-12)

def test_native_stage_call_equals_a_generic_build_bit_for_bit(ocp):
    """The stage call is compiled for this processor (STAGE_FLAGS: -march=native with
    -ffp-contract=off); its outputs equal those of a build with generic flags exactly."""
    from hexapod.controller.ocp import STAGE_FLAGS
    from hexapod.models.codegen import FastFunction

    assert "-march=native" in STAGE_FLAGS and "-ffp-contract=off" in STAGE_FLAGS
    if ocp._eval.backend != "compiled":
        pytest.skip("no C compiler: the stage call runs in CasADi's virtual machine")
    generic = FastFunction(ocp._eval.function, flags=("-O1", "-fPIC", "-shared"), backend="compiled")
    rng = np.random.default_rng(11)
    for _ in range(3):
        ocp._load_stages(_random_w(ocp, rng))
        ocp._eval()
        for k, buf in enumerate(ocp._eval.inputs):
            generic.inputs[k][:] = buf
        generic()
        np.testing.assert_array_equal(generic.output_buffer, ocp._eval.output_buffer)


def test_log_csv_round_trips_and_codes_the_status(tmp_path):
    """The loop log CSV read back by the csv module: every float exactly (repr), mpc_status as
    the integer code of MPCStatus, NaN empty."""
    import csv
    import io

    from hexapod.controller.loop import LOG_COLUMNS
    from hexapod.controller.report import write_log
    from hexapod.models.fileio import ResultSet

    rng = np.random.default_rng(3)
    log = rng.normal(0, 1, (5, len(LOG_COLUMNS)))
    st, sol = LOG_COLUMNS.index("mpc_status"), LOG_COLUMNS.index("solve_time")
    log[:, st] = [MPCStatus.SOLVED, MPCStatus.INACCURATE, MPCStatus.FALLBACK, MPCStatus.STOP, MPCStatus.STOPPED]
    log[1, sol] = math.nan
    with ResultSet(tmp_path) as rs:
        path = write_log(rs, "log.csv", LOG_COLUMNS, log)
    rows = list(csv.reader(io.StringIO(path.read_text())))
    assert rows[0] == LOG_COLUMNS and len(rows) == 6
    assert [r[st] for r in rows[1:]] == ["0", "1", "2", "3", "4"]
    assert rows[2][sol] == ""
    back = np.array([[math.nan if v == "" else float(v) for v in r] for r in rows[1:]])
    np.testing.assert_array_equal(back, log)
