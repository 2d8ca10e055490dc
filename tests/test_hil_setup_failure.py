"""A HIL run whose set-up fails (the bus is off, no drive answers) is a well-formed request whose
answer is "no": exit 1, and its files are written all the same -- the CAN log with every frame
the master sent before it gave up (decoded here per CiA 301), and a summary saying why."""

from __future__ import annotations

import json

import can

from hexapod.cli.main import main
from hexapod.hil.protocol import standard_eds_path

NMT_RESET_COMMUNICATION = 0x82
"""CiA 301 NMT command specifier."""


def test_bus_off_from_the_start_fails_set_up_with_its_files_written(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["hil", "--fault", "bus-off:at=0", "--duration", "0.05", "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert "bus-off" in captured.err and len(captured.err.strip().splitlines()) == 1
    assert "Traceback" not in captured.err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] is True and summary["stopped"] is True and summary["cycles"] == 0
    assert summary["error_kind"] == "BusError" and "bus-off" in summary["error"]
    assert (out / "can.log").is_file() and f"wrote {out / 'can.log'}" in captured.out
    assert not list(out.glob(".staging.*"))


def test_external_drives_that_never_boot_leave_the_master_s_nmt_resets_in_the_can_log(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["hil", "--drives", "external", "--realtime", "--drive-eds", str(standard_eds_path()), "--duration", "0.01",
            "--out", str(out)]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "no boot-up message" in err and "missing: 1, 2, 3, 4, 5, 6" in err
    frames = [m for m in can.LogReader(str(out / "can.log")) if m.arbitration_id == 0x000]
    assert frames and all(bytes(m.data)[0] == NMT_RESET_COMMUNICATION for m in frames)
    targets = [bytes(m.data)[1] for m in frames]
    assert targets[0] == 0  # the first to every node, then to each silent one
    assert sorted(set(targets[1:])) == [1, 2, 3, 4, 5, 6]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["error_kind"] == "ConfigurationError" and summary["drives"] == "external"
