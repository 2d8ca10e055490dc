"""The pieces of the real-time path that can be checked without a clock: the tabulated
reference against the scenario's own, the CAN log written later in the idle time against the one
written frame by frame, the plant's deferred step against the immediate one, and the options'
bad values. (How fast a real-time run is, is measured by benchmarks/bench_hil.py, not tested.)
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from hexapod.controller import Plant
from hexapod.controller.scenario import load_scenario
from hexapod.hil import HilInputError, HilSettings, run_hil
from hexapod.hil.bus import frame
from hexapod.hil.drive import DriveSimulator
from hexapod.hil.master import FrameLog
from hexapod.hil.realtime import TabulatedReference
from hexapod.models import load_machine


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
    with pytest.raises(HilInputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        run_hil(m, lambda th: None, HilSettings(), duration=0.1, plant=Plant(m), **kwargs)


def test_frame_is_a_message_and_copies_as_one():
    import copy

    msg = frame(0x203, b"\x0f\x00\x3f\xe2\x10\x00\xa0\x00")
    ref = can.Message(arbitration_id=0x203, data=b"\x0f\x00\x3f\xe2\x10\x00\xa0\x00", is_extended_id=False)
    assert msg.equals(ref) and str(msg) == str(ref)
    dup = copy.deepcopy(msg)
    assert dup.equals(msg) and dup.data is not msg.data
    assert msg.dlc == 8 and not msg.is_fd and not msg.is_remote_frame and not msg.is_extended_id
