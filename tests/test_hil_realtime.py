"""The pieces of the real-time path that can be checked without a clock: the tabulated
reference against the scenario's own, the CAN log written later in the idle time against the one
written frame by frame, the plant's deferred step against the immediate one, the controller's
NMPC work spread over neighbouring cycles (``ControlLoop(spread=True)``) against the limits and
against the loop that does it all in the NMPC cycle, and the options' bad values. (How fast a
real-time run is, is measured by benchmarks/bench_hil.py, not tested.)
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from hexapod.controller.sim import Plant
from hexapod.controller.async_nmpc import AsyncNMPC
from hexapod.controller.simulate import simulate
from hexapod.controller.loop import LOG_COLUMNS, ControlLoop
from hexapod.controller.scenario import TabulatedReference, load_scenario
from hexapod.hil import HilSettings, run_hil
from hexapod.hil.bus import frame
from hexapod.hil.drive import DriveSimulator
from hexapod.hil.master import FrameLog
from hexapod.models import Model, load_machine
from hexapod.models.exceptions import InputError


def test_tabulated_reference_is_the_reference():
    sc = load_scenario("figure8")
    tab = TabulatedReference(sc.reference, 1e-3, chunk=250)
    for t0 in (0.0, 0.001, 0.237, 0.999, 1.5, 9.99):  # chunks of 0.25 s: the NMPC stages cross them
        ts = t0 + 0.01 * np.arange(21)
        q, dq = sc.reference(ts)
        q_t, dq_t = tab(ts)
        np.testing.assert_allclose(q_t, q, rtol=0, atol=1e-14)
        np.testing.assert_allclose(dq_t, dq, rtol=0, atol=1e-14)
    q, dq = sc.reference(0.5)
    np.testing.assert_allclose(tab(0.5)[0], q, rtol=0, atol=1e-14)
    assert tab.direct == 0
    tab(np.array([0.0005, 0.0015]))  # off the grid: evaluated directly
    tab(np.array([-0.01, 0.0]))
    assert tab.direct == 2
    assert tab.kind == sc.reference.kind


def test_deferred_can_log_is_the_same_file(tmp_path):
    frames = [(k * 1e-3, frame(0x080, bytes([k % 240 + 1]))) for k in range(50)]
    frames += [(k * 1e-3, frame(0x181 + k % 6, bytes([k, 0, 1, 2, 3, 4, 5]))) for k in range(50)]
    frames.sort(key=lambda f: f[0])
    texts = []
    for deferred in (False, True):
        path = tmp_path / f"{deferred}.log"
        writer = can.Logger(str(path))
        log = FrameLog(writer)
        log.start_cyclic()
        if deferred:
            log.defer()
        last = None
        for t, msg in frames:
            if t != last:
                log.set_time(t)
                last = t
                if deferred:
                    log.flush(until=0.0)  # a cycle with no idle time left: at most one batch of eight
            log.log(frame(msg.arbitration_id, bytes(msg.data)), rx=True)
        log.flush()
        writer.stop()
        texts.append(path.read_text())
    assert texts[0] == texts[1] and texts[0].count("\n") == len(frames)


def test_deferred_plant_step_is_the_same_motion():
    m = load_machine()
    traces = []
    for defer in (False, True):
        bus = can.Bus(interface="virtual", channel=f"defer-{defer}")
        try:
            sim = DriveSimulator(m, HilSettings(), bus, plant=Plant(m))
            for _ in range(5):
                sim.tick(defer_plant=defer)
            sim.advance_plant()
            traces.append((np.array(sim.history["q"]), sim.plant.q))
        finally:
            bus.shutdown()
    np.testing.assert_array_equal(traces[0][0], traces[1][0])
    np.testing.assert_array_equal(traces[0][1], traces[1][1])


@pytest.mark.parametrize("kwargs, message", [
    ({"cpu": 4096}, "cpu = 4096: expected one of the cores"),
    ({"rt_priority": 50}, "rt_priority = 50: expected 1..99, real time only"),
    ({"rt_priority": 0, "realtime": True}, "rt_priority = 0"),
    ({"switch_interval": 0.0}, "switch_interval = 0.0 s"),
])
def test_bad_realtime_options(kwargs, message):
    m = load_machine()
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        run_hil(m, lambda th: None, HilSettings(), duration=0.1, plant=Plant(m), **kwargs)


def test_frame_is_a_message_and_copies_as_one():
    import copy

    msg = frame(0x203, b"\x0f\x00\x3f\xe2\x10\x00\xa0\x00")
    ref = can.Message(arbitration_id=0x203, data=b"\x0f\x00\x3f\xe2\x10\x00\xa0\x00", is_extended_id=False)
    assert msg.equals(ref) and str(msg) == str(ref)
    dup = copy.deepcopy(msg)
    assert dup.equals(msg) and dup.data is not msg.data
    assert msg.dlc == 8 and not msg.is_fd and not msg.is_remote_frame and not msg.is_extended_id


def _closed_loop(sc, model, spread, nmpc=None, duration=0.6, on_cycle=None):
    """The controller on the simulated machine as ``hexapod simulate`` runs it (``simulate``
    with this loop), recording the setpoints it commands; the plant's pose and the reference are
    the log's."""
    m = sc.machine
    q0, _ = sc.reference(0.0)
    theta0 = Plant(m, sc.plant, rng=np.random.default_rng(sc.seed), q0=q0).measure()  # simulate's first reading
    loop = ControlLoop(model, sc, "rti", theta0=theta0, nmpc=nmpc, spread=spread)
    theta_sp, dtheta_sp = [], []

    def record(k, n, cmd):
        if on_cycle is not None:
            on_cycle(k, loop, cmd)
        theta_sp.append(cmd.theta)
        dtheta_sp.append(cmd.dtheta)

    log = simulate(sc, "rti", duration=duration, loop=loop, on_cycle=record).log
    c = LOG_COLUMNS.index
    return loop, np.array(theta_sp), np.array(dtheta_sp), log[:, c("x"):c("x") + 6], log[:, c("ref_x"):c("ref_x") + 6]


@pytest.fixture(scope="module")
def figure8():
    sc = load_scenario("figure8")
    return sc, Model(sc.machine)


@pytest.mark.parametrize("nmpc", ["in process", "worker"])
def test_spread_nmpc_work_stays_in_the_limits_and_tracks_as_unspread(figure8, nmpc):
    """spread=True against spread=False on a short figure8 closed loop. The NMPC in process:
    the references a cycle early and the re-target a cycle late. In a worker (lockstep, so
    that both runs are deterministic): also the answer taken two cycles early and the request
    sent two cycles late, which must not change a single plan."""
    sc, model = figure8
    m = sc.machine
    lim, dt = m.limits, m.drive_cycle
    runs = {}
    for spread in (False, True):
        seen = []

        def watch(k, loop, cmd):
            if spread and nmpc == "worker" and k < 40:
                # the request of the NMPC step at k is kept for two cycles, then sent
                seen.append((k % loop.ratio, loop.nmpc.request_pending))

        if nmpc == "worker":
            with AsyncNMPC(sc, "rti", mode="lockstep", model=model) as nm:
                runs[spread] = _closed_loop(sc, model, spread, nmpc=nm, on_cycle=watch)
                assert nm.failures == nm.fallbacks == nm.late == nm.skipped == 0
        else:
            runs[spread] = _closed_loop(sc, model, spread, on_cycle=watch)
        if seen:
            assert all(pending == (phase in (0, 1)) for phase, pending in seen[10:]), seen
    loop, theta_sp, dtheta_sp, pose, ref = runs[True]
    assert loop.spread and not runs[False][0].spread
    assert loop.mpc_steps == runs[False][0].mpc_steps == len(theta_sp) // loop.ratio
    assert loop.statuses["solved"] + loop.statuses["inaccurate"] == loop.mpc_steps and not loop.stopping
    # the setpoints themselves, independently of ruckig: inside the stroke, the velocity limit,
    # and the jerk limit (the third difference of positions sampled every dt is a weighted mean
    # of the jerk over 3 dt, so it is bounded by the largest jerk)
    assert np.all(np.isfinite(theta_sp)) and np.all(np.isfinite(dtheta_sp))
    assert theta_sp.min() >= lim.stroke_min and theta_sp.max() <= lim.stroke_max
    assert np.abs(dtheta_sp).max() <= lim.velocity * (1 + 1e-9)
    assert np.abs(np.diff(theta_sp, n=3, axis=0)).max() / dt**3 <= lim.jerk * (1 + 1e-6)
    # tracking: spreading delays the re-target by one drive cycle (the target still arrives when
    # due): the NMPC cycle's setpoint carries on past the previous target for that cycle and the
    # profile to the next starts from there, so the pose may differ from the unspread loop's by
    # what the reference moves in two cycles, and the rms tracking error by what it moves in one
    _, dq_ref = sc.reference(dt * np.arange(len(pose)))
    v_cycle = np.linalg.norm(dq_ref[:, :3], axis=1).max() * dt  # m per cycle
    w_cycle = np.linalg.norm(dq_ref[:, 3:], axis=1).max() * dt  # rad per cycle
    pose0, ref0 = runs[False][3], runs[False][4]
    np.testing.assert_array_equal(ref, ref0)
    assert np.linalg.norm(pose[:, :3] - pose0[:, :3], axis=1).max() <= 2 * v_cycle
    assert np.linalg.norm(pose[:, 3:] - pose0[:, 3:], axis=1).max() <= 2 * w_cycle

    def rms(p):
        return float(np.sqrt(np.mean(np.sum((p[:, :3] - ref[:, :3]) ** 2, axis=1))))

    assert abs(rms(pose) - rms(pose0)) <= v_cycle


def test_spread_false_is_the_default_and_bad_spread_is_refused(figure8):
    sc, model = figure8
    th0 = np.full(6, 0.1)
    assert ControlLoop(model, sc, "rti", theta0=th0).spread is False
    with pytest.raises(InputError, match="spread = 'yes': expected True or False"):
        ControlLoop(model, sc, "rti", theta0=th0, spread="yes")
