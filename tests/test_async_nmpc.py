"""AsyncNMPC: the NMPC in a worker process, checked against an NMPC of this process.

- lockstep: every plan is NMPC.step of the predicted state and shifted references, where the
  prediction and the shift are recomputed here with numpy from their definition (docstring of
  ``AsyncNMPC.forward_request``), bit for bit;
- a worker that dies, one whose solver fails, and calls faster than the worker answers: never a
  NaN or a force outside the bounds; the shifted plan, then the stop with gravity compensation
  (compared with NMPC.gravity_compensation), every one counted;
- bad inputs are refused as NMPC refuses them;
- the HIL in lockstep with it tracks figure8 as hexapod simulate does.

No assertion depends on how fast anything runs.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hexapod.controller.async_nmpc import AsyncNMPC
from hexapod.controller.mpc import NMPC, STEP_OUTCOMES, MPCStatus
from hexapod.controller.scenario import load_scenario
from hexapod.models import Model
from hexapod.models.exceptions import HexapodError, InputError, NMPCWorkerError

STATUSES = set(STEP_OUTCOMES)
assert issubclass(NMPCWorkerError, HexapodError) and issubclass(NMPCWorkerError, RuntimeError)
SOLVED, FALLBACK, STOP = MPCStatus.SOLVED, MPCStatus.FALLBACK, MPCStatus.STOP
_LONG = 120.0
"""s: a wait for the worker that only a broken worker exceeds (not a timing assertion)."""


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("figure8")


@pytest.fixture(scope="module")
def model(scenario):
    return Model(scenario.machine)


@pytest.fixture(scope="module")
def reference_nmpc(model, scenario):
    return NMPC(model, scenario.mpc, "rti")


def _inputs(scenario, j, N, dt, rng):
    ts = j * dt + dt * np.arange(N + 1)
    q_ref, dq_ref = scenario.reference(ts)
    x = np.r_[q_ref[0], dq_ref[0]] + rng.normal(0.0, 2e-5, 12)
    return x, q_ref, dq_ref


def _predicted(x, q_ref, dq_ref, plan, dt):
    """The documented prediction, written out: plan stage 1 plus the position deviation; the
    references one stage on, the last extrapolated."""
    N = len(q_ref) - 1
    x_pred = plan[1].copy()
    x_pred[:6] = plan[1, :6] + (x[:6] - plan[0, :6])
    q = np.vstack((q_ref[1:], q_ref[N] + dt * dq_ref[N]))
    dq = np.vstack((dq_ref[1:], 2 * dq_ref[N] - dq_ref[N - 1]))
    return x_pred, q, dq


def _worker_step(nmpc, *inputs):
    """What the worker does with a request: the step, then the next step's preparation phase."""
    st = nmpc.step(*inputs)
    nmpc.prepare()
    return st


def _check_command(st, force_limit):
    assert st.status in STATUSES
    for a in (st.Q, st.plan, st.Q_plan, st.x_next, st.slack):
        assert np.all(np.isfinite(a))
    assert np.all(np.abs(st.Q) <= force_limit) and np.all(np.abs(st.Q_plan) <= force_limit)
    assert st.plan.shape == (21, 12) and st.Q_plan.shape == (20, 6)


def test_lockstep_plans_are_nmpc_steps_of_the_predicted_inputs(scenario, model):
    ref = NMPC(model, scenario.mpc, "rti")  # a fresh one: the same warm-start history as the worker's
    rng = np.random.default_rng(3)
    with AsyncNMPC(scenario, "rti", mode="lockstep", model=model) as nm:
        assert (nm.N, nm.dt, nm.force_limit) == (ref.N, ref.dt, ref.force_limit)
        expected = None
        for j in range(12):
            x, q_ref, dq_ref = _inputs(scenario, j, nm.N, nm.dt, rng)
            st = nm.step(x, q_ref, dq_ref)
            if j == 0:
                expected = _worker_step(ref, x, q_ref, dq_ref)  # the first call solves from the estimate
            assert st.status == expected.status == SOLVED
            np.testing.assert_array_equal(st.plan, expected.plan)
            np.testing.assert_array_equal(st.Q_plan, expected.Q_plan)
            np.testing.assert_array_equal(st.Q, expected.Q)
            assert st.extra["age"] == 0
            # what the worker solves now, for the next call
            expected = _worker_step(ref, *_predicted(x, q_ref, dq_ref, st.plan, nm.dt))
        assert nm.failures == nm.fallbacks == nm.late == nm.skipped == 0
    assert not nm._proc.is_alive()


def test_deferred_request_and_poll_solve_the_same_plans(scenario, model):
    """step(defer_request=True) + send_request (and poll before the next call), as ControlLoop's
    spread uses them, against an NMPC of this process fed the documented prediction: the same
    plans bit for bit (lockstep); a deferred request left unsent goes at the next call's start."""
    ref = NMPC(model, scenario.mpc, "rti")
    rng = np.random.default_rng(11)
    with AsyncNMPC(scenario, "rti", mode="lockstep", model=model) as nm:
        assert not nm.request_pending and not nm.send_request() and not nm.poll()
        expected = None
        for j in range(10):
            x, q_ref, dq_ref = _inputs(scenario, j, nm.N, nm.dt, rng)
            st = nm.step(x, q_ref, dq_ref, defer_request=True)
            if j == 0:
                expected = _worker_step(ref, x, q_ref, dq_ref)
            assert st.status == expected.status == SOLVED and st.extra["age"] == 0
            np.testing.assert_array_equal(st.plan, expected.plan)
            np.testing.assert_array_equal(st.Q, expected.Q)
            assert nm.request_pending  # kept, not sent
            expected = _worker_step(ref, *_predicted(x, q_ref, dq_ref, st.plan, nm.dt))
            x[:] = np.nan  # the caller reuses its arrays: the kept request holds copies
            q_ref[:] = np.nan
            if j % 3 != 2:  # every third request is left for the next call to send
                assert nm.send_request() and not nm.request_pending
                assert not nm.send_request()  # nothing left
                if j % 2:
                    nm._conn.poll(_LONG)  # the answer is in: poll takes it, the next call uses it
                    assert nm.poll() and not nm.poll()
        assert nm.failures == nm.fallbacks == nm.late == nm.skipped == 0
        with pytest.raises(InputError, match="defer_request = 1: expected True or False"):
            nm.step(x, q_ref, dq_ref, defer_request=1)


@pytest.mark.parametrize("start_method", ["fork", "spawn"])
def test_prime_gives_the_first_plan(scenario, model, start_method):
    rng = np.random.default_rng(4)
    x0, q_ref, dq_ref = _inputs(scenario, 0, 20, 0.01, rng)
    ref = NMPC(model, scenario.mpc, "rti")
    with AsyncNMPC(scenario, "rti", mode="realtime", model=model, start_method=start_method) as nm:
        assert nm.start_method == start_method
        nm.prime(x0, q_ref, dq_ref)  # the request follows the worker's "ready" at once
        x1 = x0 + rng.normal(0.0, 1e-5, 12)
        st = nm.step(x1, q_ref, dq_ref)
        expected = _worker_step(ref, x0, q_ref, dq_ref)
        assert st.extra["age"] == 0 and st.status == SOLVED
        np.testing.assert_array_equal(st.plan, expected.plan)
        with pytest.raises(NMPCWorkerError, match="only before the first step"):
            nm.prime(x0, q_ref, dq_ref)


def test_dead_worker_shifted_plan_then_stop(scenario, model, reference_nmpc):
    rng = np.random.default_rng(5)
    sc = dataclasses.replace(scenario, mpc=dataclasses.replace(scenario.mpc, failure_limit=4))
    with AsyncNMPC(sc, "rti", mode="lockstep", model=model) as nm:
        for j in range(3):
            last = nm.step(*_inputs(scenario, j, nm.N, nm.dt, rng))
        nm.step(*_inputs(scenario, 3, nm.N, nm.dt, rng))  # its request is outstanding when the worker dies
        held = nm._latest
        nm._proc.kill()
        nm._proc.join()
        statuses = []
        for j in range(4, 10):
            x, q_ref, dq_ref = _inputs(scenario, j, nm.N, nm.dt, rng)
            st = nm.step(x, q_ref, dq_ref)
            _check_command(st, nm.force_limit)
            statuses.append(st.status)
            if st.status == FALLBACK:
                age = j - held.call
                idx = np.minimum(np.arange(nm.N + 1) + age, nm.N)
                np.testing.assert_array_equal(st.plan, held.plan[idx])
                np.testing.assert_array_equal(st.Q, held.Q_plan[min(age, nm.N - 1)])
            else:
                assert st.status == STOP
                np.testing.assert_allclose(st.Q, reference_nmpc.gravity_compensation(x[:6]), rtol=0, atol=1e-9)
                np.testing.assert_array_equal(st.plan, np.tile(x, (nm.N + 1, 1)))
        # failure_limit = 4 consecutive calls without a fresh plan: three fallbacks, then stop
        assert statuses == [FALLBACK] * 3 + [STOP] * 3
        assert nm.worker_error is not None and nm.fallbacks == 3 and nm.failures == 6 and nm.late == 6
    assert last.status == SOLVED


def test_worker_solver_failures_reach_the_caller_as_stop(scenario, model, reference_nmpc):
    # one OSQP iteration: every solve fails; the worker's NMPC has no plan to fall back on
    sc = dataclasses.replace(scenario, mpc=dataclasses.replace(scenario.mpc, max_iter=1))
    rng = np.random.default_rng(6)
    with AsyncNMPC(sc, "rti", mode="lockstep", model=model) as nm:
        x, q_ref, dq_ref = _inputs(scenario, 0, nm.N, nm.dt, rng)
        st = nm.step(x, q_ref, dq_ref)
        _check_command(st, nm.force_limit)
        assert st.status == STOP
        np.testing.assert_allclose(st.Q, reference_nmpc.gravity_compensation(x[:6]), rtol=0, atol=1e-9)
        assert nm.failures >= 1


def test_realtime_calls_faster_than_the_worker(scenario, model):
    """Calls back to back (far faster than 100 Hz): most find no fresh plan; each is a shifted
    plan or, once the plan is too old or too many failed in a row, the stop -- never a NaN."""
    rng = np.random.default_rng(7)
    with AsyncNMPC(scenario, "rti", mode="realtime", model=model) as nm:
        fresh = stale = stops = 0
        for j in range(60):
            st = nm.step(*_inputs(scenario, j, nm.N, nm.dt, rng))
            _check_command(st, nm.force_limit)
            age = st.extra["age"]
            assert age is not None  # the first call waited for its plan: there is always one
            if st.status == STOP:
                stops += 1
                # the stop comes only for a plan N intervals old or failure_limit stale calls in a row
                assert age >= nm.N or nm.consecutive_failures >= nm.failure_limit
            elif age == 0:
                fresh += 1
            else:
                stale += 1
                assert st.status == FALLBACK and 1 <= age < nm.N
        assert fresh >= 1  # the first call waits for its plan
        assert nm.fallbacks == stale and nm.late == stale + stops
        assert nm.failures == stale + stops


def test_bad_inputs_are_refused_as_by_nmpc(scenario, model):
    with AsyncNMPC(scenario, "rti", mode="lockstep", model=model) as nm:
        q_ref, dq_ref = scenario.reference(0.01 * np.arange(21))
        x = np.r_[q_ref[0], dq_ref[0]]
        bad = x.copy()
        bad[3] = np.nan
        with pytest.raises(InputError, match="x_hat"):
            nm.step(bad, q_ref, dq_ref)
        with pytest.raises(InputError, match=r"q_ref: expected shape \(21, 6\)"):
            nm.step(x, q_ref[:5], dq_ref)
        r = dq_ref.copy()
        r[2, 1] = np.inf
        with pytest.raises(InputError, match=r"dq_ref\[2, 1\] = inf"):
            nm.step(x, q_ref, r)
        assert nm._calls == 0  # nothing was sent
    with pytest.raises(InputError, match="mode"):
        AsyncNMPC(scenario, "rti", mode="later")


def test_hil_lockstep_with_async_nmpc_tracks_as_simulate(scenario, model):
    from hexapod.controller.simulate import simulate
    from hexapod.hil.report import run_scenario

    duration = 1.0
    sim = simulate(scenario, "rti", duration=duration).summary
    run = run_scenario(scenario, duration=duration, nmpc_worker=True, model=model)
    result, s = run.result, run.summary
    assert isinstance(run.loop.nmpc, AsyncNMPC) and s["nmpc_worker"] and not run.paths
    assert result.stop["normal_end"] and result.frames["lost"] == 0
    assert s["mpc_statuses"]["solved"] + s["mpc_statuses"]["inaccurate"] == s["mpc_steps"] > 0
    assert s["failures"] == s["fallbacks"] == 0
    # one NMPC interval of latency, compensated: within a factor of two of the simulation's errors
    assert s["rms_position_error"] <= 2 * sim["rms_position_error"] + 2e-5
    assert s["rms_orientation_error"] <= 2 * sim["rms_orientation_error"] + 2e-4
    for k in ("stroke", "eps", "alpha"):
        assert s["max_violation"][k] < 0
    assert len(result.log) == result.cycles
