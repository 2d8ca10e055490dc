"""``hexapod hil``: the closed loop over CAN with CiA 402 drives (simulated, or real ones)."""

from __future__ import annotations

import argparse
import math
from typing import Any

from .main import checked_run, number, plural, run_ending


def add_parser(sub: Any) -> None:
    from hexapod.controller.mpc import METHODS
    from hexapod.controller.scenario import SHIPPED
    from hexapod.hil.faults import FAULT_KINDS
    from hexapod.hil.report import CAN_LOG_SUFFIXES
    from hexapod.hil.settings import DRIVES, MAPPING_NAMES

    p = sub.add_parser("hil")
    p.add_argument("scenario", nargs="?", default="figure8", metavar="SCENARIO",
                   help=f"scenario TOML, or a shipped one: {', '.join(SHIPPED)} (default figure8)")
    p.add_argument("--duration", type=number, default=None, metavar="S", help="HIL time, s (default: the scenario's)")
    p.add_argument("--machine", metavar="FILE", default=None, help="machine TOML (overrides the scenario's; its [drive] cycle is the CSP cycle)")
    p.add_argument("--reference", metavar="PROFILE.csv", default=None,
                   help="profile CSV (what `hexapod plan` writes) to follow instead of the scenario's reference")
    p.add_argument("--realtime", action="store_true", help="pace the drive cycle by the wall clock (default: lockstep)")
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help=f"inject a fault, repeatable: KIND:key=value,... with KIND one of {', '.join(FAULT_KINDS)}")
    p.add_argument("--interface", default=None, help="python-can interface (default virtual)")
    p.add_argument("--channel", action="append", default=None, metavar="CHANNEL",
                   help="interface channel (socketcan: can0); repeated: one bus each (--channel can0 --channel can1)")
    p.add_argument("--buses", type=int, default=None, metavar="N",
                   help="drives split across N buses (default 1, or one per --channel; virtual: private channels)")
    p.add_argument("--nodes-per-bus", type=int, nargs="+", default=None, metavar="N",
                   help="drives on each bus in leg order (default an even split: 3 3 on two buses)")
    p.add_argument("--bitrate", type=int, default=None, help="nominal bit/s (default 1000000)")
    p.add_argument("--fd", action=argparse.BooleanOptionalAction, default=None,
                   help="CAN FD: every frame in FD format with bit-rate switch (docs/hil.md, CAN FD)")
    p.add_argument("--data-bitrate", type=int, default=None, metavar="BIT/S",
                   help="CAN FD data-phase bit/s (default 5000000)")
    p.add_argument("--drives", choices=DRIVES, default=None, help="simulated (default) or external (real drives on the bus)")
    p.add_argument("--node-ids", type=int, nargs=6, default=None, metavar="ID", help="node ids of legs 1..6 (default 1..6)")
    p.add_argument("--pdo-mapping", choices=MAPPING_NAMES, default=None,
                   help="cyclic PDOs: csp-ff (default: CiA 402 objects with force feed-forward and torque actual), "
                        "csp (6 + 6 bytes), vendor (with the SYNC counter echo 0x2001)")
    p.add_argument("--max-bus-load", type=float, default=None, metavar="FRACTION",
                   help="refuse a schedule above this nominal bus load (default 0.8); above 1 forces an overloaded bus")
    p.add_argument("--drive-eds", metavar="FILE", default=None,
                   help="the drives' EDS/DCF: what the master may write, and the simulated drives' object dictionary "
                        "(default: the shipped standard-only CiA 402 drive)")
    p.add_argument("--drive-profiles", metavar="FILE", default=None,
                   help="TOML of [[profile]] tables matched by 0x1018 identity, before the shipped ones (docs/files.md)")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="TOML with a [hil] table (HilSettings keys) and optionally faults = [\"SPEC\", ...]")
    p.add_argument("--solver", choices=METHODS, default="rti", help="NMPC solver (default rti)")
    p.add_argument("--nmpc-worker", action=argparse.BooleanOptionalAction, default=None,
                   help="run the NMPC in a worker process (AsyncNMPC: one NMPC interval of latency, compensated); "
                        "default: with --realtime, which needs it, yes; in lockstep no (faster with it)")
    p.add_argument("--can-log", default="can.log", metavar="NAME", help=f"CAN log file name in DIR ({', '.join(CAN_LOG_SUFFIXES)})")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--force", action="store_true", help="write into a folder that holds another command's results")
    p.set_defaults(run=run_hil_command)


def nmpc_worker(args: argparse.Namespace) -> bool:
    """Whether the NMPC runs in a worker process: as asked, else in real time only (in process,
    the NMPC step's cycle overruns the 1 ms drive cycle)."""
    return bool(args.realtime) if args.nmpc_worker is None else bool(args.nmpc_worker)


def cycles_text(t: Any, stop: dict[str, Any], cycle: float) -> str:
    """The cycles of a HIL run split at the stop: "1.000 s, 500 cycles of 2 ms, then the
    controlled stop: 47 cycles (0.094 s)"; a run stopped early says when and why. ``t``: the
    log's time column, ``stop``: the summary's."""
    at = stop.get("time")
    run = len(t) if at is None else int(sum(1 for v in t if v < at - 1e-12))
    tail = len(t) - run
    head = f"{run * cycle:.3f} s, {plural(run, 'cycle')} of {cycle * 1e3:g} ms"
    if at is not None and not stop.get("normal_end", True):
        head = f"stopped at t = {at:.3f} s ({stop['reason']}) after {plural(run, 'cycle')} of {cycle * 1e3:g} ms"
    return head + (f", then the controlled stop: {plural(tail, 'cycle')} ({tail * cycle:.3f} s)" if tail else "")


def run_hil_command(args: argparse.Namespace) -> int:
    from hexapod.controller.report import margins_text
    from hexapod.controller.runtime import EndKind
    from hexapod.controller.scenario import load_scenario
    from hexapod.hil.faults import parse_fault
    from hexapod.hil.report import check_can_log, check_fault_times, run_scenario
    from hexapod.hil.profiles import load_profiles
    from hexapod.hil.runner import check_descriptions
    from hexapod.hil.schedule import check_schedules
    from hexapod.models.exceptions import InputError
    from hexapod.hil.settings import read_hil_config

    # every input is checked before anything is written or any bus is opened
    scenario = load_scenario(args.scenario, machine=args.machine, reference=args.reference)
    duration = scenario.duration if args.duration is None else args.duration
    out = checked_run(duration, args.out, "hil", scenario.machine.drive_cycle, args.force,
                      "--duration" if args.duration is not None else f"scenario {args.scenario!r}: duration")
    channel, channels, buses = None, None, args.buses
    if args.channel is not None and len(args.channel) == 1 and (buses is None or buses == 1):
        channel = args.channel[0]
    elif args.channel is not None:
        channels = tuple(args.channel)
        if buses is None:
            buses = len(channels)
    settings, faults = read_hil_config(args.config, interface=args.interface, channel=channel, channels=channels,
                                       buses=buses, nodes_per_bus=tuple(args.nodes_per_bus) if args.nodes_per_bus else None,
                                       bitrate=args.bitrate, fd=args.fd, data_bitrate=args.data_bitrate,
                                       drives=args.drives, node_ids=tuple(args.node_ids) if args.node_ids else None,
                                       pdo_mapping=args.pdo_mapping, max_bus_load=args.max_bus_load,
                                       drive_eds=args.drive_eds, drive_profiles=args.drive_profiles)
    faults += [parse_fault(s, settings.node_ids) for s in args.fault]
    if settings.drives == "external" and not args.realtime:
        raise InputError("--drives external needs --realtime: real drives run on their own clock, "
                         "a lockstep master would run against them unpaced")
    machine = scenario.machine
    settings.check_machine(machine.limits, machine.drive_cycle)
    check_can_log(args.can_log, "--can-log")
    check_fault_times(faults, duration)
    loads, warnings = check_schedules(settings, machine.drive_cycle)  # before any bus is opened
    check_descriptions(settings)  # the drives' EDS files have what the master needs
    if settings.drive_profiles is not None:
        load_profiles(settings.drive_profiles)
    for load in loads:
        which = f" bus {load.bus + 1} (nodes {', '.join(map(str, load.nodes))})" if len(loads) > 1 else ""
        print(f"bus load{which}: {load.describe()}")
    for warning in warnings:
        print(warning)
    run = run_scenario(scenario, settings, out=out, solver=args.solver, duration=duration, realtime=args.realtime,
                       nmpc_worker=nmpc_worker(args), faults=faults, can_log=args.can_log)
    s, t = run.summary, run.summary["timing"]
    rms, rms_angle = s.get("rms_position_error"), s.get("rms_orientation_error")
    print(f"hil {run.result.mode} {scenario.name} on {settings.interface}: {cycles_text([k * machine.drive_cycle for k in range(s['cycles'])], s['stop'], machine.drive_cycle)}; "
          f"frames sent {s['frames']['sent']:,}, received {s['frames']['received']:,}, lost {s['frames']['lost']:,}; "
          f"{plural(len(s['events']), 'event')}")
    if rms is not None:
        over = ("over the run, not the stop after it" if s["stop"].get("normal_end", True)
                else "the stop included")
        print(f"  rms tracking error {rms * 1e3:.3f} mm, {math.degrees(rms_angle):.3f} deg ({over})")
    print(f"  {margins_text(s['max_violation'])}")
    if args.realtime:
        print(f"  timing: period mean {t['period_mean'] * 1e3:.3f} ms (min {t['period_min'] * 1e3:.3f} ms, max {t['period_max'] * 1e3:.3f} ms), "
              f"jitter p99 {t['jitter_p99'] * 1e6:.0f} us, deadline misses {t['deadline_misses']}")
    else:
        print(f"  timing (lockstep, no deadline): compute time per cycle mean {t['period_mean'] * 1e3:.3f} ms "
              f"(min {t['period_min'] * 1e3:.3f} ms, max {t['period_max'] * 1e3:.3f} ms)")
    for line in setup_lines(s.get("setup", {})):
        print(line)
    print(f"report: {out}")
    for path in run.paths:
        print(f"  wrote {path}")
    stop = s["stop"]
    ending = run.result.ending
    return run_ending((stop["time"], stop["reason"]) if stop["reason"] and not stop["normal_end"] else None,
                      ending is not None and ending.kind is EndKind.INTERRUPTED)


def setup_lines(setup: dict[Any, dict[str, Any]]) -> list[str]:
    """The console lines of the set-up: per group of nodes alike, the profile, the mode, homing,
    and the optional objects skipped because the drive's description lacks them."""
    from hexapod.hil.protocol import MODE_NAMES

    groups: dict[str, list[str]] = {}
    for nid, rec in setup.items():
        text = f"profile {rec['profile']!r}, mode {rec['mode']} ({MODE_NAMES.get(rec['mode'], '?')})"
        if rec.get("homing_method") is not None:
            text += f", homed (method {rec['homing_method']})"
        if rec["skipped"]:
            text += f"; skipped, not in the drive's description: {', '.join(rec['skipped'])}"
        groups.setdefault(text, []).append(str(nid))
    return [f"set-up: node{'s' if len(ids) > 1 else ''} {', '.join(ids)}: {text}" for text, ids in groups.items()]
