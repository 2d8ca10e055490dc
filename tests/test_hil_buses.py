"""Several buses end to end: the CAN log split per bus against what each bus carried (a listener
of its own on each bus), bus-off of one bus of two at speed (the drives on it lost, the others
stopped inside their limits, exit 1 with the logs), and a short real-time run on two buses with
every frame accounted for (its timing is benchmarks/bench_hil.py's, not tested here)."""

from __future__ import annotations

import collections
import itertools
import json
import struct

import can
import numpy as np
import pytest

from hexapod.cli.main import main
from tests import reference_numpy as rn
from tests.conftest import REF
from hexapod.controller.scenario import load_scenario
from hexapod.hil import HilSettings
from hexapod.hil.report import run_scenario
from hexapod.hil.wire import WireBus
from hexapod.models import Model

_names = itertools.count()


def _channels(tag: str) -> list[str]:
    n = next(_names)
    return [f"test-buses-{tag}-{n}-a", f"test-buses-{tag}-{n}-b"]


def _key(msg: can.Message) -> tuple:
    return (msg.arbitration_id, bytes(msg.data), bool(msg.is_remote_frame))


def _split(path) -> dict:
    """The frames of a CAN log by channel, read back with python-can's reader."""
    out = collections.defaultdict(list)
    for msg in can.LogReader(str(path)):
        out[msg.channel].append(msg)
    return out


@pytest.mark.parametrize("suffix, names", [(".log", ("can0", "can1")), (".asc", (0, 1)), (".blf", (0, 1))])
def test_two_bus_log_holds_each_frame_with_its_bus(tmp_path, suffix, names):
    # lockstep on the wire model, two buses of three drives at the machine's 2 ms; a listener of
    # its own on each wire gets every frame that bus carried (set-up included), in order
    channels = _channels(suffix[1:])
    settings = HilSettings(buses=2, channels=channels)
    taps = [WireBus(c, settings.bitrate, settings.tx_queue) for c in channels]
    try:
        sc = load_scenario("figure8")
        run = run_scenario(sc, settings, duration=0.1, out=tmp_path / "out", can_log=f"can{suffix}")
        heard = [list(iter(lambda tap=tap: tap.recv(0.0), None)) for tap in taps]
    finally:
        for tap in taps:
            tap.shutdown()
    assert run.summary["stop"]["normal_end"]
    logged = _split(tmp_path / "out" / f"can{suffix}")
    assert sorted(logged, key=str) == list(names)
    for name, carried, nodes in zip(names, heard, ((1, 2, 3), (4, 5, 6))):
        frames = logged[name]
        # the same frames, each identifier's in the same order (the log has the master's order of
        # sending and reading, the wire its order of carrying)
        assert collections.Counter(map(_key, frames)) == collections.Counter(map(_key, carried))
        for cob in {m.arbitration_id for m in carried}:
            assert [_key(m) for m in frames if m.arbitration_id == cob] == [_key(m) for m in carried if m.arbitration_id == cob]
        # each bus its own SYNC every cycle, its own NMT commands, and only its drives' frames
        ids = collections.Counter(m.arbitration_id for m in frames)
        assert ids[0x080] == run.result.cycles + 0  # one SYNC per cycle on each bus
        node_frames = {m.arbitration_id & 0x7F for m in frames if m.arbitration_id not in (0x000, 0x080, 0x77F)}
        assert node_frames == set(nodes)
        # the set-up's SDO requests (0x600 + node) and the NMT reset, start and pre-operational
        assert {m.arbitration_id - 0x600 for m in frames if 0x600 < m.arbitration_id < 0x680} == set(nodes)
        assert [m.data[0] for m in frames if m.arbitration_id == 0x000 and m.data[1] == 0] == [0x82, 0x01, 0x80]
        rx = [m for m in frames if m.is_rx]
        assert rx and all((m.arbitration_id & 0x7F) in nodes for m in rx)


def test_bus_off_of_one_bus_at_speed_stops_the_others_inside_their_limits(tmp_path, capsys, monkeypatch):
    # figure8_fast at full speed (its ramp-in ends at 1.0 s), two buses of three drives at 1 ms:
    # bus 2's controller goes bus-off at 1.5 s
    import hexapod.hil.report as report

    runs = []

    def keep(*args, **kwargs):
        runs.append(report_run(*args, **kwargs))
        return runs[-1]

    report_run = report.run_scenario
    monkeypatch.setattr(report, "run_scenario", keep)
    out = tmp_path / "out"
    code = main(["hil", "figure8_fast", "--machine", str(_machine_file(tmp_path)), "--buses", "2", "--duration", "1.6",
                 "--fault", "bus-off:at=1.5,bus=2", "--out", str(out)])
    printed = capsys.readouterr()
    assert code == 1 and "STOPPED at t = 1.500 s: bus failure on bus 2 of 2 (nodes 4, 5, 6)" in printed.out, printed.out + printed.err
    assert {"can.log", "loop.csv", "summary.json"} <= {p.name for p in out.iterdir()}
    (run,) = runs
    settings, dt = run.result.settings, 0.001
    machine = load_scenario("figure8_fast").machine  # the same limits and geometry as the 1 ms machine file
    limits = machine.limits
    s = json.loads((out / "summary.json").read_text())
    assert s["stop"]["time"] == pytest.approx(1.5) and not s["stop"]["normal_end"]
    assert [(b["state"], b["failure"] is not None) for b in s["frames"]["buses"]] == [("error active", False), ("bus-off", True)]
    kinds = collections.Counter((e["kind"], e["node"]) for e in s["events"] if e["source"] == "master")
    assert kinds[("bus_off", None)] == 1 and kinds[("bus_state", None)] == 1
    assert [kinds[("heartbeat_timeout", n)] for n in range(1, 7)] == [0, 0, 0, 1, 1, 1]
    # the CAN log decoded by hand: on bus 2 the master sends nothing from the bus-off on; on bus 1
    # an RPDO to each of nodes 1-3 every cycle through the stop, the targets decelerating inside
    # the velocity and acceleration limits to rest, and the quick stop (controlword 0x0002) last
    logged = _split(out / "can.log")
    assert not [m for m in logged["can1"] if not m.is_rx and m.timestamp >= 1.5 - 1e-9]
    scale = settings.count_scale
    for node in (1, 2, 3):
        rpdo = [(m.timestamp, *struct.unpack_from("<Hi", m.data)) for m in logged["can0"] if m.arbitration_id == 0x200 + node]
        t = np.array([r[0] for r in rpdo])
        theta = np.array([r[2] for r in rpdo]) * scale
        after = t >= 1.5 - 2 * dt - 1e-9
        assert np.allclose(np.diff(t[after]), dt, atol=1e-4)
        v, a = np.diff(theta[after]) / dt, np.diff(theta[after], n=2) / dt**2
        assert np.abs(v).max() <= limits.velocity + scale / dt  # one count of rounding
        assert np.abs(a).max() <= limits.acceleration + 2 * scale / dt**2
        assert np.abs(v[-20:]).max() <= scale / dt and rpdo[-1][1] == 0x0002
    # the simulated mechanism: every actuator's speed inside its limit throughout, the drives of
    # the dead bus at rest on their own ramps by the end, the platform inside every pose limit
    from hexapod.models.limits import pose_violations

    # the plant's true pose per cycle from loop.csv, its slider positions by the plain numpy IK
    log = np.genfromtxt(out / "loop.csv", delimiter=",", names=True)
    t_log = log["t"]
    q = np.column_stack([log[a] for a in ("x", "y", "z", "roll", "pitch", "yaw")])
    th = np.array([rn.ik(qk, REF.a, REF.b, REF.l)[0] for qk in q])
    assert np.allclose(np.diff(t_log), dt, atol=1e-9)
    assert np.abs(np.diff(th, axis=0)).max() / dt <= limits.velocity
    assert np.abs(np.diff(th[-20:, 3:], axis=0)).max() / dt < 1e-3
    # the live bus's drives, on the controlled stop, inside the acceleration limit through it
    # (the dead bus's stop on their own linear quick-stop ramps: docs/hil.md, "The controlled
    # stop's ramp")
    after = t_log >= 1.5 - 1e-9
    assert np.abs(np.diff(th[after, :3], n=2, axis=0)).max() / dt**2 <= limits.acceleration
    model = Model(machine)
    assert not any(pose_violations(model.num.analysis(q), limits, model.sigma))


def _machine_file(tmp_path):
    from hexapod.models.machine import reference_machine_path

    lines = [("cycle = 0.001" if line.startswith("cycle =") else line) for line in reference_machine_path().read_text().splitlines()]
    path = tmp_path / "fast.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_realtime_on_two_buses_ends_normally_with_every_frame_accounted_for(tmp_path):
    # 1.5 s of wall-clock pacing on two buses (python-can's virtual bus, the drives in their own
    # thread), the NMPC-free PoseLoop at the machine's 2 ms: a listener of its own on each bus.
    # The host is shared: the watchdogs that judge timing (gaps, frame loss, heartbeats, and the
    # drives' RPDO deadline, max_gap cycles) are relaxed, so that a slow cycle is no stop here
    from hexapod.hil.baseline import PoseLoop

    channels = _channels("rt")
    settings = HilSettings(buses=2, channels=channels, max_gap=250, max_loss=1.0, heartbeat_timeout=1.0)
    taps = [can.Bus(interface="virtual", channel=c) for c in channels]
    sc = load_scenario("figure8")
    model = Model(sc.machine)
    q0, _ = sc.reference(0.0)
    # the loop's compiled functions built (or loaded) before the clock runs
    theta0 = model.num.ik(q0)["theta"]
    warm = PoseLoop(model, theta0, [(0.0, q0)])
    warm.log_row(0.0, q0, theta0, np.zeros(6), warm.step(0.0, theta0, np.zeros(6)))
    try:
        run = run_scenario(sc, settings, duration=1.5, realtime=True, out=tmp_path / "out",
                           make_loop=lambda theta0: PoseLoop(model, theta0, [(0.0, q0)]))
        heard = [list(iter(lambda tap=tap: tap.recv(0.0), None)) for tap in taps]
    finally:
        for tap in taps:
            tap.shutdown()
    res, s = run.result, run.summary
    assert s["stop"]["normal_end"] and res.ending is None, s["stop"]
    logged = _split(tmp_path / "out" / "can.log")
    for name, carried in zip(("can0", "can1"), heard):
        # every frame the bus carried up to the master's last (NMT pre-operational) is in the log
        # with that bus, and nothing else; after it only the drives' heartbeats, which the master
        # no longer reads
        last = max(i for i, m in enumerate(carried) if m.arbitration_id == 0x000 and m.data[0] == 0x80)
        assert collections.Counter(map(_key, logged[name])) - collections.Counter(map(_key, carried)) == collections.Counter()
        assert collections.Counter(map(_key, carried[:last + 1])) - collections.Counter(map(_key, logged[name])) == collections.Counter()
        assert all(0x700 < m.arbitration_id < 0x780 for m in carried[last + 1:] if _key(m) not in set(map(_key, logged[name])))
    # one SYNC per cycle on each bus, and the drives ticked once per cycle (one TPDO1 each per
    # cycle, the last SYNC's perhaps still on its way at the end)
    for name in ("can0", "can1"):
        assert sum(m.arbitration_id == 0x080 for m in logged[name]) == res.cycles
    for node in range(1, 7):
        tpdo = sum(m.arbitration_id == 0x180 + node for m in logged["can0" if node <= 3 else "can1"])
        assert res.cycles - 1 <= tpdo <= res.cycles


@pytest.mark.parametrize("argv, message", [
    (["--buses", "2", "--fault", "bus-off:at=0.1,bus=3"], "--fault 'bus-off:at=0.1,bus=3': bus = 3: expected 1..2 (hil.buses = 2)"),
    (["--fault", "bus-off:at=0.1,bus=2"], "--fault 'bus-off:at=0.1,bus=2': bus = 2: expected 1..1 (hil.buses = 1)"),
])
def test_a_bus_off_on_no_such_bus_exits_2_and_writes_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    assert main(["hil", "figure8", "--duration", "0.5", "--out", str(out), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
