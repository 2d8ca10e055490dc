"""Standard-only CiA 402 drives configured from their device description (EDS) and a drive profile.

The EDS files are made here from the shipped one by removing objects (or changing the supported
modes 0x6502); the checks read the CAN log the run wrote and decode the SDO requests with struct
per CiA 301, and compare with values computed by hand from the settings.
"""

from __future__ import annotations

import configparser
import re
import struct

import can
import numpy as np
import pytest

from hexapod.cli.main import main
from hexapod.controller.sim import Plant
from hexapod.hil import Cia402Master, DriveSimulator, HilSettings, run_hil
from hexapod.hil.baseline import PoseLoop
from hexapod.hil.description import check_description, load_description
from hexapod.hil.exceptions import ConfigurationError
from hexapod.hil.profiles import load_profiles
from hexapod.hil.protocol import eds_path, standard_eds_path
from hexapod.hil.servo import LinearRamp
from hexapod.models import Model, load_machine
from hexapod.models.exceptions import InputError


def _eds(tmp_path, name: str, remove: tuple[int, ...] = (), modes: int | None = None, source=None) -> str:
    """The shipped standard EDS without the objects ``remove`` (their sections and their entries
    in the object lists), with 0x6502 = ``modes`` if given."""
    cp = configparser.ConfigParser()
    cp.optionxform = str
    cp.read(standard_eds_path() if source is None else source)
    gone = {f"{i:04X}" for i in remove}
    for section in list(cp.sections()):
        if re.fullmatch(r"[0-9A-F]{4}(sub[0-9A-F]+)?", section) and section[:4] in gone:
            cp.remove_section(section)
    for listing in ("MandatoryObjects", "OptionalObjects", "ManufacturerObjects"):
        if listing in cp:
            kept = [v for k, v in cp[listing].items() if k != "SupportedObjects" and f"{int(v, 16):04X}" not in gone]
            cp[listing] = {"SupportedObjects": str(len(kept)), **{str(i + 1): v for i, v in enumerate(kept)}}
    if modes is not None:
        cp["6502"]["DefaultValue"] = f"0x{modes:08X}"
    path = tmp_path / name
    with open(path, "w") as f:
        cp.write(f, space_around_delimiters=False)
    return str(path)


def _sdo_downloads(path) -> list[tuple[int, int, int, bytes]]:
    """(node, index, sub, data) of every expedited SDO download request the master sent."""
    out = []
    for msg in can.LogReader(str(path)):
        cob, data = msg.arbitration_id, bytes(msg.data)
        if 0x601 <= cob <= 0x67F and not msg.is_rx and data and data[0] >> 5 == 1:
            size = 4 - ((data[0] >> 2) & 3) if data[0] & 0x01 else 4
            out.append((cob - 0x600, struct.unpack_from("<H", data, 1)[0], data[3], data[4:4 + size]))
    return out


def _run(tmp_path, settings: HilSettings, name="run.log", duration=0.04, **kwargs):
    machine = load_machine()
    model = Model(machine)
    writer = can.Logger(str(tmp_path / name))
    try:
        return run_hil(machine, lambda th: PoseLoop(model, th, [(0.0, machine.home)]), settings, duration=duration,
                       plant=Plant(machine), can_writer=writer, **kwargs)
    finally:
        writer.stop()


def test_a_drive_without_the_optional_objects_runs_and_reports_what_it_skipped(tmp_path):
    lacking = (0x1006, 0x1019, 0x6066, 0x6072, 0x6080)
    settings = HilSettings(drive_eds=_eds(tmp_path, "lean.eds", lacking))
    result = _run(tmp_path, settings)
    assert result.stop["normal_end"]
    for nid in settings.node_ids:
        skipped = {int(item[2:6], 16) for item in result.extra["setup"][nid]["skipped"]}
        assert skipped == set(lacking)
    written = {index for _, index, _, _ in _sdo_downloads(tmp_path / "run.log")}
    assert not written & set(lacking) and 0x6065 in written  # what it has is still written


def test_the_default_drive_is_scaled_by_the_factor_group_and_gets_no_manufacturer_object(tmp_path):
    lean = _eds(tmp_path, "lean.eds", (0x6072,))
    settings = HilSettings(node_eds=("", "", "", "", "", lean))  # leg 6 alone has a description of its own
    result = _run(tmp_path, settings)
    assert result.stop["normal_end"]
    assert [result.extra["setup"][nid]["skipped"] for nid in settings.node_ids] == [[]] * 5 + [["0x6072 (MAX_TORQUE)"]]
    downloads = _sdo_downloads(tmp_path / "run.log")
    assert not [d for d in downloads if 0x2000 <= d[1] <= 0x5FFF]
    node1 = {(index, sub): data for nid, index, sub, data in downloads if nid == 1}
    # by hand: feed 0x6092:1 = lead 10 mm / 0.1 um = 100000 position units per screw revolution
    assert struct.unpack("<I", node1[(0x6092, 1)])[0] == 100_000 and struct.unpack("<I", node1[(0x6092, 2)])[0] == 1
    # RPDO deadline 0x1400:05 = max_gap 10 cycles x 2 ms = 20 ms
    assert struct.unpack("<H", node1[(0x1400, 5)][:2])[0] == 20
    # max torque 0x6072 = 400 N / 100 N rated, in thousandths; max motor speed 0x6080 = 0.5 m/s / 10 mm x 60 = 3000 rpm
    assert struct.unpack("<H", node1[(0x6072, 0)][:2])[0] == 4000 and struct.unpack("<I", node1[(0x6080, 0)])[0] == 3000
    assert (0x605B, 0) in node1 and (0x605C, 0) in node1 and (0x605D, 0) in node1


def test_vendor_objects_are_written_only_with_the_profile_that_names_them(tmp_path):
    vendor = HilSettings(drive_eds=str(eds_path()))  # the project's own drive: the shipped 'hexapod-vendor' profile
    assert _run(tmp_path, vendor, "vendor.log").stop["normal_end"]
    node1 = {(index, sub): data for nid, index, sub, data in _sdo_downloads(tmp_path / "vendor.log") if nid == 1}
    assert struct.unpack("<I", node1[(0x2100, 0)])[0] == 100_000  # 1e-7 m per count in pm
    assert struct.unpack("<f", node1[(0x2102, 0)])[0] == pytest.approx(load_machine().limits.jerk)
    assert (0x2103, 0) in node1
    # the same drive matched by a profile that names no vendor object: none written, scaled by its fixed unit
    profiles = tmp_path / "profiles.toml"
    profiles.write_text('[[profile]]\nname = "plain"\nvendor_id = 0\nproduct_code = 0x402\nscaling = "counts"\n'
                        'counts_per_metre = 10000000\n', encoding="utf-8")
    plain = HilSettings(drive_eds=str(eds_path()), drive_profiles=str(profiles))
    result = _run(tmp_path, plain, "plain.log")
    assert result.extra["setup"][1]["profile"] == "plain"
    assert not [d for d in _sdo_downloads(tmp_path / "plain.log") if 0x2000 <= d[1] <= 0x5FFF]


def test_a_drive_that_offers_only_interpolated_position_runs_in_mode_7(tmp_path):
    settings = HilSettings(drive_eds=_eds(tmp_path, "ip.eds", modes=0x40))
    result = _run(tmp_path, settings, duration=0.1)
    assert result.stop["normal_end"] and all(rec["mode"] == 7 for rec in result.extra["setup"].values())
    downloads = _sdo_downloads(tmp_path / "run.log")
    node1 = [(index, sub, data) for nid, index, sub, data in downloads if nid == 1]
    assert (0x6060, 0, bytes([7])) in node1
    assert (0x1600, 2, struct.pack("<I", 0x60C10120)) in node1  # 0x60C1:1, 32 bits, in place of 0x607A
    rpdos = [bytes(m.data) for m in can.LogReader(str(tmp_path / "run.log")) if m.arbitration_id == 0x201 and m.timestamp >= 0]
    assert any(struct.unpack_from("<H", d)[0] == 0x1F for d in rpdos)  # enable operation + bit 4: interpolation on
    q = result.plant["q"]
    assert np.abs(q[-1] - load_machine().home).max() < 1e-4  # it followed the loop's targets to home


def test_a_drive_without_csp_or_ip_is_refused_naming_0x6502(tmp_path, capsys):
    path = _eds(tmp_path, "pp.eds", modes=0x01)  # profile position only
    with pytest.raises(InputError, match=r"0x6502 .*= 0x00000001: neither cyclic synchronous position"):
        check_description(load_description(path, 1), path, "csp-ff")
    out = tmp_path / "out"
    assert main(["hil", "figure8", "--duration", "0.1", "--drive-eds", path, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "0x6502" in err and err.count("\n") == 1
    assert not (out / "summary.json").exists()


def test_a_description_without_a_required_object_is_refused_naming_it(tmp_path):
    path = _eds(tmp_path, "nostatus.eds", (0x6041,))
    with pytest.raises(InputError, match=r"0x6041 \(STATUSWORD\) missing"):
        check_description(load_description(path, 1), path, "csp-ff")


def _setup(settings, *, eds=None, incremental=False, plant=None, prepare=None, **drive_kwargs):
    """The master's set-up against simulated drives on a virtual bus: (theta0, master, drives).
    ``prepare(drives)`` before they start; ``drive_kwargs`` go to DriveSimulator."""
    machine = load_machine()
    kwargs = settings.bus_kwargs()
    master_bus, drive_bus = can.Bus(**kwargs), can.Bus(**kwargs)
    plant = Plant(machine) if plant is None else plant
    sim = DriveSimulator(machine, settings, drive_bus, plant=plant, eds=eds, incremental=incremental, **drive_kwargs)
    if prepare is not None:
        prepare(sim)
    sim.start_thread()
    try:
        master = Cia402Master(settings, machine.limits, machine.drive_cycle, master_bus)
        with master.receiving():
            return master.setup(), master, sim
    finally:
        sim.stop_thread()
        master_bus.shutdown()
        drive_bus.shutdown()


def test_an_sdo_abort_names_the_node_the_object_and_the_code(tmp_path):
    # the master's description lists 0x6065; the drive it talks to lacks it: SDO abort 0x06020000
    with pytest.raises(ConfigurationError, match=r"node 1: SDO write 0x6065 \(FOLLOWING_ERROR_WINDOW\).*0x06020000"):
        _setup(HilSettings(sdo_timeout=0.2), eds=_eds(tmp_path, "drive.eds", (0x6065,)))


def test_incremental_encoders_are_homed_before_theta0_is_read(tmp_path):
    machine = load_machine()
    profiles = tmp_path / "profiles.toml"
    profiles.write_text('[[profile]]\nname = "incremental"\nvendor_id = 0\nproduct_code = 0x403\nscaling = "factor-group"\n'
                        'lead = "10 mm"\nencoder = "incremental"\nhoming_method = 37\n', encoding="utf-8")
    truth = Plant(machine).measure()  # where the sliders are (the plant's encoders)
    with pytest.raises(ConfigurationError, match=r"hil.home_positions"):
        _setup(HilSettings(drive_profiles=str(profiles)), incremental=True)
    # without homing, an incremental drive reports 0 where it powered up (the premise)
    theta0, master, _ = _setup(HilSettings(), incremental=True)
    assert np.all(theta0 == 0.0) and not master.homed
    home = tuple(float(x) for x in truth)  # homing on the current position: the sliders are at these positions
    theta0, master, sim = _setup(HilSettings(drive_profiles=str(profiles), home_positions=home), incremental=True)
    assert master.homed == {nid: 37 for nid in range(1, 7)}
    assert np.abs(theta0 - truth).max() <= 0.5e-7 + 1e-12  # within half a count of 0.1 um


def test_the_linear_quick_stop_ramp_against_its_closed_form():
    dt, a, v0, p0 = 0.002, 10.0, 0.5, 0.1
    ramp = LinearRamp(dt, a)
    ramp.start(p0, v0, 3.0)
    steps, done = 0, False
    while not done:
        p, v, done = ramp.step()
        steps += 1
    assert steps == round(v0 / (a * dt))  # 25 cycles of 0.02 m/s
    assert v == 0.0 and p - p0 == pytest.approx(v0 ** 2 / (2 * a), rel=1e-12)  # exact for a whole number of steps


def test_a_profile_file_with_a_bad_key_names_the_file_and_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[profile]]\nname = "x"\nvendor_id = 1\nproduct_code = 2\nscaling = "factor-group"\n', encoding="utf-8")
    with pytest.raises(InputError, match=r"bad.toml: profile\[0\].lead: missing"):
        load_profiles(bad)
    bad.write_text('[[profile]]\nname = "x"\nvendor_id = 1\nproduct_code = 2\nscaling = "vendor"\n'
                   '[profile.vendor]\nposition_scale = "0x6064"\n', encoding="utf-8")
    with pytest.raises(InputError, match=r"bad.toml: profile\[0\].vendor.position_scale = 24676"):
        load_profiles(bad)


def test_sync_supervision_faults_a_drive_whose_sync_stops_while_setpoints_come():
    from hexapod.hil.protocol import RPDO1

    settings = HilSettings()
    theta0, master, sim = _setup(settings)
    for d in sim.drives:  # NMT start: the drives read the configuration the master wrote
        d.node.nmt.state = "OPERATIONAL"
        d.load_configuration()
    limit = 20  # periods of 0x1006 (the drive cycle) without a SYNC that the drive tolerates
    counts = [round(x / settings.count_scale) for x in theta0]
    first = None
    for k in range(limit + 3):
        for leg, d in enumerate(sim.drives):
            d.pending = RPDO1.pack(0x0F, counts[leg], 0)  # setpoints keep coming, SYNC does not
        sim.tick()
        faults = [e for e in sim.events if e["kind"] == "drive_fault"]
        if faults and first is None:
            first = k
    assert first == limit  # in the 21st cycle without a SYNC
    assert {e["node"] for e in faults if "0x8100" in e["detail"]} == set(settings.node_ids) and len(faults) == 6


# CiA 301/402 data types of the objects the standard drive adds (0x2 INTEGER8, 0x3 INTEGER16,
# 0x4 INTEGER32, 0x6 UNSIGNED16, 0x7 UNSIGNED32), from the profiles' object descriptions
STANDARD_TYPES = {(0x1400, 5): 0x6, (0x605B, 0): 0x3, (0x605C, 0): 0x3, (0x605D, 0): 0x3, (0x6072, 0): 0x6,
                  (0x607C, 0): 0x4, (0x6080, 0): 0x7, (0x608F, 1): 0x7, (0x608F, 2): 0x7, (0x6091, 1): 0x7,
                  (0x6091, 2): 0x7, (0x6092, 1): 0x7, (0x6092, 2): 0x7, (0x6098, 0): 0x2, (0x60C0, 0): 0x3,
                  (0x60C1, 1): 0x4, (0x6502, 0): 0x7}


def test_the_shipped_standard_drive_has_only_standard_objects_of_the_standard_types():
    import canopen

    od = canopen.import_od(str(standard_eds_path()), 1)
    assert not [index for index in od.indices if 0x2000 <= index <= 0x5FFF]
    for (index, sub), data_type in STANDARD_TYPES.items():
        obj = od[index] if sub == 0 else od[index][sub]
        assert obj.data_type == data_type, (hex(index), sub)
    assert od[0x6502].default == 0xE0 and od[0x1018][2].default == 0x403  # CSP, IP, homing; the shipped profile's product


def test_description_and_profile_paths_in_a_config_file_are_relative_to_its_folder(tmp_path):
    from hexapod.hil.settings import read_hil_config

    folder = tmp_path / "cell"
    folder.mkdir()
    (folder / "hil.toml").write_text('[hil]\ndrive_eds = "drives/x.eds"\nnode_eds = ["", "", "", "", "", "y.eds"]\n'
                                     'drive_profiles = "p.toml"\n', encoding="utf-8")
    settings, _ = read_hil_config(folder / "hil.toml")
    assert settings.eds_of(0) == folder / "drives" / "x.eds" and settings.eds_of(5) == folder / "y.eds"
    assert settings.drive_profiles == str(folder / "p.toml")
    with pytest.raises(InputError, match=r"x.eds: drive description \(EDS/DCF\) not found"):
        load_description(settings.eds_of(0), 1)


def test_tpdos_after_the_synchronous_window_are_late_and_rpdos_after_it_discarded(tmp_path):
    # On the wire model (1 Mbit/s) a classical frame of n bytes takes 47 + 8 n bits plus at most
    # (34 + 8 n - 1) // 4 stuff bits: SYNC (1 byte) 55..65 us, an 8-byte TPDO 111..135 us. They
    # follow SYNC in node order (arbitration by identifier), so node 1's TPDO is in by 65 + 135 =
    # 200 us and node 2's not before 55 + 2 * 111 = 277 us: with a 250 us window only node 1's is
    # in time. The master's RPDOs go after every TPDO, outside the window: the drives discard them
    # and their RPDO deadline (0x1400:05, 20 ms) faults them.
    window = 250e-6
    result = _run(tmp_path, HilSettings(sync_window=window), duration=0.1)
    downloads = _sdo_downloads(tmp_path / "run.log")
    assert {(nid, data) for nid, index, _, data in downloads if index == 0x1007} == {(n, struct.pack("<I", 250)) for n in range(1, 7)}
    per = result.frames["per_node"]
    cycles = int(round(result.stop["time"] / load_machine().drive_cycle))
    assert all(per[n]["late"] >= cycles for n in range(2, 7))  # late in every cycle up to the stop
    assert per[1]["late"] <= 0.05 * per[2]["late"]  # node 1: in time (bar a SYNC held up behind other frames)
    assert not result.stop["normal_end"]
    faults = {e.node for e in result.events if e.kind == "drive_fault" and "0x8250" in e.detail}
    assert faults == set(range(1, 7))
    # the same run without a window: nothing late, a normal end
    plain = _run(tmp_path, HilSettings(), "plain.log", duration=0.1)
    assert plain.stop["normal_end"] and plain.frames["late"] == 0


def test_incremental_encoders_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["hil", "figure8", "--duration", "0.1", "--encoders", "incremental", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "hil.encoders = 'incremental'" in err and "hil.home_positions" in err and err.count("\n") == 1
    config = tmp_path / "hil.toml"
    config.write_text('[hil]\nencoders = "relative"\n', encoding="utf-8")
    assert main(["hil", "figure8", "--duration", "0.1", "--config", str(config), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "hil.toml: hil.encoders = 'relative': expected one of absolute, incremental" in err and err.count("\n") == 1
    assert not out.exists()
    # with the home positions given, the master homes every drive (on the shipped profile's method 17)
    # before theta0; the simulated encoders counted from 0 where they powered up
    settings, _ = __import__("hexapod.hil.settings", fromlist=["x"]).read_hil_config(None, encoders="incremental",
                                                                                      home_positions=(0.005,) * 6)
    machine = load_machine()
    plant = Plant(machine)
    theta0, master, _ = _setup(settings, plant=plant)
    assert master.homed == {n: 17 for n in range(1, 7)}
    assert np.abs(theta0 - plant.theta).max() <= 0.005 * machine.drive_cycle  # the zero speed's travel in a cycle


def test_external_drives_need_their_own_description(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["hil", "figure8", "--duration", "0.1", "--drives", "external", "--realtime", "--interface", "virtual",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "hil.drive_eds: required with hil.drives = 'external' (--drive-eds FILE" in err and err.count("\n") == 1
    assert not out.exists()
    HilSettings(drives="external", drive_eds="drive.eds").check_external()  # given: accepted


def _with_ip_buffer(tmp_path, name: str, most: int = 8) -> str:
    """An interpolated-position-only drive (0x6502 = bit 6) whose description has the input buffer
    0x60C4 (CiA 402: max size, actual size, organisation, position, record size, clear)."""
    path = _eds(tmp_path, name, modes=0x40)
    cp = configparser.ConfigParser()
    cp.optionxform = str
    cp.read(path)
    cp["60C4"] = {"ParameterName": "Interpolation data configuration", "ObjectType": "0x9", "SubNumber": "7"}
    subs = [("Highest sub-index supported", "0x0005", "ro", "6"), ("Maximum buffer size", "0x0007", "ro", str(most)),
            ("Actual buffer size", "0x0007", "rw", "1"), ("Buffer organisation", "0x0005", "rw", "0"),
            ("Buffer position", "0x0006", "rw", "0"), ("Size of data record", "0x0005", "wo", "4"),
            ("Buffer clear", "0x0005", "wo", "0")]
    for sub, (pname, dtype, access, default) in enumerate(subs):
        cp[f"60C4sub{sub}"] = {"ParameterName": pname, "ObjectType": "0x7", "DataType": dtype, "AccessType": access,
                               "DefaultValue": default, "PDOMapping": "0"}
    listed = cp["OptionalObjects"]
    n = int(listed["SupportedObjects"]) + 1
    listed[str(n)], listed["SupportedObjects"] = "0x60C4", str(n)
    with open(path, "w") as f:
        cp.write(f, space_around_delimiters=False)
    return path


def _ip_cycles(settings, records: list[int]):
    """Set up, start the drives and feed them one interpolation record per SYNC (None: no RPDO);
    returns the simulator and each drive cycle's internal target of leg 1 (m)."""
    from hexapod.hil.protocol import RPDO1

    theta0, master, sim = _setup(settings)
    assert master.modes == [7] * 6
    for d in sim.drives:  # NMT start: the drives read the configuration the master wrote
        d.node.nmt.state = "OPERATIONAL"
        d.load_configuration()
    targets = []
    for record in records:
        for d in sim.drives:
            d.pending = None if record is None else RPDO1.pack(0x1F, record, 0)
        sim.tick()
        targets.append(sim.drives[0].axis.target)
    return theta0, sim, targets


def test_the_ip_buffer_adds_its_depth_less_one_cycles_of_latency(tmp_path):
    path = _with_ip_buffer(tmp_path, "ipbuf.eds")
    settings = HilSettings(drive_eds=path, ip_buffer=3)
    base = round(0.1106495 / settings.count_scale)  # where the sliders are (the plant's home), counts
    records = [base + 100 * k for k in range(8)]
    theta0, sim, targets = _ip_cycles(settings, records)
    d = sim.drives[0]
    assert d.node.value(0x60C4, 2) == 3 and d.node.value(0x60C4, 3) == 0  # what the master wrote: 3 records, FIFO
    scale = settings.count_scale
    # by hand: the FIFO of 3 is full at the third SYNC, which takes the first record; each later
    # SYNC takes the next one: the record sent before SYNC k is applied at SYNC k + 2
    assert targets[0] == targets[1] == pytest.approx(theta0[0], abs=scale)  # filling: holding where it stood
    for k in range(2, 8):
        assert targets[k] == pytest.approx(records[k - 2] * scale, abs=1e-9)
    # depth 1 (the default): applied at the SYNC after it came, as in CSP
    _, _, plain = _ip_cycles(HilSettings(drive_eds=path), records)
    assert [round(x / scale) for x in plain] == records


def test_an_ip_buffer_that_runs_empty_is_an_underflow(tmp_path):
    settings = HilSettings(drive_eds=_with_ip_buffer(tmp_path, "ipbuf.eds"), ip_buffer=3)
    base = round(0.1106495 / settings.count_scale)
    records = [base + 100 * k for k in range(5)] + [None] * 4  # the master stops sending
    _, sim, targets = _ip_cycles(settings, records)
    d = sim.drives[0]
    under = [e for e in sim.events if e["kind"] == "ip_buffer" and e["node"] == 1]
    assert len(under) == 1 and "underflow" in under[0]["detail"]
    # by hand: after the last record (SYNC 4) the buffer holds records 3 and 4, taken at SYNCs 5 and
    # 6; SYNC 7 finds it empty
    scale = settings.count_scale
    assert targets[6] == pytest.approx(records[4] * scale, abs=1e-9)
    assert under[0]["time"] == pytest.approx(7 * load_machine().drive_cycle)
    assert d.statusword() & 0x80  # warning while it is empty
    too_deep = HilSettings(drive_eds=_with_ip_buffer(tmp_path, "small.eds", most=2), ip_buffer=3)
    with pytest.raises(ConfigurationError, match=r"hil.ip_buffer = 3 records, more than .*0x60C4:1 .* = 2"):
        _setup(too_deep)


def test_the_ip_buffer_fifo_drops_a_record_that_finds_it_full_and_the_ring_overwrites():
    from hexapod.hil.node import _IpBuffer

    fifo, ring = _IpBuffer(2, ring=False), _IpBuffer(2, ring=True)
    for buf in (fifo, ring):
        assert buf.push(1.0) and buf.pop() is None  # filling: nothing taken yet
        assert buf.push(2.0)
    assert not fifo.push(3.0) and fifo.overflows == 1 and list(fifo.records) == [1.0, 2.0]
    assert ring.push(3.0) and list(ring.records) == [2.0, 3.0]
    assert [fifo.pop(), fifo.pop(), fifo.pop()] == [1.0, 2.0, None] and fifo.underflows == 1
    fifo.clear(enable=False)
    assert not fifo.push(4.0) and not fifo.records  # 0x60C4:06 = 0: cleared, access disabled
