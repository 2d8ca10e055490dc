"""Start-up: the command imports only what it uses (the timing is benchmarks/bench_startup.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("numpy", "casadi", "scipy", "filterpy", "matplotlib", "dask", "distributed", "can", "canopen", "ruckig", "osqp")

PROBE = """
import contextlib, io, json, sys
from hexapod.cli.main import main
with contextlib.redirect_stdout(io.StringIO()):
    try:
        code = main(sys.argv[1:])
    except SystemExit as e:
        code = e.code
print(json.dumps([code, sorted({m.split(".")[0] for m in sys.modules} | {m for m in sys.modules if m.startswith("hexapod.")})]))
"""


def _imported(*argv: str) -> tuple[int, set[str]]:
    res = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    code, modules = json.loads(res.stdout.splitlines()[-1])
    return code, set(modules)


def test_help_imports_no_command_and_no_library():
    code, modules = _imported("--help")
    assert code == 0
    assert not modules & set(HEAVY), sorted(modules & set(HEAVY))
    assert not {m for m in modules if m.startswith(("hexapod.cli.", "hexapod.models", "hexapod.controller"))} - {"hexapod.cli.main"}


@pytest.mark.parametrize("argv, allowed", [
    (("analyze", "--pose", "0", "0", "0.40", "0", "0", "0"), {"numpy", "casadi"}),
    (("simulate", "--help"), {"numpy", "casadi", "scipy", "osqp", "ruckig"}),  # what the closed loop uses
])
def test_a_command_imports_what_it_uses(argv, allowed):
    code, modules = _imported(*argv)
    assert code == 0
    assert modules & set(HEAVY) <= allowed, sorted(modules & set(HEAVY) - allowed)
    assert "filterpy" not in modules  # only the reference EKF engine imports it
