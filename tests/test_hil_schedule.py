"""The bus load of a HIL schedule, computed before any bus is opened, against frame bits counted
by hand (classical CAN, 11-bit identifier: SOF, 11 id, RTR, IDE, r0, 4 DLC, 8 n data, 15 CRC,
CRC delimiter, ACK slot and delimiter, 7 EOF = 44 + 8 n, plus 3 intermission; stuff bits at
most one per four bits after the first five of the 34 + 8 n stuffed ones)."""

from __future__ import annotations

import errno

import can
import pytest

from hexapod.cli.main import main
from hexapod.hil import HilSettings
from hexapod.hil.schedule import WARN_LOAD, check_schedule, schedule_load
from hexapod.models import load_machine
from hexapod.models.exceptions import InputError


@pytest.fixture(scope="module")
def machine():
    return load_machine()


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


def test_external_drives_need_real_time(tmp_path, capsys):
    code = main(["hil", "figure8", "--drives", "external", "--out", str(tmp_path / "o")])
    assert code == 2 and "--drives external needs --realtime" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


class _QueueFull(can.BusABC):
    """A virtual bus handle whose transmit queue is full for the next ``full`` sends."""

    def __init__(self, channel: str, full: int, error: can.CanError | None = None):
        self._inner = can.Bus(interface="virtual", channel=channel)
        self.full, self.error = full, error
        super().__init__(channel=channel)

    def send(self, msg, timeout=None):
        if self.full > 0:
            self.full -= 1
            raise self.error or can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self._inner.recv(timeout), False

    def shutdown(self):
        self._inner.shutdown()
        super().shutdown()


@pytest.mark.parametrize("full, error, arrive, queue_full, lost, failed", [
    (1, None, 6, 1, 0, False),   # one ENOBUFS: retried, every RPDO arrives
    (2, None, 5, 1, 1, False),   # still full on the retry: that frame is lost, the others go
    (1, can.CanOperationError("bus-off"), 0, 0, 0, True),   # anything else: the bus failed
])
def test_full_transmit_queue_is_a_lost_frame_not_bus_off(machine, full, error, arrive, queue_full, lost, failed):
    from hexapod.hil.master import Cia402Master

    channel = f"test-enobufs-{full}-{failed}"
    bus, other = _QueueFull(channel, full, error), can.Bus(interface="virtual", channel=channel)
    try:
        master = Cia402Master(HilSettings(), machine.limits, machine.drive_cycle, bus)
        master.send_setpoints(0x0F, [0.1] * 6, [0.0] * 6)
        got = []
        while (msg := other.recv(0.0)) is not None:
            got.append(msg.arbitration_id)
        assert len(got) == arrive and all(0x201 <= cob <= 0x206 for cob in got)
        assert (master.tx_queue_full, master.tx_lost, master.bus_failure is not None) == (queue_full, lost, failed)
    finally:
        bus.shutdown()
        other.shutdown()
