"""The bus load of a HIL schedule, computed before any bus is opened, against frame bits counted
by hand (classical CAN, 11-bit identifier: SOF, 11 id, RTR, IDE, r0, 4 DLC, 8 n data, 15 CRC,
CRC delimiter, ACK slot and delimiter, 7 EOF = 44 + 8 n, plus 3 intermission; stuff bits at
most one per four bits after the first five of the 34 + 8 n stuffed ones)."""

from __future__ import annotations

import pytest

from hexapod.cli.main import main
from hexapod.hil import HilSettings
from hexapod.hil.schedule import WARN_LOAD, check_schedule, schedule_load
from hexapod.models.exceptions import InputError


def _bits(n: int) -> tuple[int, int]:
    fields = 1 + 11 + 1 + 1 + 1 + 4 + 8 * n + 15 + 1 + 1 + 1 + 7 + 3
    stuffed = 1 + 11 + 1 + 1 + 1 + 4 + 8 * n + 15  # SOF .. CRC
    return fields, fields + (stuffed - 1) // 4


def _by_hand(cycle: float, rpdo: int, tpdos: list[int], nodes: int = 6, heartbeat: float = 0.010) -> tuple[float, float]:
    frames = [(1, 1.0), (rpdo, nodes)] + [(n, nodes) for n in tpdos] + [(1, (nodes + 1) * cycle / heartbeat)]
    nominal = sum(_bits(n)[0] * k for n, k in frames)
    worst = sum(_bits(n)[1] * k for n, k in frames)
    return nominal / (1e6 * cycle), worst / (1e6 * cycle)


@pytest.mark.parametrize("mapping, cycle, rpdo, tpdos", [
    ("vendor", 0.001, 8, [7, 7]),   # the old 1 ms schedule: 2.0 / 2.42 of the bus
    ("vendor", 0.002, 8, [7, 7]),
    ("csp-ff", 0.002, 8, [8]),
    ("csp", 0.002, 6, [6]),
    ("csp", 0.001, 6, [6]),
])
def test_load_is_the_frames_bits_by_hand(mapping, cycle, rpdo, tpdos):
    load = schedule_load(HilSettings(pdo_mapping=mapping), cycle)
    nominal, worst = _by_hand(cycle, rpdo, tpdos)
    assert load.nominal == pytest.approx(nominal, rel=1e-12) and load.worst_case == pytest.approx(worst, rel=1e-12)
    assert load.frames == pytest.approx(1 + 6 * (1 + len(tpdos)) + 7 * cycle / 0.010)


def test_the_old_schedule_is_refused_naming_its_load_and_one_that_fits():
    old = HilSettings(pdo_mapping="vendor")
    with pytest.raises(InputError) as err:
        check_schedule(old, 0.001)
    msg = str(err.value)
    assert "200 % nominal" in msg and "242 % with worst-case stuffing" in msg and "hil.max_bus_load = 80 %" in msg
    # the schedule it names does fit
    suggestion = msg.split("a schedule that fits: ")[1]
    name = suggestion.split("'")[1]
    cycle = float(suggestion.split("cycle = ")[1].split(" ")[0]) if "cycle = " in suggestion else 0.001
    assert schedule_load(HilSettings(pdo_mapping=name), cycle).nominal <= WARN_LOAD
    # forced by an explicit override it passes, with the warning
    load, warning = check_schedule(HilSettings(pdo_mapping="vendor", max_bus_load=2.5), 0.001)
    assert load.nominal > 1 and warning and "200 %" in warning


def test_default_schedule_fits_with_a_warning_above_60_percent():
    load, warning = check_schedule(HilSettings(), 0.002)
    assert WARN_LOAD < load.nominal <= 0.80 and warning
    assert check_schedule(HilSettings(), 0.004)[1] is None


def test_cli_refuses_a_1_ms_machine_before_writing_anything(tmp_path, capsys):
    from hexapod.models.machine import reference_machine_path

    text = reference_machine_path().read_text()
    lines = [("cycle = 0.001" if line.startswith("cycle =") else line) for line in text.splitlines()]
    machine = tmp_path / "fast.toml"
    machine.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    code = main(["hil", "figure8", "--duration", "0.1", "--machine", str(machine), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "bus load 143 % nominal" in err and "1 ms cycle" in err and "a schedule that fits" in err
    assert not out.exists() or not any(out.iterdir())
