"""The ``hexapod`` command: wires the packages together, holds no engineering logic.

Exit status: 0 success (an infeasible pose is a normal answer), 2 bad input (one line on
stderr, nothing written).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from hexapod import __version__
from hexapod.models.exceptions import HexapodError, InputError

from . import analyze, hil, plan, simulate, sweep, workspace

EXIT_OK = 0
EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse's own convention)
        self.exit(EXIT_BAD_INPUT, f"hexapod: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="hexapod", description="Planning and model-predictive control for 6-PUS manipulators.")
    parser.add_argument("--version", action="version", version=f"hexapod-mpc {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    analyze.add_parser(sub)
    workspace.add_parser(sub)
    sweep.add_parser(sub)
    plan.add_parsers(sub)
    simulate.add_parser(sub)
    hil.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args))
    except InputError as err:
        print(f"hexapod: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except HexapodError as err:
        print(f"hexapod: error: {err}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # e.g. piped into head
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
