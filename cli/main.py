"""The ``hexapod`` command: wires the packages together, holds no engineering logic.

Exit status: 0 success (an infeasible pose is a normal answer), 2 bad input (one line on
stderr, nothing written).

Each command lives in a module of this package with ``add_parser(sub)``; only the module of
the command being run is imported (``hexapod --help`` imports none of them, so it does not
wait for CasADi, SciPy or python-can). The help line of each command is in :data:`COMMANDS`.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

from hexapod import __version__

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130

COMMANDS: dict[str, tuple[str, str]] = {
    "analyze": ("analyze", "inverse kinematics, det(E), pressure angles and every limit at given poses"),
    "fk": ("fk", "forward kinematics: the pose of six slider positions, its assembly mode, or every mode"),
    "calibrate": ("calibrate", "identify the per-leg geometry from measured poses (laser tracker) and slider readings"),
    "workspace": ("workspace", "map of the (x, y) positions where every limit holds, at a height and orientation"),
    "sweep": ("sweep", "design sweep over H1..H4 and its Pareto-optimal designs (Section 3)"),
    "plan": ("plan", "validate a platform motion and produce the actuator profiles"),
    "move": ("plan", "virtual move: can the machine go to TARGET from the current pose, and how"),
    "simulate": ("simulate", "closed-loop NMPC simulation of a scenario (no CAN)"),
    "hil": ("hil", "hardware in the loop: NMPC + estimator + CiA 402 drives over CAN"),
}
"""command: (module of hexapod.cli that adds its parser, help line)."""


def run_ending(stop: tuple[float, str] | None, interrupted: bool) -> int:
    """The exit status of a closed-loop run whose files are written: 130 and one line on stderr
    when Ctrl-C ended it, 1 and ``STOPPED at t = ... s: reason`` when the supervisor or the
    controller stopped it before its end, else 0."""
    if interrupted:
        print(f"interrupted at t = {stop[0] if stop else 0.0:.3f} s", file=sys.stderr)
        return EXIT_INTERRUPTED
    if stop is not None:
        print(f"STOPPED at t = {stop[0]:.3f} s: {stop[1]}")
        return 1
    return EXIT_OK


def checked_run(duration: float | None, out: str) -> Path:
    """The output folder of a closed-loop run (``simulate``, ``hil``), its duration checked."""
    from hexapod.models.exceptions import InputError

    if duration is not None and not (duration > 0 and duration <= 3600):
        raise InputError(f"--duration = {duration!r} s: expected 0 < duration <= 3600 s")
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise InputError(f"--out {str(path)!r}: exists and is not a folder")
    return path


class _Formatter(argparse.HelpFormatter):
    def _format_action_invocation(self, action: argparse.Action) -> str:
        if not action.option_strings and isinstance(action.metavar, tuple):  # argparse wants one name here
            return " ".join(action.metavar)
        return super()._format_action_invocation(action)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> None:  # one line, exit 2 (argparse's own convention)
        self.exit(EXIT_BAD_INPUT, f"hexapod: error: {message}\n")


class _Commands:
    """The sub-parsers, each with its help line from :data:`COMMANDS`."""

    def __init__(self, action: argparse._SubParsersAction):
        self.action = action

    def add_parser(self, name: str, **kwargs) -> argparse.ArgumentParser:
        kwargs.setdefault("help", COMMANDS[name][1])
        return self.action.add_parser(name, **kwargs)


def build_parser(commands: Iterable[str] | None = None) -> argparse.ArgumentParser:
    """The parser with the full options of ``commands`` (default: all); the others by name only."""
    parser = _Parser(prog="hexapod", description="Planning and model-predictive control for 6-PUS manipulators.")
    parser.add_argument("--version", action="version", version=f"hexapod-mpc {__version__}")
    sub = _Commands(parser.add_subparsers(dest="command", required=True, parser_class=_Parser))
    modules = {COMMANDS[c][0] for c in (COMMANDS if commands is None else commands) if c in COMMANDS}
    for name, (module, _) in COMMANDS.items():
        if module in modules:
            importlib.import_module(f"{__package__}.{module}").add_parser(sub)
            modules.discard(module)
        elif name not in sub.action.choices:
            sub.add_parser(name)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)  # the top level has no option with a value
    args = build_parser([command] if command else []).parse_args(argv)
    from hexapod.models.exceptions import HexapodError, InputError

    try:
        return int(args.run(args))
    except HexapodError as err:
        print(f"hexapod: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT if isinstance(err, InputError) else 1
    except BrokenPipeError:  # e.g. piped into head
        return EXIT_OK
    except KeyboardInterrupt:  # outside a run's cycles (those end the run and save it: run_ending)
        print("hexapod: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
