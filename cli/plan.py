"""``hexapod plan`` and ``hexapod move``: offline trajectories and the virtual move."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any


from hexapod.models import Model, load_machine
from hexapod.models.exceptions import InputError
from hexapod.planner import PLANNERS, load_timed_samples, load_trajectory, plan_samples, plan_waypoints, virtual_move
from hexapod.planner.output import write_plan

from .analyze import parse_pose

EXIT_INFEASIBLE = 1


def add_parser(sub: Any) -> None:
    p = sub.add_parser("plan")
    p.add_argument("trajectory", nargs="?", metavar="TRAJ.toml", help="waypoint file (see examples/plan_*.toml)")
    p.add_argument("--poses", metavar="FILE.csv", help="timed platform samples t,x,y,z,roll,pitch,yaw (s, m, deg) instead of waypoints")
    p.add_argument("--sample-rate", type=float, default=None, help="Hz (default: the trajectory file's, else 1000)")
    p.add_argument("--machine", metavar="FILE", default=None, help="machine TOML (default: the trajectory's, else reference)")
    p.add_argument("--planner", choices=PLANNERS, default=None, help="cartesian (path followed exactly; default), joint (ruckig), optimal")
    p.add_argument("--optimal", action="store_true", help="the same as --planner optimal")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(run=run_plan)

    m = sub.add_parser("move")
    m.add_argument("target", nargs=6, metavar=("X", "Y", "Z", "ROLL", "PITCH", "YAW"), help="target pose (m, deg)")
    m.add_argument("--from", dest="current", nargs=6, metavar=("X", "Y", "Z", "ROLL", "PITCH", "YAW"), default=None,
                   help="current pose (m, deg; default: the machine's home)")
    m.add_argument("--planner", choices=("cartesian", "joint"), default="cartesian")
    m.add_argument("--machine", metavar="FILE", default=None)
    m.add_argument("--json", action="store_true", help="print the report as JSON")
    m.add_argument("--out", metavar="DIR", default=None, help="also write profile.csv, report.json, profile.png")
    m.set_defaults(run=run_move)


def run_plan(args: argparse.Namespace) -> int:
    if (args.trajectory is None) == (args.poses is None):
        raise InputError("give either a trajectory file TRAJ.toml or --poses FILE.csv")
    if args.sample_rate is not None and not (math.isfinite(args.sample_rate) and 1 <= args.sample_rate <= 100_000):
        raise InputError(f"--sample-rate = {args.sample_rate!r} Hz: expected 1 <= rate <= 100000")
    planner = "optimal" if args.optimal else args.planner
    machine = load_machine(args.machine) if args.machine else None
    if args.poses:
        if planner not in (None, "cartesian"):
            raise InputError(f"--planner {planner}: timed samples are followed as given (cartesian only)")
        samples = load_timed_samples(args.poses)
        machine = machine or load_machine()
        rate = args.sample_rate or 1000.0
        model = Model(machine)
        plan = plan_samples(model, samples, rate)
    else:
        wp = load_trajectory(args.trajectory, machine)
        if args.sample_rate is not None:
            from dataclasses import replace

            wp = replace(wp, sample_rate=args.sample_rate)
        rate = wp.sample_rate
        model = Model(wp.machine)
        plan = plan_waypoints(model, wp, planner or wp.planner or "cartesian")
    report = plan.report(model, rate)
    paths = write_plan(plan, report, Path(args.out), model)
    _print_summary(plan, report)
    for path in paths:
        print(f"  wrote {path}")
    return 0 if plan.ok else EXIT_INFEASIBLE


def _print_summary(plan, report: dict[str, Any]) -> None:
    verdict = "feasible" if plan.ok else "NOT feasible"
    print(f"{report['planner']}: {verdict}, duration {report['duration']:.4f} s, {report['samples']} samples at {report['sample_rate']:g} Hz")
    mx = report["maxima"]
    for key, unit in (("velocity", "m/s"), ("acceleration", "m/s^2"), ("jerk", "m/s^3")):
        v = mx[key]
        if v["value"] is not None:
            print(f"  max |{key}| {v['value']:.4g} {unit} (limit {v['limit']:g}, leg {v['leg']})")
    if mx["alpha"]["value"] is not None:
        print(f"  max alpha {math.degrees(mx['alpha']['value']):.2f} deg (limit {math.degrees(mx['alpha']['limit']):g}); "
              f"min sigma*det(E) {mx['sigma_det_E']['value']:.4g} m^3 (limit {mx['sigma_det_E']['limit']:g})")
    if report["path_deviation"]:
        d = report["path_deviation"]
        print(f"  deviation from the straight path: {d['max_position_error'] * 1e3:.3f} mm, {math.degrees(d['max_angle_error']):.3f} deg")
    for note in report["notes"]:
        print(f"  note: {note}")
    if report["first_violation"]:
        v = report["first_violation"]
        leg = "" if v["leg"] is None else f" leg {v['leg']}"
        print(f"  first violation: {v['quantity']}{leg} at t = {v['time']:.4f} s (sample {v['sample']}, segment {v['segment']}): "
              f"value {v['value']:.6g}, limit {v['limit']:.6g}; {len(report['violations'])} violation(s) in all")


def run_move(args: argparse.Namespace) -> int:
    machine = load_machine(args.machine)
    target = parse_pose(args.target)
    current = parse_pose(args.current) if args.current else machine.home.copy()
    model = Model(machine)
    plan = virtual_move(model, current, target, args.planner)
    report = plan.report(model, 1000.0)
    if args.out:
        write_plan(plan, report, Path(args.out), model)
    if args.json:
        print(json.dumps({k: v for k, v in report.items()}, allow_nan=False))
    else:
        _print_summary(plan, report)
    return 0 if plan.ok else EXIT_INFEASIBLE
