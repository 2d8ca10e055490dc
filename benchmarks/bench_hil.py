"""HIL benchmark (not a test): every figure is measured in this run, on this machine.

    .venv/bin/python -m benchmarks.bench_hil [--lockstep-seconds 10] [--realtime-seconds 60]

1. The 1 kHz PDO path: canopen's PdoMap (variables set through the object dictionary, then
   ``transmit``; ``on_message`` then reading the variables) against struct + python-can, per
   frame and per drive cycle (6 RPDOs + 12 TPDOs), over the virtual bus.
2. Lockstep: ``figure8`` with the NMPC (ControlLoop, RTI) for N s of simulated time: wall time
   and its ratio to simulated time (target <= 1); the same loop without CAN (``simulate``) and
   the HIL with the NMPC-free PoseLoop give the split between controller and HIL.
3. Real time: wall-clock pacing at the 1 kHz drive cycle with the NMPC at 100 Hz: period
   mean/min/max, jitter p99, deadline misses (targets: misses <= 0.1 %, jitter p99 <= 200 us).
"""

from __future__ import annotations

import argparse
import time

import can
import canopen
import numpy as np

from hexapod.hil.bus import frame
from hexapod.hil.drive import eds_path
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


def bench_lockstep(seconds: float) -> None:
    from hexapod.controller import Plant
    from hexapod.controller.loop import ControlLoop
    from hexapod.controller.scenario import load_scenario
    from hexapod.controller.simulate import simulate
    from hexapod.hil import HilSettings, run_hil
    from hexapod.hil.baseline import PoseLoop
    from hexapod.models import Model

    sc = load_scenario("figure8")
    m = sc.machine
    model = Model(m)
    q0, _ = sc.reference(0.0)
    # warm-up: build (or load) every compiled function outside the timings
    simulate(sc, "rti", duration=0.05)
    print(f"2. Lockstep, figure8, {seconds:g} s of simulated time")
    t = time.perf_counter()
    sim = simulate(sc, "rti", duration=seconds)
    wall_sim = time.perf_counter() - t
    plant = Plant(m, sc.plant, rng=np.random.default_rng(sc.seed), q0=q0)
    t = time.perf_counter()
    res = run_hil(m, lambda th: ControlLoop(model, sc, "rti", theta0=th), HilSettings(), duration=seconds, plant=plant)
    wall_hil = time.perf_counter() - t
    plant = Plant(m, sc.plant, rng=np.random.default_rng(sc.seed), q0=q0)
    t = time.perf_counter()
    base = run_hil(m, lambda th: PoseLoop(model, th, [(0.0, q0)]), HilSettings(), duration=seconds, plant=plant)
    wall_base = time.perf_counter() - t
    per = res.wall_time / res.cycles
    print(f"   hexapod simulate (no CAN):        {wall_sim:6.2f} s wall  ratio wall/simulated {wall_sim / seconds:5.2f}")
    print(f"   HIL lockstep, NMPC (ControlLoop): {wall_hil:6.2f} s wall  ratio {wall_hil / seconds:5.2f}  "
          f"(cyclic phase {res.wall_time:.2f} s, {per * 1e6:.0f} us per cycle; set-up and loop construction {wall_hil - res.wall_time:.2f} s)")
    print(f"   HIL lockstep, PoseLoop (no NMPC): {wall_base:6.2f} s wall  ratio {wall_base / seconds:5.2f}  "
          f"({base.wall_time / base.cycles * 1e6:.0f} us per cycle)")
    print(f"   target: ratio <= 1.00 -> {'met' if wall_hil / seconds <= 1.0 else 'NOT met'}; rms position error HIL "
          f"{_rms(res, model) * 1e3:.4f} mm vs simulate {sim.summary['rms_position_error'] * 1e3:.4f} mm")


def _rms(result, model) -> float:
    from hexapod.hil.report import log_array, tracking_figures

    log = log_array(result)
    log = log[log[:, 0] < result.duration]
    return tracking_figures(log, result.columns, model.machine, model)["rms_position_error"]


def bench_realtime(seconds: float) -> None:
    from hexapod.controller import Plant
    from hexapod.controller.loop import ControlLoop
    from hexapod.controller.scenario import load_scenario
    from hexapod.hil import HilSettings, run_hil
    from hexapod.hil.baseline import PoseLoop
    from hexapod.models import Model

    sc = load_scenario("figure8")
    m = sc.machine
    model = Model(m)
    q0, _ = sc.reference(0.0)
    print(f"3. Real time, 1 kHz drive cycle, drives in a thread of the same process, up to {seconds:g} s")
    for name, make in (("NMPC (ControlLoop, 100 Hz)", lambda th: ControlLoop(model, sc, "rti", theta0=th)),
                       ("PoseLoop (no NMPC)", lambda th: PoseLoop(model, th, [(0.0, q0)]))):
        plant = Plant(m, sc.plant, rng=np.random.default_rng(sc.seed), q0=q0)
        res = run_hil(m, make, HilSettings(), duration=seconds, plant=plant, realtime=True)
        tm = res.timing
        print(f"   {name}: {res.cycles} cycles; period mean {tm['period_mean'] * 1e6:.0f} us min {tm['period_min'] * 1e6:.0f} "
              f"max {tm['period_max'] * 1e6:.0f}; jitter p99 {tm['jitter_p99'] * 1e6:.0f} us; deadline misses {tm['deadline_misses']} "
              f"({tm['deadline_miss_ratio'] * 100:.1f} %); work per cycle mean {tm['work_mean'] * 1e6:.0f} us p99 {tm['work_p99'] * 1e6:.0f} us")
        if not res.stop["normal_end"]:
            print(f"      the supervision stopped the run at t = {res.stop['time']:.3f} s: {res.stop['reason']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lockstep-seconds", type=float, default=10.0)
    ap.add_argument("--realtime-seconds", type=float, default=60.0)
    args = ap.parse_args()
    bench_pdo_path()
    bench_lockstep(args.lockstep_seconds)
    bench_realtime(args.realtime_seconds)


if __name__ == "__main__":
    main()
