"""HIL benchmark (not a test): every figure is measured in this run, on this machine.

0. The bus load of each PDO mapping at 1 and 2 ms, and of each shipped schedule per bus: one
   bus at 2 ms, two buses of three drives at 1 ms, CAN FD (1 / 5 Mbit/s) at 1 ms (computed).

    .venv/bin/python -m benchmarks.bench_hil [--lockstep-seconds 10] [--realtime-seconds 60]
                                             [--rt-priority 50] [--no-pin] [--no-spread] [--skip-pdo]
                                             [--skip-lockstep] [--skip-realtime] [--skip-transports]
                                             [--skip-multibus] [--skip-realtime-buses]
                                             [--realtime-buses-seconds S]

1. The 1 kHz PDO path: canopen's PdoMap (variables set through the object dictionary, then
   ``transmit``; ``on_message`` then reading the variables) against struct + python-can, per
   frame and per drive cycle (6 RPDOs + 12 TPDOs), over the virtual bus.
2. Lockstep: ``figure8`` with the NMPC (ControlLoop, RTI) for N s of simulated time: wall time
   (the plant, the NMPC worker's start, set-up, loop construction, cycles: ``run_scenario``'s ``wall``) and its ratio to simulated
   time (target <= 1); the same loop without CAN (``simulate``); the HIL with the NMPC in this
   process (``NMPC``, what ``hexapod hil figure8`` runs) and in a worker process
   (``AsyncNMPC(mode="lockstep")``: deterministic, one NMPC interval of latency, compensated);
   the HIL with the NMPC-free PoseLoop gives the HIL's own cost.
3. Real time: wall-clock pacing at the 1 kHz drive cycle with the NMPC at 100 Hz in a worker
   process (``AsyncNMPC(mode="realtime")``, primed before the run, references tabulated), the
   drives in a thread of this process; period mean/min/max, jitter p99, deadline misses
   (targets: misses <= 0.1 %, jitter p99 <= 200 us), the work of the NMPC cycles, of the cycles
   just before and after them and of the others; then the PoseLoop for the HIL alone. The loop
   spreads each NMPC step's work over three cycles (``ControlLoop(spread=True)``, as ``hexapod
   hil --realtime --nmpc-worker``); ``--no-spread`` does all of it in the NMPC cycle.
4. Cross-process buses (``--skip-transports`` to leave out): one drive cycle's frames -- SYNC and
   6 RPDOs out, 12 TPDOs back, sent by a responder as soon as it hears the SYNC -- round trip,
   over python-can's virtual bus with the responder in a thread of this process (what the HIL
   does), and over python-can-remote (extra ``bench``) with the responder in another process on a
   virtual bus hosted by a ``RemoteServer`` bound to 127.0.0.1. This is the floor of a HIL whose
   drives run in another process.
5. The shipped schedules in lockstep (``--skip-multibus`` to leave out): figure8 with the NMPC
   for the lockstep seconds on one bus at 2 ms (the baseline), on two buses at 1 ms and on CAN
   FD at 1 ms, each bus on the wire model: wall time, bus time carried, tracking, and the ratios
   to the baseline (the 1 ms runs must track as well as the 2 ms one).
6. Real time on two buses (``--skip-realtime-buses`` to leave out; ``--realtime-buses-seconds``):
   figure8 at 1 ms on two buses of three drives, and as the baseline one bus of six at the same
   1 ms (its load forced past the check), each with the NMPC in a worker and with the PoseLoop:
   period, jitter p99, misses, work, frames, and the ratios two buses / one bus.

Pinning (default; ``--no-pin`` to leave it to the scheduler): this process's cyclic phase on core
0, the NMPC worker on core 1. ``--rt-priority P``: the real-time cyclic phase SCHED_FIFO at P
(root). The machine is shared: the load average is printed with each figure.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import can
import canopen
import numpy as np

from hexapod.hil import HilSettings
from hexapod.hil.bus import frame
from hexapod.hil.protocol import eds_path
from hexapod.hil.protocol import RPDO1, TPDO1


def _per_call(f, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t) / n


def bench_pdo_path(n: int = 20000) -> None:
    tx = can.Bus(interface="virtual", channel="bench-pdo")
    rx = can.Bus(interface="virtual", channel="bench-pdo")
    try:
        net = canopen.Network(tx)
        node = net.add_node(1, str(eds_path()))
        node.rpdo.read(from_od=True)
        node.tpdo.read(from_od=True)
        rp, tp = node.rpdo[1], node.tpdo[1]
        cw, tgt, ff = rp[0x6040], rp[0x607A], rp[0x60B2]

        def canopen_rpdo() -> None:
            cw.raw = 0x0F
            tgt.raw = 1106495
            ff.raw = 160
            rp.transmit()
            rx.recv(0)

        def struct_rpdo() -> None:
            tx.send(frame(0x201, RPDO1.pack(0x0F, 1106495, 160)))
            rx.recv(0)

        data = bytearray(TPDO1.pack(0x1237, 1106495, 7))
        sw, pos = tp[0x6041], tp[0x6064]

        def canopen_tpdo() -> None:
            tp.on_message(0x181, data, 0.0)
            _ = sw.raw, pos.raw

        def struct_tpdo() -> None:
            _ = TPDO1.unpack(data)

        a, b = _per_call(canopen_rpdo, n), _per_call(struct_rpdo, n)
        c, d = _per_call(canopen_tpdo, n), _per_call(struct_tpdo, n)
        print("1. PDO path per frame (virtual bus send + receive for RPDOs; decode only for TPDOs)")
        print(f"   RPDO  canopen PdoMap set 3 variables + transmit: {a * 1e6:7.1f} us   struct + python-can: {b * 1e6:6.1f} us   ratio {a / b:5.2f}")
        print(f"   TPDO  canopen on_message + read 2 variables:     {c * 1e6:7.1f} us   struct.unpack:       {d * 1e6:6.1f} us   ratio {c / d:5.2f}")
        cyc_canopen, cyc_struct = 6 * a + 12 * c, 6 * b + 12 * d
        print(f"   per 1 ms cycle (6 RPDO + 12 TPDO): canopen {cyc_canopen * 1e6:.0f} us ({cyc_canopen / 1e-3 * 100:.0f} % of the cycle), "
              f"struct {cyc_struct * 1e6:.0f} us ({cyc_struct / 1e-3 * 100:.0f} %)")
    finally:
        tx.shutdown()
        rx.shutdown()


def _load() -> str:
    return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())


def _scenario(machine: str | None, drive_cycle: float | None):
    """figure8 on the machine file (default the reference), with another drive cycle if given."""
    from hexapod.controller.scenario import load_scenario

    sc = load_scenario("figure8", machine=machine)
    if drive_cycle is not None:
        ratio = 1.0 / (drive_cycle * sc.mpc.rate)
        if not (drive_cycle > 0 and abs(ratio - round(ratio)) < 1e-9):
            raise SystemExit(f"--drive-cycle {drive_cycle!r} s: expected a whole number of drive cycles per NMPC step "
                             f"(1 / {sc.mpc.rate:g} Hz)")
        sc = dataclasses.replace(sc, machine=dataclasses.replace(sc.machine, drive_cycle=float(drive_cycle)))
    return sc


def bench_schedules() -> None:
    """The bus load of each PDO mapping at 1 and 2 ms on one 1 Mbit/s bus, and of each shipped
    schedule per bus (computed, as ``hexapod hil`` does before opening a bus)."""
    from hexapod.hil import HilSettings
    from hexapod.hil.protocol import MAPPINGS
    from hexapod.hil.schedule import schedule_load, schedule_loads

    print("0. Schedules: six drives on one 1 Mbit/s bus, 10 ms heartbeats (nominal ... worst-case stuffing)")
    for name in MAPPINGS:
        loads = [schedule_load(HilSettings(pdo_mapping=name), c) for c in (0.001, 0.002)]
        print(f"   {name:7s} " + "   ".join(f"{c * 1e3:g} ms: {l.frames:.1f} frames, {l.nominal * 100:.0f} % ... "
                                            f"{l.worst_case * 100:.0f} %" for c, l in zip((0.001, 0.002), loads)))
    print("   the shipped schedules (csp-ff), per bus:")
    for label, settings, cycle in SCHEDULES:
        loads = schedule_loads(settings, cycle)
        print(f"   {label:34s} " + "; ".join(f"bus {l.bus + 1} ({len(l.nodes)} drives) {l.frames:.1f} frames, "
                                             f"{l.nominal * 100:.0f} % ... {l.worst_case * 100:.0f} %" for l in loads))


def bench_lockstep(seconds: float, pin: bool, machine: str | None = None, drive_cycle: float | None = None) -> None:
    from hexapod.controller.simulate import simulate
    from hexapod.hil.baseline import PoseLoop
    from hexapod.hil.report import run_scenario
    from hexapod.models import Model

    sc = _scenario(machine, drive_cycle)
    model = Model(sc.machine)
    q0, _ = sc.reference(0.0)
    cpu = 0 if pin else None
    # warm-up: build (or load) every compiled function outside the timings
    simulate(sc, "rti", duration=0.05)
    print(f"2. Lockstep, figure8, {seconds:g} s of simulated time ({_load()}; pinned: {pin})")
    t = time.perf_counter()
    sim = simulate(sc, "rti", duration=seconds)
    wall_sim = time.perf_counter() - t
    print(f"   hexapod simulate (no CAN):         {wall_sim:6.2f} s wall  ratio wall/simulated {wall_sim / seconds:5.2f}")

    def hil(label, **kwargs):
        run = run_scenario(sc, duration=seconds, model=model, cpu=cpu, **kwargs)
        res, wall = run.result, run.wall  # the plant, the worker's start, set-up and cycles: not the summary
        print(f"   {label} {wall:6.2f} s wall  ratio {wall / seconds:5.2f}  (cyclic phase {res.wall_time:.2f} s, "
              f"{res.wall_time / res.cycles * 1e6:.0f} us per cycle; set-up and loop construction {wall - res.wall_time:.2f} s); "
              f"rms position error {run.summary['rms_position_error'] * 1e3:.4f} mm")
        return run

    from hexapod.hil import HilSettings

    sync = hil("HIL lockstep, NMPC in process:   ")
    plain = hil("  the same, without the wire model:", settings=HilSettings(wire=False))
    print(f"      the wire model (bit times, arbitration, queues) costs {sync.result.wall_time / plain.result.wall_time:.2f}x "
          f"the cyclic phase on python-can's virtual bus ({(sync.result.wall_time - plain.result.wall_time) / sync.result.cycles * 1e6:.0f} "
          f"us per cycle)")
    worker = hil("HIL lockstep, NMPC in a worker:  ", nmpc_worker=True, worker_cpu=1 if pin else None)
    print(f"      (the wall time includes starting the worker; NMPC failures {worker.summary['failures']}, "
          f"fallbacks {worker.summary['fallbacks']})")
    hil("HIL lockstep, PoseLoop (no NMPC): ", make_loop=lambda th: PoseLoop(model, th, [(0.0, q0)]))
    for label, run in (("NMPC in process", sync), ("NMPC in a worker", worker)):
        print(f"   target ratio <= 1.00, {label}: {'met' if run.wall / seconds <= 1.0 else 'NOT met'} ({run.wall / seconds:.2f})")
    print(f"   simulate rms position error {sim.summary['rms_position_error'] * 1e3:.4f} mm; {_load()}")


SCHEDULES = [
    ("one bus, 2 ms (default)", HilSettings(), 0.002),
    ("two buses of three drives, 1 ms", HilSettings(buses=2), 0.001),
    ("CAN FD 1 / 5 Mbit/s, one bus, 1 ms", HilSettings(fd=True, data_bitrate=5_000_000), 0.001),
]
"""(label, HIL settings, drive cycle) of the schedules docs/hil.md ships."""


def bench_multibus(seconds: float, pin: bool) -> None:
    """Lockstep figure8 with the NMPC for ``seconds`` of simulated time on each shipped schedule
    (the wire model of each bus): wall time, the bus time each bus carried, the tracking; the one
    bus at 2 ms is the baseline of the ratios."""
    from hexapod.controller.simulate import simulate
    from hexapod.hil.report import run_scenario
    from hexapod.models import Model

    print(f"5. Lockstep on the shipped schedules, figure8 with the NMPC in process, {seconds:g} s simulated ({_load()})")
    base = None
    for label, settings, cycle in SCHEDULES:
        sc = _scenario(None, cycle)
        model = Model(sc.machine)
        simulate(sc, "rti", duration=0.05)  # warm-up: build (or load) the compiled functions of this cycle
        run = run_scenario(sc, settings, duration=seconds, model=model, cpu=0 if pin else None)
        s = run.summary
        rms, top = s["rms_position_error"], s["max_position_error"]
        wire = s["bus_load"].get("wire_load") or [s["bus_load"]["nominal"]]
        line = (f"   {label:34s} {run.wall:6.2f} s wall (ratio to simulated {run.wall / seconds:4.2f}, "
                f"{run.result.wall_time / run.result.cycles * 1e6:.0f} us per cycle), frames lost {s['frames']['lost']}, "
                f"bus busy {' / '.join(f'{w * 100:.0f} %' for w in wire)}, rms position error {rms * 1e3:.4f} mm "
                f"(max {top * 1e3:.4f} mm), stop {s['stop']['reason']!r}")
        print(line)
        if base is None:
            base = run
        else:
            b = base.summary
            print(f"      vs one bus at 2 ms: wall {run.wall / base.wall:.2f}x, rms position error "
                  f"{rms / b['rms_position_error']:.2f}x, max {top / b['max_position_error']:.2f}x "
                  f"({'tracks as well' if rms <= b['rms_position_error'] * 1.05 else 'tracks WORSE'})")
    print(f"   target: 10 s of figure8 in <= 10 s wall; {_load()}")


def bench_realtime(seconds: float, pin: bool, rt_priority: int | None, spread: bool = True,
                   machine: str | None = None, drive_cycle: float | None = None) -> None:
    from hexapod.models import Model

    sc = _scenario(machine, drive_cycle)
    m = sc.machine
    model = Model(m)
    q0, _ = sc.reference(0.0)
    print(f"3. Real time, {1e-3 / m.drive_cycle:g} kHz drive cycle, drives in a thread of this process, up to {seconds:g} s "
          f"(pinned: {pin}; SCHED_FIFO: {rt_priority}; NMPC work spread: {spread}; {_load()})")
    for name, kwargs in _realtime_loops(model, q0, spread, pin):
        _realtime_run(sc, None, name, seconds, model, pin, rt_priority, kwargs)


def _realtime_loops(model, q0, spread: bool, pin: bool) -> list[tuple[str, dict]]:
    """The two controllers of a real-time section: the NMPC in a worker, and the PoseLoop."""
    from hexapod.hil.baseline import PoseLoop

    return [("NMPC in a worker (AsyncNMPC, 100 Hz)", {"nmpc_worker": True, "spread": spread, "worker_cpu": 1 if pin else None}),
            ("PoseLoop (no NMPC)", {"make_loop": lambda th: PoseLoop(model, th, [(0.0, q0)])})]


def _realtime_run(sc, settings, name: str, seconds: float, model, pin: bool, rt_priority: int | None, kwargs: dict) -> dict:
    """One real-time run, its timing printed (period, jitter p99, misses, work); returns the timing."""
    from hexapod.hil.report import run_scenario

    run = run_scenario(sc, settings, duration=seconds, model=model, realtime=True, cpu=0 if pin else None,
                       rt_priority=rt_priority, **kwargs)
    res, tm = run.result, run.result.timing
    load = _load()
    print(f"   {name}: {res.cycles} cycles; period mean {tm['period_mean'] * 1e6:.0f} us min {tm['period_min'] * 1e6:.0f} "
          f"max {tm['period_max'] * 1e6:.0f}; jitter p99 {tm['jitter_p99'] * 1e6:.0f} us (max {tm['jitter_max'] * 1e6:.0f}); "
          f"deadline misses {tm['deadline_misses']} ({tm['deadline_miss_ratio'] * 100:.2f} %); work (SYNC to last RPDO) "
          f"mean {tm['work_mean'] * 1e6:.0f} us p99 {tm['work_p99'] * 1e6:.0f} us; busy mean {tm['busy_mean'] * 1e6:.0f} us")
    for key in ("work_nmpc_cycles", "work_other_cycles"):
        if key in tm:
            v = tm[key]
            print(f"      {key}: {v['count']} cycles, mean {v['mean'] * 1e6:.0f} us, p99 {v['p99'] * 1e6:.0f} us, "
                  f"misses {v['misses']}")
    if "nmpc_worker" in kwargs:
        nm = run.loop.nmpc
        _print_neighbours(res.extra["cycle_times"], sc.machine.drive_cycle)
        print(f"      NMPC: failures {nm.failures}, fallbacks {nm.fallbacks}, late {nm.late}, skipped {nm.skipped}, "
              f"worker error {nm.worker_error}")
    fr = run.summary["frames"]
    print(f"      frames sent {fr['sent']}, received {fr['received']}, lost {fr['lost']} (late {fr['late']})")
    if not res.stop["normal_end"]:
        print(f"      the supervision stopped the run at t = {res.stop['time']:.3f} s: {res.stop['reason']}")
    print(f"      {load}")
    return {**tm, "stopped": not res.stop["normal_end"], "cycles": res.cycles}


def bench_realtime_buses(seconds: float, pin: bool, rt_priority: int | None, spread: bool = True) -> None:
    """Real time on the two-bus 1 ms schedule (two buses of three drives), against one bus at
    the same 1 ms in the same run (its load forced past the check: python-can's virtual bus has
    no bit rate), with the NMPC in a worker and with the PoseLoop; the ratios two buses / one bus."""
    sc = _scenario(None, 0.001)
    from hexapod.models import Model

    model = Model(sc.machine)
    q0, _ = sc.reference(0.0)
    print(f"6. Real time on two buses: figure8 at 1 ms, two buses of three drives against one bus of six "
          f"(forced), up to {seconds:g} s each (pinned: {pin}; SCHED_FIFO: {rt_priority}; {_load()})")
    for name, kwargs in _realtime_loops(model, q0, spread, pin):
        one = _realtime_run(sc, HilSettings(max_bus_load=2.0), f"one bus, {name}", seconds, model, pin, rt_priority, kwargs)
        two = _realtime_run(sc, HilSettings(buses=2), f"two buses, {name}", seconds, model, pin, rt_priority, kwargs)
        print(f"      two buses / one bus: work mean {two['work_mean'] / one['work_mean']:.2f}x, "
              f"jitter p99 {two['jitter_p99'] / max(one['jitter_p99'], 1e-9):.2f}x, misses "
              f"{two['deadline_miss_ratio'] * 100:.2f} % against {one['deadline_miss_ratio'] * 100:.2f} % "
              f"(targets: misses <= 0.1 %, jitter p99 <= 200 us)")


def _print_neighbours(ct: dict, dt: float) -> None:
    """Work of the cycles just before and just after the NMPC cycles (where spread puts some of it)."""
    w, m = ct["work"], np.asarray(ct["nmpc"], dtype=bool)[:len(ct["work"])]
    idx = np.flatnonzero(m)
    for name, sel in (("cycle before", idx[idx >= 1] - 1), ("cycle after", idx[idx + 1 < len(w)] + 1)):
        sel = sel[~m[sel]]
        if len(sel):
            print(f"      work of the {name} the NMPC cycle: {len(sel)} cycles, mean {w[sel].mean() * 1e6:.0f} us, "
                  f"p99 {np.percentile(w[sel], 99) * 1e6:.0f} us, misses {int(np.sum(w[sel] > dt))}")


N_TPDO = 12


def _respond(bus: can.BusABC, stop) -> None:
    """Answer every SYNC with 12 TPDO-sized frames (the drives' side of a cycle)."""
    payload = bytes(TPDO1.size)
    while not stop.is_set():
        msg = bus.recv(0.05)
        if msg is not None and msg.arbitration_id == 0x080:
            for i in range(N_TPDO):
                bus.send(frame(0x181 + i, payload))


def _remote_drives(channel: str, conn) -> None:
    """Another process: a RemoteServer on 127.0.0.1 hosting a virtual bus, and the responder on it."""
    import threading

    from can_remote.server import RemoteServer

    if hasattr(os, "sched_setaffinity") and {0, 1} <= os.sched_getaffinity(0):
        os.sched_setaffinity(0, {1})
    server = RemoteServer(host="127.0.0.1", port=0, interface="virtual", channel=channel)
    bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    threading.Thread(target=_respond, args=(bus, stop), daemon=True).start()
    conn.send(server.server_port)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    conn.recv()  # until the parent is done
    stop.set()
    server.shutdown()
    bus.shutdown()


def _round_trips(bus: can.BusABC, cycles: int) -> np.ndarray:
    sync, rpdo = bytes(1), bytes(RPDO1.size)
    out = []
    for _ in range(cycles):
        t0 = time.perf_counter()
        bus.send(frame(0x080, sync))
        for i in range(6):
            bus.send(frame(0x201 + i, rpdo))
        n = 0
        while n < N_TPDO:
            msg = bus.recv(0.5)
            if msg is None:
                raise RuntimeError("cross-process bus: a TPDO did not come back within 0.5 s")
            n += 0x181 <= msg.arbitration_id < 0x181 + N_TPDO
        out.append(time.perf_counter() - t0)
    return np.array(out[cycles // 10:])


def bench_transports(cycles: int = 2000) -> None:
    import multiprocessing as mp
    import threading

    print(f"4. Cross-process buses: one drive cycle's frames (SYNC + 6 RPDOs out, 12 TPDOs back) round trip, "
          f"{cycles} cycles ({_load()})")
    if hasattr(os, "sched_setaffinity") and {0, 1} <= os.sched_getaffinity(0):
        os.sched_setaffinity(0, {0})
    a, b = can.Bus(interface="virtual", channel="bench-rt"), can.Bus(interface="virtual", channel="bench-rt")
    stop = threading.Event()
    th = threading.Thread(target=_respond, args=(b, stop), daemon=True)
    th.start()
    try:
        rt = _round_trips(a, cycles)
    finally:
        stop.set()
        th.join()
        a.shutdown()
        b.shutdown()
    base = np.median(rt)
    print(f"   virtual bus, responder in a thread of this process:     median {base * 1e6:6.0f} us  p99 {np.percentile(rt, 99) * 1e6:6.0f} us")
    try:
        import can_remote  # noqa: F401
    except ImportError:
        print("   python-can-remote is not installed (pip install -e '.[bench]'): skipped")
        return
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_remote_drives, args=("bench-remote", child), daemon=True)
    proc.start()
    try:
        port = parent.recv()
        bus = can.Bus(interface="remote", channel=f"ws://127.0.0.1:{port}/")
        try:
            rt = _round_trips(bus, cycles)
        finally:
            try:
                bus.shutdown()
            except OSError:
                pass  # the websocket is already closed by the server
    finally:
        parent.send(None)
        proc.join(5)
    med = np.median(rt)
    print(f"   python-can-remote, responder in another process:       median {med * 1e6:6.0f} us  p99 {np.percentile(rt, 99) * 1e6:6.0f} us"
          f"  ({med / base:.1f}x the virtual bus; the drive cycle is 1000 us)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lockstep-seconds", type=float, default=10.0)
    ap.add_argument("--realtime-seconds", type=float, default=60.0)
    ap.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority of the real-time run (root)")
    ap.add_argument("--no-pin", action="store_true", help="do not pin the run to core 0 and the NMPC worker to core 1")
    ap.add_argument("--no-spread", action="store_true",
                    help="real time: the NMPC step's work all in its own cycle (ControlLoop spread=False)")
    ap.add_argument("--skip-pdo", action="store_true")
    ap.add_argument("--skip-lockstep", action="store_true")
    ap.add_argument("--skip-realtime", action="store_true")
    ap.add_argument("--skip-transports", action="store_true")
    ap.add_argument("--skip-multibus", action="store_true", help="leave out the lockstep runs on the shipped schedules (5.)")
    ap.add_argument("--skip-realtime-buses", action="store_true", help="leave out real time on two buses (6.)")
    ap.add_argument("--realtime-buses-seconds", type=float, default=None,
                    help="seconds of each real-time run of section 6 (default --realtime-seconds)")
    ap.add_argument("--machine", default=None,
                    help="machine file for the lockstep and real-time runs; default the reference")
    ap.add_argument("--drive-cycle", type=float, default=None,
                    help="drive cycle of the lockstep and real-time runs, s (default the machine's, 0.002)")
    args = ap.parse_args()
    pin = not args.no_pin and hasattr(os, "sched_setaffinity") and {0, 1} <= os.sched_getaffinity(0)
    bench_schedules()
    if not args.skip_pdo:
        bench_pdo_path()
    if not args.skip_lockstep:
        bench_lockstep(args.lockstep_seconds, pin, args.machine, args.drive_cycle)
    if not args.skip_realtime:
        bench_realtime(args.realtime_seconds, pin, args.rt_priority, spread=not args.no_spread, machine=args.machine,
                       drive_cycle=args.drive_cycle)
    if not args.skip_transports:
        bench_transports()
    if not args.skip_multibus:
        bench_multibus(args.lockstep_seconds, pin)
    if not args.skip_realtime_buses:
        bench_realtime_buses(args.realtime_buses_seconds or args.realtime_seconds, pin, args.rt_priority,
                             spread=not args.no_spread)


if __name__ == "__main__":
    main()
