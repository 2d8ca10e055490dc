"""The HIL loop over python-can's virtual bus: a clean run, the CAN log decoded independently
(struct, per the mapping documented in docs/hil.md -- not with hil's decoder), the fault matrix
with the required reactions, the NMPC loop against ``hexapod simulate``, and the command line.

Every run is lockstep (deterministic); the frames' timestamps are HIL time.
"""

from __future__ import annotations

import json
import math
import struct
import threading
from collections import defaultdict
from pathlib import Path

import can
import numpy as np
import pytest

from hexapod.cli.main import main
from hexapod.controller.sim import Plant
from hexapod.hil import HilSettings, eds_path, parse_fault, run_hil
from hexapod.hil.baseline import PoseLoop
from hexapod.models import Model, load_machine

DT = load_machine().drive_cycle  # s: every time below is derived from it
SCALE = 1e-7       # m per count (documented default)
RATED = 100.0      # N (0x6076 default): force unit = 0.1 N
NODES = (1, 2, 3, 4, 5, 6)


@pytest.fixture(autouse=True)
def no_leaked_buses_or_threads():
    """Every virtual bus is shut down and every thread a run started has ended."""
    from can.interfaces import virtual

    channels = set(virtual.channels)
    threads = set(threading.enumerate())
    yield
    leaked = set(virtual.channels) - channels
    assert not leaked, f"virtual bus channels left open: {leaked}"
    alive = [t for t in threading.enumerate() if t not in threads and t.is_alive()]
    assert not alive, f"threads left running: {alive}"


@pytest.fixture(scope="module")
def machine():
    return load_machine()


@pytest.fixture(scope="module")
def model(machine):
    return Model(machine)


def _moves(machine):
    h = machine.home
    q1 = h + np.array([0.03, -0.02, 0.015, np.radians(4), np.radians(-2), np.radians(3)])
    q2 = h + np.array([-0.03, 0.02, -0.02, np.radians(-3), np.radians(3), np.radians(-2)])
    return [(0.0, h), (0.05, q1), (0.25, q2), (0.45, h)]


VENDOR = HilSettings(pdo_mapping="vendor", max_bus_load=1.5, wire=False, drive_eds=str(eds_path()))
"""The project's own drive and its vendor mapping (SYNC counter echo 0x2001 in two TPDOs), forced past the bus load limit
on python-can's virtual bus without the wire model, which carries it: a real bus would not
(102 % at 2 ms; on the wire model it stops within a few cycles, tests/test_hil_wire.py)."""


def _run(machine, model, tmp_path, faults=(), duration=0.7, settings=None):
    log_path = tmp_path / "can.log"
    writer = can.Logger(str(log_path))
    plant = Plant(machine)
    try:
        result = run_hil(machine, lambda th: PoseLoop(model, th, _moves(machine)), settings or HilSettings(),
                         duration=duration, plant=plant, faults=[parse_fault(f) for f in faults], can_writer=writer)
    finally:
        writer.stop()
    return result, _decode(log_path, (settings or HilSettings()).pdo_mapping)


def _decode(path: Path, mapping: str = "csp-ff") -> dict:
    """The cyclic frames of a candump log by COB-ID, decoded with struct as documented. TPDO1:
    (t, statusword, position, counter, bytes) with counter the echoed one (vendor) or None;
    ``torque``: (t, torque units) from TPDO2 (vendor) or TPDO1 (csp-ff)."""
    out = {"sync": [], "rpdo": defaultdict(list), "tpdo1": defaultdict(list), "tpdo2": defaultdict(list),
           "torque": defaultdict(list), "emcy": defaultdict(list), "hb": defaultdict(list), "sent_after": [], "all": []}
    rpdo = "<Hi" if mapping == "csp" else "<Hih"
    for msg in can.LogReader(str(path)):
        cob, data, t = msg.arbitration_id, bytes(msg.data), msg.timestamp
        out["all"].append((t, cob, data, msg.is_rx))
        if t < 0:
            continue  # set-up
        if cob == 0x080:
            out["sync"].append((t, data[0]))
        elif 0x201 <= cob <= 0x27F:
            cw, target, *ff = struct.unpack(rpdo, data)
            out["rpdo"][cob - 0x200].append((t, cw, target, ff[0] if ff else 0))
        elif 0x181 <= cob <= 0x1FF:
            if mapping == "vendor":
                sw, pos, ctr = struct.unpack("<HiB", data)
            else:
                sw, pos, *tq = struct.unpack("<Hih" if mapping == "csp-ff" else "<Hi", data)
                ctr = None
                if tq:
                    out["torque"][cob - 0x180].append((t, tq[0]))
            out["tpdo1"][cob - 0x180].append((t, sw, pos, ctr, data))
        elif 0x281 <= cob <= 0x2FF:
            vel, tq, ctr = struct.unpack("<ihB", data)
            out["tpdo2"][cob - 0x280].append((t, vel, tq, ctr))
            out["torque"][cob - 0x280].append((t, tq))
        elif 0x081 <= cob <= 0x0FF:
            code, reg, ms, _ = struct.unpack("<HBIB", data)
            out["emcy"][cob - 0x80].append((t, code, reg, ms))
        elif 0x701 <= cob <= 0x77F:
            out["hb"][cob - 0x700].append((t, data[0]))
    return out


def _per_cycle_feedback(dec) -> list[dict]:
    """For each SYNC: the TPDOs (node -> counter) received before the next SYNC (without an echoed
    counter: the SYNC's)."""
    syncs = dec["sync"]
    cycles = []
    for i, (t, ctr) in enumerate(syncs):
        t_next = syncs[i + 1][0] if i + 1 < len(syncs) else np.inf
        got = defaultdict(list)
        for kind in ("tpdo1", "tpdo2"):
            for node, frames in dec[kind].items():
                for f in frames:
                    if t <= f[0] < t_next:
                        echo = f[-2] if kind == "tpdo1" else f[-1]
                        got[(kind, node)].append(ctr if echo is None else echo)
        cycles.append({"t": t, "counter": ctr, "got": got})
    return cycles


def _check_limits(result, machine, dec):
    """Never a target outside the stroke, never a setpoint step beyond the jerk limit."""
    lim = machine.limits
    th = result.setpoints["theta"]
    assert th.min() >= lim.stroke_min and th.max() <= lim.stroke_max
    jerk = np.abs(np.diff(th, n=3, axis=0)) / DT**3
    assert jerk.max() <= lim.jerk * (1 + 1e-6)
    vel = np.abs(np.diff(th, axis=0)) / DT
    assert vel.max() <= lim.velocity * (1 + 1e-6)
    for node, frames in dec["rpdo"].items():
        c = np.array([f[2] for f in frames], dtype=float)
        assert c.min() * SCALE >= lim.stroke_min - 1e-12 and c.max() * SCALE <= lim.stroke_max + 1e-12
        # counts are round(theta / scale): the third difference of the rounding errors is at most
        # 8 * 0.5 counts, so |d3 counts| <= jerk dt^3 / scale + 4
        if len(c) > 3:
            assert np.abs(np.diff(c, n=3)).max() <= lim.jerk * DT**3 / SCALE + 4 + 1e-9
    targets = result.plant["target"]
    assert targets.min() >= lim.stroke_min - 1e-12 and targets.max() <= lim.stroke_max + 1e-12


def _events(result, kind, source="master"):
    return [e for e in result.events if e.kind == kind and e.source == source]


# ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("settings", [HilSettings(), VENDOR], ids=["csp-ff", "vendor"])
def test_clean_run_every_sync_answered_and_log_decodes(machine, model, tmp_path, settings):
    result, dec = _run(machine, model, tmp_path, settings=settings)
    kinds = ("tpdo1", "tpdo2") if settings.pdo_mapping == "vendor" else ("tpdo1",)
    assert not dec["tpdo2"] or settings.pdo_mapping == "vendor"  # the unused TPDO2 was disabled
    assert result.stop["normal_end"] and result.stop["bridged_cycles"] == 0
    assert result.frames["lost"] == 0 and result.frames["late"] == 0
    # every SYNC answered by both TPDOs of all six drives, with the SYNC's counter, before the next SYNC
    cycles = _per_cycle_feedback(dec)
    assert len(cycles) == result.cycles
    for i, c in enumerate(cycles):
        assert c["counter"] == i % 240 + 1
        for node in NODES:
            assert all(c["got"][(kind, node)] == [c["counter"]] for kind in kinds)
    # drives in OPERATION ENABLED (statusword & 0x6F == 0x27) until the end of run, then SWITCHED ON
    stop_t = result.stop["at_rest"]
    for node in NODES:
        sws = [(t, sw) for t, sw, *_ in dec["tpdo1"][node]]
        assert all(sw & 0x6F == 0x27 for t, sw in sws if t <= stop_t)
        assert sws[-1][1] & 0x6F == 0x23
    # the reported positions are the plant's, quantised (no encoder noise in the default plant)
    theta = result.plant["theta"]
    force = result.plant["force"]
    for leg, node in enumerate(NODES):
        pos = np.array([p for _, _, p, _, _ in dec["tpdo1"][node]], dtype=float) * SCALE
        np.testing.assert_allclose(pos, theta[: len(pos), leg], atol=SCALE / 2 + 1e-12)
        tq = np.array([q for _, q in dec["torque"][node]], dtype=float) * RATED / 1000
        np.testing.assert_allclose(tq[1:], force[: len(tq) - 1, leg], atol=0.05 + 1e-9)
    # NMT start, heartbeats every 10 ms from every node and from the master (127)
    assert any(cob == 0x000 and data == b"\x01\x00" for _, cob, data, _ in dec["all"])
    for node in (*NODES, 127):
        ts = np.array([t for t, state in dec["hb"][node] if state == 0x05])
        assert len(ts) >= round(result.cycles * DT / 0.010) - 1 and np.allclose(np.diff(ts), 0.010, atol=2e-5)
    _check_limits(result, machine, dec)
    # tracking: the platform ends where the last move went, and never far from the reference
    np.testing.assert_allclose(result.plant["q"][-1], machine.home, atol=5e-5)
    assert not _events(result, "feedback_gap") and not _events(result, "emcy")


BURST = math.ceil(0.005 / DT - 1e-9)
"""A 5 ms burst, in cycles (5 at 1 ms, 3 at 2 ms)."""


@pytest.mark.parametrize("spec", ["loss:rate=0.05", f"burst:at=0.2,cycles={BURST}"])
def test_short_gaps_are_bridged(machine, model, tmp_path, spec):
    result, dec = _run(machine, model, tmp_path, [spec])
    assert result.stop["normal_end"], result.stop
    gaps = _events(result, "feedback_gap")
    assert gaps and all(e.reaction.startswith("bridged") for e in gaps)
    assert result.stop["bridged_cycles"] > 0
    # the master's lost count is what the log shows: TPDOs missing from their cycle
    missing = 0
    kinds = [kind for kind in ("tpdo1", "tpdo2") if dec[kind]]
    for c in _per_cycle_feedback(dec):
        for node in NODES:
            for kind in kinds:
                missing += c["counter"] not in c["got"][(kind, node)]
    assert result.frames["lost"] == missing > 0
    if spec.startswith("burst"):
        assert {e.node for e in gaps} == set(NODES) and all(e.time == pytest.approx(0.2) for e in gaps)
        assert all(f"bridged {BURST} cycle" in e.reaction for e in gaps)
    _check_limits(result, machine, dec)
    np.testing.assert_allclose(result.plant["q"][-1], machine.home, atol=1e-4)


def _stopped(result, reason_part, t_stop):
    assert not result.stop["normal_end"] and reason_part in result.stop["reason"]
    assert result.stop["time"] == pytest.approx(t_stop, abs=1e-9)
    assert result.stop["at_rest"] is not None
    # at rest: the commanded stream ends still
    assert np.max(np.abs(result.setpoints["dtheta"][-1])) <= 1e-9


# late and stale feedback are told from fresh by the echoed SYNC counter (vendor mapping); with
# the CiA 402 mappings a frame received after the SYNC is this cycle's, as on a real bus
@pytest.mark.parametrize("spec, settings", [("burst:at=0.2,cycles=20", HilSettings()), ("delay:cycles=2,at=0.2", VENDOR),
                                            ("stale:node=4,at=0.2", VENDOR)], ids=["burst", "delay", "stale"])
def test_long_gaps_stop_all_drives(machine, model, tmp_path, spec, settings):
    result, dec = _run(machine, model, tmp_path, [spec], settings=settings)
    # no fresh feedback from the cycle at 0.2 s on: the gap counter passes max_gap = 10 ten cycles later
    t_stop = 0.2 + 10 * DT
    _stopped(result, "no fresh feedback", t_stop)
    assert _events(result, "feedback_gap_limit")
    if spec.startswith("delay"):
        late = _events(result, "late_feedback")
        assert {e.node for e in late} == set(NODES) and all(e.time == pytest.approx(0.2 + 2 * DT) for e in late)
        # in the log: from two cycles after 0.2 s on each TPDO carries the counter of two SYNCs before
        by_t = {round(t, 6): ctr for t, ctr in dec["sync"]}
        for t, _, _, ctr, _ in dec["tpdo1"][3]:
            if 0.2 + 2 * DT - 1e-9 <= t < t_stop:
                assert ctr == by_t[round((np.floor(t / DT + 1e-6) - 2) * DT, 6)]
    if spec.startswith("stale"):
        assert [e.time for e in _events(result, "stale_feedback") if e.node == 4][0] == pytest.approx(0.2)
        frames = [d for t, *_, d in dec["tpdo1"][4] if t >= 0.2]
        assert len(frames) > 10 and len(set(frames)) == 1  # the very same bytes, again and again
    _check_limits(result, machine, dec)


def test_heartbeat_loss_stops_all_drives(machine, model, tmp_path):
    result, dec = _run(machine, model, tmp_path, ["heartbeat:node=3,at=0.2"])
    # node 3's last heartbeat is sent at 0.190; the master reads it in that cycle or, the lowest
    # priority on the wire, after the TPDOs, in the next; not heard for more than 50 ms from then
    # first in the cycle after
    last = max(t for t, _ in dec["hb"][3])  # + 1 us per frame of the cycle
    assert 0.190 - 1e-9 <= last < 0.190 + DT + 1e-4
    t_lost = round((round((round(last / DT) * DT + 0.050) / DT) + 1) * DT, 6)
    ev = _events(result, "heartbeat_timeout")
    assert [(e.node, round(e.time, 6)) for e in ev] == [(3, t_lost)]
    _stopped(result, "heartbeat of node 3", t_lost)
    # after rest the master commands quick stop (controlword 0x0002) to every drive; they report QUICK STOP ACTIVE
    rest = result.stop["at_rest"]
    for node in NODES:
        after = [cw for t, cw, _, _ in dec["rpdo"][node] if t > rest + 1e-9]
        assert after and all(cw == 0x0002 for cw in after)
        assert dec["tpdo1"][node][-1][1] & 0x6F == 0x07
    _check_limits(result, machine, dec)


def test_drive_fault_emcy_and_controlled_stop(machine, model, tmp_path):
    result, dec = _run(machine, model, tmp_path, ["drive-fault:node=5,at=0.2"])
    emcy = dec["emcy"][5]
    assert emcy and emcy[0][1] == 0x2310 and emcy[0][0] == pytest.approx(0.2, abs=1e-4) and emcy[0][3] == 200
    assert [e.time for e in _events(result, "emcy") if e.node == 5][0] == pytest.approx(0.2)
    _stopped(result, "node 5", 0.2)
    assert dec["tpdo1"][5][-1][1] & 0x4F == 0x08  # FAULT (after its own quick-stop ramp)
    for node in (1, 2, 3, 4, 6):
        assert dec["tpdo1"][node][-1][1] & 0x6F == 0x07  # QUICK STOP ACTIVE
    _check_limits(result, machine, dec)


def test_spike_is_rejected_by_the_estimator(machine, model, tmp_path):
    result, dec = _run(machine, model, tmp_path, ["spike:node=2,at=0.2,counts=50000"])
    k = round(0.2 / DT)
    t, sw, pos, ctr, _ = dec["tpdo1"][2][k]
    assert t == pytest.approx(0.2, abs=1e-4) and pos * SCALE - result.plant["theta"][k, 1] == pytest.approx(50000 * SCALE, abs=SCALE)
    rejected = _events(result, "measurement_rejected")
    assert [round(e.time, 6) for e in rejected] == [0.2]
    assert [e.node for e in _events(result, "implausible_position")] == [2]
    assert result.stop["normal_end"]
    _check_limits(result, machine, dec)


def test_bus_off_master_silent_drives_stop_themselves(machine, model, tmp_path):
    result, dec = _run(machine, model, tmp_path, ["bus-off:at=0.2"])
    assert not [1 for t, cob, data, rx in dec["all"] if t >= 0.2 - 1e-9 and not rx]  # nothing sent after bus-off
    assert [e.time for e in _events(result, "bus_off")] == [pytest.approx(0.2)]
    # the drives fault on the missing setpoints (RPDO deadline 0x1400:05 = 10 cycles: in the 11th cycle without one)
    # and on the master's heartbeat, and stop on their own jerk-limited ramp. The master's last
    # heartbeat goes out at 0.190 behind the SYNC; on the wire it loses the arbitration to the
    # drives' TPDOs of that SYNC, so the drives take it in at their next SYNC, 0.190 + DT, and find
    # it older than 50 ms first in the cycle after 0.240 + DT
    heard = 0.190 + DT
    t_setpoint, t_heartbeat = 0.2 + 11 * DT, (round((heard + 0.050) / DT) + 1) * DT
    faults = _events(result, "drive_fault", source="drive")
    assert {e.node for e in faults if "0x8250" in e.detail and e.time == pytest.approx(t_setpoint)} == set(NODES)
    assert {e.node for e in faults if "0x8130" in e.detail and e.time == pytest.approx(t_heartbeat)} == set(NODES)
    assert np.all(result.plant["state"][-1] == 7)  # FAULT
    target = result.plant["target"]
    t = result.plant["t"]
    ramp = target[(t >= t_setpoint - 1e-9)]
    assert np.abs(np.diff(ramp, n=3, axis=0)).max() / DT**3 <= machine.limits.jerk * (1 + 1e-6)
    assert np.abs(np.diff(target[-20:], axis=0)).max() == 0.0  # at rest, braked
    _check_limits(result, machine, dec)


def test_nmpc_loop_tracks_as_in_simulation(tmp_path):
    """hexapod hil on the figure8 scenario (ControlLoop, RTI) against hexapod simulate."""
    from hexapod.controller.scenario import load_scenario
    from hexapod.controller.simulate import simulate

    duration = 1.0
    sim = simulate(load_scenario("figure8"), "rti", duration=duration).summary
    code = main(["hil", "figure8", "--duration", str(duration), "--out", str(tmp_path / "hil"), "--can-log", "can.asc"])
    assert code == 0
    s = json.loads((tmp_path / "hil" / "summary.json").read_text())
    for key in ("cycles", "frames", "events", "timing", "max_violation", "rms_position_error", "max_orientation_error"):
        assert key in s
    assert s["frames"]["lost"] == 0 and s["stop"]["normal_end"]
    for key in ("period_mean", "period_min", "period_max", "jitter_p99", "deadline_misses"):
        assert key in s["timing"]
    # the same loop over CAN: one cycle more latency (setpoints and feed-forward act at the next
    # SYNC, 2 ms later, which the NMPC does not model), so position and orientation within a
    # factor of two of the simulation's errors (the setpoint stream restarting the actuators that
    # the latency puts out of reach keeps the stream on the plan); the constraint margins nearly
    # the same
    assert s["rms_position_error"] <= 2 * sim["rms_position_error"] + 2e-5
    assert s["rms_orientation_error"] <= 2 * sim["rms_orientation_error"] + math.radians(0.005)
    for k in ("stroke", "eps", "alpha"):
        assert s["max_violation"][k] < 0
        assert abs(s["max_violation"][k] - sim["max_violation"][k]) < 0.01 * abs(sim["max_violation"][k]) + 1e-4
    msgs = list(can.LogReader(str(tmp_path / "hil" / "can.asc")))
    assert sum(1 for m in msgs if m.arbitration_id == 0x080 and m.timestamp >= 0) == s["cycles"]
    header = (tmp_path / "hil" / "loop.csv").read_text().splitlines()[0].split(",")
    from hexapod.controller.loop import LOG_COLUMNS

    assert header == list(LOG_COLUMNS)
    assert (tmp_path / "hil" / "hil.png").stat().st_size > 0


def test_cli_nmpc_worker_lockstep(tmp_path):
    """--nmpc-worker: the NMPC in a worker process; the run completes inside every limit and
    tracks figure8 as the in-process loop does within a factor of two (one interval of latency)."""
    out = tmp_path / "hilw"
    assert main(["hil", "figure8", "--duration", "0.6", "--nmpc-worker", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["nmpc_worker"] is True and s["stop"]["normal_end"]
    assert all(s["max_violation"][k] < 0 for k in ("stroke", "eps", "alpha"))
    assert s["rms_position_error"] < 0.2e-3
    assert s["failures"] == 0


@pytest.mark.parametrize("flags, expected", [
    ([], False), (["--realtime"], True), (["--realtime", "--no-nmpc-worker"], False),
    (["--nmpc-worker"], True), (["--no-nmpc-worker"], False),
])
def test_cli_nmpc_worker_defaults_to_real_time_only(flags, expected):
    """The worker is the default in real time (in process the NMPC cycle overruns the drive
    cycle), not in lockstep; either can be asked for."""
    from hexapod.cli.hil import nmpc_worker
    from hexapod.cli.main import build_parser

    args = build_parser().parse_args(["hil", "figure8", *flags, "--out", "x"])
    assert nmpc_worker(args) is expected


@pytest.mark.parametrize("argv, message", [
    (["--fault", "loss:rate=2"], "--fault 'loss:rate=2': rate = 2.0: expected > 0 and <= 1"),
    (["--interface", "nosuchbus"], "hil.interface = 'nosuchbus': unknown python-can interface"),
    (["--node-ids", "1", "2", "3", "4", "5", "5"], "hil.node_ids[5] = 5: node id used twice"),
    (["--fault", "spike:node=7,at=1,counts=5"], "node = 7: expected one of the drives' node ids"),
    (["--can-log", "frames.txt"], "--can-log 'frames.txt'"),
])
def test_cli_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    assert main(["hil", "figure8", "--duration", "0.5", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_frame_loss_on_one_drive_stops_within_50_ms_inside_the_limits(machine, model, tmp_path):
    # 40 % of node 3's frames lost from 0.2 s: gaps of a cycle or two, each short enough to bridge
    result, dec = _run(machine, model, tmp_path, ["loss:node=3,rate=0.4,at=0.2,duration=0.5"])
    loss = _events(result, "frame_loss")
    assert [e.node for e in loss] == [3] and not result.stop["normal_end"] and "frame loss from node 3" in result.stop["reason"]
    assert 0.2 <= result.stop["time"] <= 0.2 + 0.050 + 1e-9
    assert not _events(result, "feedback_gap_limit")  # no single gap was long enough
    _check_limits(result, machine, dec)
    # the platform inside every limit of a pose throughout (the model's own analysis of each pose)
    from hexapod.models.limits import pose_violations

    assert not any(pose_violations(model.num.analysis(result.plant["q"]), machine.limits, model.sigma))
    # after the stop request, every actuator within its speed and acceleration limits
    th, t = result.plant["theta"], result.plant["t"]
    after = t >= result.stop["time"] - 1e-9
    assert np.abs(np.diff(th[after], axis=0)).max() / DT <= machine.limits.velocity
    assert np.abs(np.diff(th[after], n=2, axis=0)).max() / DT**2 <= machine.limits.acceleration


def test_normal_end_disables_only_once_the_platform_is_at_rest(machine, model, tmp_path):
    # the run ends at 0.3 s in the middle of a move: the setpoints stop jerk-limited, the plant lags
    result, dec = _run(machine, model, tmp_path, duration=0.3)
    assert result.stop["normal_end"]
    # the first disable operation (controlword 0x0007) in the log, and the plant just before it
    t_disable = min(t for node in NODES for t, cw, _, _ in dec["rpdo"][node] if cw == 0x0007)
    assert t_disable >= result.stop["at_rest"] - 1e-9
    th, t = result.plant["theta"], result.plant["t"]
    k = int(np.searchsorted(t, t_disable - 1e-9))
    speeds = np.abs(np.diff(th[k - 6:k], axis=0)) / DT  # the five cycles before
    assert speeds.max() < 1e-3 + SCALE / DT  # rest_velocity, plus one count per cycle of quantisation


def test_the_stop_at_full_speed_keeps_the_mechanism_inside_the_acceleration_limit():
    # figure8_fast ends at 1.1 s in full-speed motion: the controlled stop to rest, judged on the
    # simulated mechanism (finite differences of the true slider positions), not the setpoints
    from hexapod.controller.scenario import load_scenario
    from hexapod.hil.report import run_scenario

    sc = load_scenario("figure8_fast")
    lim, dt = sc.machine.limits, sc.machine.drive_cycle
    run = run_scenario(sc, duration=1.1)
    th, t = run.result.plant["theta"], run.result.plant["t"]
    after = t >= 1.1 - 1e-9
    v = np.abs(np.diff(th[after], axis=0)) / dt
    assert run.result.stop["normal_end"] and v[0].max() >= 0.6 * lim.velocity  # a stop from speed
    assert v.max() <= lim.velocity
    assert np.abs(np.diff(th[after], n=2, axis=0)).max() / dt**2 <= lim.acceleration
    before = np.flatnonzero(t[after][1:] < run.result.stop["disabled"] - 1e-9)[-2:]
    assert v[before].max() <= 1e-3  # at rest (1 mm/s) when the drives were disabled
