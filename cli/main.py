"""The ``hexapod`` command: wires the packages together, holds no engineering logic.

Exit status (README.md): 0 done and every limit holds (``analyze``: the report printed, an
infeasible pose is a normal answer); 1 a well-formed request whose answer is no (an infeasible
plan, an unreachable target, a stopped run), its report written; 2 bad input or an output that
cannot be written (one line on stderr, nothing created or changed); 130 interrupted (what was
finished is kept, one line on stderr). No traceback reaches the console unless ``--debug``.

Each command lives in a module of this package with ``add_parser(sub)``; only the module of
the command being run is imported (``hexapod --help`` imports none of them, so it does not
wait for CasADi, SciPy or python-can). The help line of each command is in :data:`COMMANDS`.
"""

from __future__ import annotations

import argparse
import importlib
import math
import re
import sys
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path

from hexapod import __version__

EXIT_OK = 0
EXIT_NO = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130

RESULT_FILES: dict[str, tuple[str, ...]] = {
    "workspace": ("workspace.csv", "workspace.png", "home.json", "report.html"),
    "plan": ("profile.csv", "report.json", "profile.png", "report.html"),
    "sweep": ("designs.csv", "pareto.csv", "pareto.png", "summary.json", "progress.csv", "study.json", "report.html"),
    "simulate": ("log.csv", "summary.json", "tracking.png", "constraints.png", "report.html"),
    "hil": ("can.log", "loop.csv", "summary.json", "tracking.png", "hil.png", "report.html"),
}
"""The result files each command writes into its ``--out`` (``move --out`` writes plan's)."""

_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)(e[+-]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)
"""What argparse takes for a negative number rather than an option (its own pattern misses
``-1e-3`` and ``-inf``)."""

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


def plural(n: int, noun: str, many: str | None = None) -> str:
    """``1 worker``, ``2 workers``, ``1,024 designs`` (``many``: an irregular plural)."""
    return f"{n:,} {noun if n == 1 else (many or noun + 's')}"


def output_folder(out: str, command: str, force: bool = False) -> Path:
    """``--out`` of ``command``, checked before the work (see
    :func:`hexapod.models.fileio.check_output_folder`): another command's results in it are
    refused unless ``force``."""
    from hexapod.models.fileio import check_output_folder

    own = RESULT_FILES[command]
    foreign = {n for c, names in RESULT_FILES.items() if c != command for n in names}
    return check_output_folder(out, own=own, foreign=foreign, force=force)


def number(text: str) -> float:
    """An argparse type: a finite decimal number (no ``1_000``, no inf or nan)."""
    try:
        if "_" in text:
            raise ValueError(text)
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not finite")
    return value


def whole(text: str) -> int:
    """An argparse type: a whole number written in at most 18 digits."""
    t = text.strip()
    if not re.fullmatch(r"[+-]?\d{1,18}", t):
        raise argparse.ArgumentTypeError(f"{text[:40]!r}{' ...' if len(text) > 40 else ''} is not a whole number "
                                         "(at most 18 digits)")
    return int(t)


MAX_RUN_CYCLES = {"simulate": 10_000_000, "hil": 4_000_000}
"""Most drive cycles of one closed-loop run (docs/outputs.md, "Long runs"). Both commands stream
their logs and keep memory that does not grow with the cycles (the plots' envelope, the cycle
times' histogram; 8 bytes an NMPC solve time): the bounds are the size of the files written
during the run, about 0.6 kB a cycle for ``simulate`` (6 GB) and 1.6 kB a cycle for ``hil``
(loop.csv, setpoints.csv, drives.csv and the CAN log: 6.4 GB)."""


def checked_run(duration: float | None, out: str, command: str | None = None, drive_cycle: float | None = None,
                force: bool = False, what: str = "--duration") -> Path:
    """The output folder of a closed-loop run (``simulate``, ``hil``; ``calibrate``: a folder,
    no more), checked before the work (:func:`output_folder`, ``force``), and its duration (s)
    with at most :data:`MAX_RUN_CYCLES` drive cycles of ``drive_cycle`` (``what``: where the
    duration comes from, for the message). Prints one note on
    stderr per folder an earlier run of ``out`` left unfinished (killed: its streamed logs)."""
    from hexapod.models.exceptions import InputError
    from hexapod.models.fileio import unfinished_runs

    if duration is not None:
        if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
            raise InputError(f"{what} = {duration!r} s: expected a number > 0 s")
        limit = MAX_RUN_CYCLES.get(command or "")
        if limit is not None and drive_cycle:
            cycles = duration / drive_cycle
            if cycles > limit:
                many = f"{cycles:,.0f}" if cycles < 1e18 else "more than 10^18"
                raise InputError(f"{what} = {duration!r} s: {many} drive cycles of {drive_cycle:g} s; expected at "
                                 f"most {limit:,} cycles ({limit * drive_cycle:g} s) in one {command} run")
            if cycles < 0.5:  # the run's cycles are the nearest whole number: none
                raise InputError(f"{what} = {duration!r} s: shorter than one drive cycle; expected at least "
                                 f"{drive_cycle:g} s")
    if command is None:
        path = Path(out)
        if path.exists() and not path.is_dir():
            raise InputError(f"--out {str(path)!r}: exists and is not a folder")
        return path
    path = output_folder(out, command, force)
    for folder in unfinished_runs(path):
        names = ", ".join(sorted(p.name for p in folder.iterdir() if p.is_file()))
        print(f"hexapod: note: {folder} holds the files of a run that did not end ({names}: its log up to the "
              "last flushed cycle); left as it is", file=sys.stderr)
    return path


def _words(action: argparse.Action) -> tuple[str, ...] | None:
    """The names of a positional with several values, given as one metavar ``"X Y Z"``
    (argparse cannot name a positional by a tuple in its errors)."""
    m = action.metavar
    if not action.option_strings and isinstance(m, str) and isinstance(action.nargs, int) and len(m.split()) == action.nargs > 1:
        return tuple(m.split())
    return None


class _Formatter(argparse.HelpFormatter):
    def _metavar_formatter(self, action: argparse.Action, default_metavar: str):
        words = _words(action)
        if words is not None:
            return lambda size: words
        return super()._metavar_formatter(action, default_metavar)

    def _format_action_invocation(self, action: argparse.Action) -> str:
        if _words(action) is not None:
            return action.metavar  # type: ignore[return-value]
        return super()._format_action_invocation(action)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", _Formatter)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NUMBER  # -1e-3, -inf are values (then checked by the option's type)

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
    parser.add_argument("--debug", action="store_true", help="show the traceback of an unexpected error")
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
    try:
        args = build_parser([command] if command else []).parse_args(argv)
    except KeyboardInterrupt:
        print("hexapod: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    from hexapod.models.exceptions import HexapodError, InputError
    from hexapod.models.fileio import output_error

    try:
        with warnings.catch_warnings():
            if not args.debug:  # numpy's overflow/invalid warnings: non-finite results are checked and named
                warnings.simplefilter("ignore", RuntimeWarning)
            return int(args.run(args))
    except HexapodError as err:
        print(f"hexapod: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT if isinstance(err, InputError) else EXIT_NO
    except BrokenPipeError:  # e.g. piped into head
        return EXIT_OK
    except KeyboardInterrupt:  # outside a run's cycles (those end the run and save it: run_ending)
        print("hexapod: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as err:  # an output that cannot be written: a full disk, a read-only folder
        if args.debug:
            raise
        print(f"hexapod: error: {output_error(err)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as err:  # a defect: one line, the traceback with --debug
        if args.debug:
            raise
        print(f"hexapod: internal error: {type(err).__name__}: {str(err)[:300]} (--debug shows the traceback)",
              file=sys.stderr)
        return EXIT_NO


if __name__ == "__main__":
    sys.exit(main())
