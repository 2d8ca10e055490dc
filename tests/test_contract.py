"""The exit contract of every command (README.md): bad input is exit 2
with one line on stderr and nothing created or changed; an unreachable target or an infeasible
plan is exit 1 with its report; strict JSON; no traceback for any input; outputs checked
before the work, a full disk or a read-only folder leaves the earlier results as they were."""

from __future__ import annotations

import errno
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from hexapod.cli.main import main
from tests import reference_numpy as rn
from tests.conftest import REF

ROOT = Path(__file__).resolve().parents[1]
PLAN = (ROOT / "examples" / "plan_two_moves.toml").read_text()
STUDY = """machine = "reference"
[design]
l = [0.30, 0.45, 2]
psi_p = [10, 40, 2]
psi_b = [60, 110, 2]
ratio = [0.4, 0.7, 2]
[poses]
x = [-0.08, 0.08, 3]
y = [-0.08, 0.08, 3]
z = [0.30, 0.50, 2]
roll = [-15, 15, 2]
pitch = [-15, 15, 2]
yaw = [-15, 15, 2]
[criteria]
eps = [0.0, 0.004]
"""
HOME = ["0", "0", "0.40", "0", "0", "0"]
NAMES = ["X", "Y", "Z", "ROLL", "PITCH", "YAW"]
BAD_NUMBERS = {"x": "not a number", "nan": "not finite", "inf": "not finite", "-inf": "not finite",
               "0_4": "not a number", "1e999": "not finite", "0x10": "not a number", "": "not a number"}


CSVS = {"big-field": "x,y,z,roll,pitch,yaw\n" + "1" * 200_000 + ",0,0.4,0,0,0\n",
        "underscore": "x,y,z,roll,pitch,yaw\n0_4,0,0.4,0,0,0\n", "inf": "x,y,z,roll,pitch,yaw\n0,0,inf,0,0,0\n",
        "short-row": "x,y,z,roll,pitch,yaw\n0,0,0.4\n", "header": "a,b\n1,2\n", "empty": ""}
TIMED = {"1e308-time": "t,x,y,z,roll,pitch,yaw\n0,0,0,0.4,0,0,0\n1e308,0,0,0.4,0,0,0\n",
         "long": "t,x,y,z,roll,pitch,yaw\n0,0,0,0.4,0,0,0\n5000,0,0,0.4,0,0,0\n",
         "backwards": "t,x,y,z,roll,pitch,yaw\n1,0,0,0.4,0,0,0\n0,0,0,0.4,0,0,0\n"}


def _cases() -> list[tuple[str, list, list[str]]]:
    """(id, argv with placeholders, words of the message): every one is bad input."""
    cases = []
    for k, name in enumerate(NAMES):
        for text, why in BAD_NUMBERS.items():
            pose = HOME.copy()
            pose[k] = text
            cases.append((f"analyze-{name}-{text!r}", ["analyze", "--pose", *pose], [f"--pose {name} = {text!r}", why]))
            cases.append((f"move-{name}-{text!r}", ["move", *pose], [f"TARGET {name} = {text!r}", why]))
    for kind in ("empty", "file", "under-file", "proc"):
        for command in (["workspace", "--points", "3"], ["plan", "{plan}"], ["move", *HOME], ["sweep", "{study}"]):
            cases.append((f"{command[0]}-out-{kind}", [*command, "--out", "{out:" + kind + "}"], ["--out"]))
    for value, words in (("0", "2 <= points"), ("1", "2 <= points"), ("2002", "<= 2001"), ("1" + "0" * 300, "not a whole number"),
                         ("1.5", "not a whole number"), ("abc", "not a whole number")):
        cases.append((f"workspace-points-{value[:8]}", ["workspace", "--points", value, "--out", "{out:new}"], ["--points", words]))
    for option, values in (("--half-width", ("0", "-1", "11", "inf", "nan", "1_0", "1e999")), ("--z", ("nan", "-inf", "abc"))):
        for value in values:
            cases.append((f"workspace{option}-{value}", ["workspace", option, value, "--points", "3", "--out", "{out:new}"], [option]))
    for value in ("400", "-361", "inf", "abc"):
        cases.append((f"workspace-orientation-{value}", ["workspace", "--orientation", "0", value, "0", "--out", "{out:new}"],
                      ["--orientation"]))
    for value in ("0", "1e6", "-inf", "nan", "abc", "1_000"):
        cases.append((f"plan-rate-{value}", ["plan", "{plan}", "--sample-rate", value, "--out", "{out:new}"], ["--sample-rate"]))
    for value in ("0", "-1", "1000000", "1e3", "1" + "0" * 300):
        cases.append((f"sweep-workers-{value[:8]}", ["sweep", "{study}", "--workers", value, "--out", "{out:new}"], ["--workers"]))
    for value in ("tcp://", "tcp://127.0.0.1:abc", "tcp://:8786", "tcp://host:0", "tcp://host:70000", "udp://host:1", "local2"):
        cases.append((f"sweep-scheduler-{value}", ["sweep", "{study}", "--scheduler", value, "--out", "{out:new}"],
                      [f"--scheduler {value!r}"]))
    for axis in ("l", "ratio", "x", "yaw"):
        for count, words in (("0", ">= 1"), ("-3", ">= 1"), ("1000000", "<= 100000"), ("1" + "0" * 400, "<= 100000"),
                             ("1.5", "whole number"), ("'a'", "whole number")):
            cases.append((f"study-{axis}-count-{count[:8]}", ["sweep", "{study:" + axis + "=" + count + "}", "--out", "{out:new}"],
                          [f"{axis}[2] (count)", words]))
    cases.append(("study-designs", ["sweep", "{study:l=100,psi_p=100,psi_b=100,ratio=100}", "--out", "{out:new}"],
                  ["100,000,000 designs", "at most 1,000,000"]))
    cases.append(("study-orientations", ["sweep", "{study:roll=100,pitch=100,yaw=100}", "--out", "{out:new}"],
                  ["1,000,000 orientations", "at most 100,000"]))
    for key, value, words in (("dwell = 0.2", "dwell = 1e9", "at most 2000000 samples"),
                              ("duration = 0.8", "duration = 1e9", "at most 2000000 samples"),
                              ("sample_rate = 1000", "sample_rate = 1e9", "sample_rate"),
                              ("sample_rate = 1000", "sample_rate = 1" + "0" * 400, "sample_rate"),
                              ("duration = 0.8", "duration = -inf", "duration"),
                              ("duration = 0.8", "duration = nan", "duration")):
        cases.append((f"plan-file-{value[:16]}", ["plan", "{plan:" + key + "|" + value + "}", "--out", "{out:new}"], [words]))
    for name in CSVS:
        cases.append((f"analyze-csv-{name}", ["analyze", "--poses", "{csv:" + name + "}"], ["pose file"]))
    for name in TIMED:
        cases.append((f"plan-poses-{name}", ["plan", "--poses", "{timed:" + name + "}", "--out", "{out:new}"], ["s"]))
    cases.append(("analyze-csv-too-large", ["analyze", "--poses", "{csv:huge}"], ["bytes; expected at most 104,857,600 bytes"]))
    cases.append(("plan-poses-too-large", ["plan", "--poses", "{csv:huge}", "--out", "{out:new}"], ["expected at most 104,857,600"]))
    cases.append(("analyze-csv-no-name", ["analyze", "--poses", ""], ["--poses ''"]))
    cases.append(("analyze-csv-nul", ["analyze", "--poses", "a\x00b"], ["pose file"]))
    cases.append(("plan-poses-no-name", ["plan", "--poses", "", "--out", "{out:new}"], ["--poses ''"]))
    cases.append(("analyze-machine-nul", ["analyze", "--pose", *HOME, "--machine", "a\x00b"], ["cannot be read"]))
    cases.append(("workspace-out-nul", ["workspace", "--out", "a\x00b"], ["--out"]))
    cases.append(("move-usage-none", ["move"], ["X Y Z ROLL PITCH YAW"]))
    cases.append(("move-usage-two", ["move", "0", "0"], ["X Y Z ROLL PITCH YAW"]))
    cases.append(("move-usage-from", ["move", *HOME, "--from", "0", "0"], ["--from"]))
    cases.append(("move-from-bad", ["move", *HOME, "--from", "0", "0", "0.4", "0", "0", "0_4"], ["--from YAW = '0_4'"]))
    cases.append(("plan-both", ["plan", "{plan}", "--poses", "{timed:long}", "--out", "{out:new}"], ["either"]))
    cases.append(("plan-timed-joint", ["plan", "--poses", "{timed:long}", "--planner", "joint", "--out", "{out:new}"], ["--planner"]))
    cases += _loop_cases()
    return cases


SCENARIOS = {"not-toml": "duration = = 1", "dur-1e9": "duration = 1e9", "dur-0": "duration = 0", "dur-neg": "duration = -1",
             "dur-inf": "duration = inf", "dur-nan": "duration = nan", "unknown-key": "durashun = 1",
             "machine-missing": 'machine = "nope.toml"', "reference-kind": '[reference]\nkind = "nope"',
             "mpc-rate": "[mpc]\nrate = 0", "mpc-horizon": "[mpc]\nhorizon = 0", "plant-step": "[plant]\nstep = 0",
             "dur-300-digits": "duration = " + "9" * 300}
"""Scenario files that are bad input (simulate, hil)."""
FAULTS = {"empty": "", "kind": "nope", "no-keys": "spike", "node": "spike:node=99,at=0.1,counts=5",
          "at-negative": "spike:node=2,at=-1,counts=5", "at-nan": "spike:node=2,at=nan,counts=5",
          "rate": "loss:rate=2,at=0.1,duration=0.1", "duration-1e308": "loss:rate=0.1,at=0.1,duration=1e308",
          "cycles": "burst:at=0.1,cycles=1000000000", "cycles-negative": "delay:cycles=-1,node=3,at=0.1,duration=0.1",
          "counts-40-digits": "spike:node=2,at=0.1,counts=" + "9" * 40, "twice": "spike:node=2,node=3,at=0.1,counts=5",
          "unknown-key": "spike:node=2,at=0.1,counts=5,zzz=1", "after-the-end": "bus-off:at=100",
          "node-0": "heartbeat:node=0,at=0.1", "duration-negative": "stale:node=4,at=0.1,duration=-1"}
"""``hil --fault`` specs that are bad input."""
HIL_CONFIGS = {"not-toml": "[hil\n", "bitrate": "[hil]\nbitrate = -5", "fault": 'faults = ["nope"]', "faults-type": "faults = 3"}
PROFILE_HEAD = "t,x,y,z,roll,pitch,yaw\n"


def _loop_cases() -> list[tuple[str, list, list[str]]]:
    """simulate, hil, fk and calibrate: bad input found before any cycle runs."""
    cases = []
    for command, too_long in (("simulate", "30000"), ("hil", "9000")):
        run = [command, "figure8"]
        for value, words in (("0", "> 0 s"), ("-1", "> 0 s"), ("nan", "not finite"), ("inf", "not finite"),
                             ("-inf", "not finite"), ("1e308", "expected at most"), ("abc", "not a number"),
                             ("1_0", "not a number"), ("", "not a number"), ("0x10", "not a number"),
                             ("1e-9", "shorter than one drive cycle"), (too_long, "expected at most")):
            cases.append((f"{command}-duration-{value!r}", [*run, "--duration", value, "--out", "{out:new}"], ["--duration", words]))
        for name, text in SCENARIOS.items():
            duration = [] if name.startswith("dur-") else ["--duration", "0.01"]
            cases.append((f"{command}-scenario-{name}", [command, "{scenario:" + name + "}", *duration, "--out", "{out:new}"],
                          ["duration"] if name.startswith("dur-") else []))
        cases.append((f"{command}-scenario-not-utf8", [command, "{bytes:scenario.toml}", "--out", "{out:new}"], ["UTF-8"]))
        cases.append((f"{command}-scenario-missing", [command, "{missing:s.toml}", "--out", "{out:new}"], ["s.toml"]))
        cases.append((f"{command}-scenario-unknown", [command, "figure9", "--duration", "0.01", "--out", "{out:new}"], ["figure9"]))
        for kind in ("empty", "file", "under-file", "proc"):
            cases.append((f"{command}-out-{kind}", [*run, "--duration", "0.01", "--out", "{out:" + kind + "}"], ["--out"]))
        cases.append((f"{command}-machine-missing", [*run, "--machine", "{missing:m.toml}", "--out", "{out:new}"], ["m.toml"]))
        cases.append((f"{command}-machine-not-utf8", [*run, "--machine", "{bytes:m.toml}", "--out", "{out:new}"], ["UTF-8"]))
        cases.append((f"{command}-reference-missing", [*run, "--reference", "{missing:p.csv}", "--out", "{out:new}"], ["p.csv"]))
        cases.append((f"{command}-reference-not-utf8", [*run, "--reference", "{bytes:p.csv}", "--out", "{out:new}"], ["UTF-8"]))
        cases.append((f"{command}-reference-big-field", [*run, "--reference", "{profile:big-field}", "--out", "{out:new}"],
                      ["row 2", "field larger"]))
    hil = ["hil", "figure8", "--duration", "0.5"]
    for name, spec in FAULTS.items():
        cases.append((f"hil-fault-{name}", [*hil, "--fault", spec, "--out", "{out:new}"], ["--fault"]))
    for option, values in (("--bitrate", ("0", "-1", "abc", "1e30")), ("--max-bus-load", ("-1", "nan", "inf", "0", "abc")),
                           ("--can-log", ("x.txt", "a/b.log", "", ".log")), ("--interface", ("nonsense",)),
                           ("--drives", ("nope",)), ("--pdo-mapping", ("nope",))):
        for value in values:
            cases.append((f"hil{option}-{value!r}", [*hil, option, value, "--out", "{out:new}"], [option.strip("-").split("-")[0]]))
    for name in HIL_CONFIGS:
        cases.append((f"hil-config-{name}", [*hil, "--config", "{hilconfig:" + name + "}", "--out", "{out:new}"], []))
    cases.append(("hil-config-missing", [*hil, "--config", "{missing:c.toml}", "--out", "{out:new}"], ["c.toml"]))
    cases.append(("hil-node-ids-twice", [*hil, "--node-ids", "1", "1", "2", "3", "4", "5", "--out", "{out:new}"], ["node"]))
    cases.append(("hil-node-ids-200", [*hil, "--node-ids", "1", "2", "3", "4", "5", "200", "--out", "{out:new}"], ["node"]))
    cases.append(("hil-node-ids-two", [*hil, "--node-ids", "1", "2", "--out", "{out:new}"], ["--node-ids"]))
    cases.append(("hil-external-lockstep", [*hil, "--drives", "external", "--out", "{out:new}"], ["--realtime"]))
    for value, words in (("nan", "not finite"), ("inf", "not finite"), ("abc", "not a number"), ("0_1", "not a number")):
        cases.append((f"fk-{value}", ["fk", value, "0.11", "0.11", "0.11", "0.11", "0.11"], ["T1", words]))
    cases.append(("fk-usage-two", ["fk", "0.1", "0.1"], ["T1 T2 T3 T4 T5 T6"]))
    measurements = "theta1,theta2,theta3,theta4,theta5,theta6,x,y,z,roll,pitch,yaw\n"
    for name, text in (("empty", ""), ("header", "a,b\n1,2\n"), ("one-row", measurements + "0.1,0.1,0.1,0.1,0.1,0.1,0,0,0.4,0,0,0\n"),
                       ("nan", measurements + "nan,0.1,0.1,0.1,0.1,0.1,0,0,0.4,0,0,0\n" * 20),
                       ("big-field", measurements + "1" * 200_000 + "\n")):
        cases.append((f"calibrate-{name}", ["calibrate", "{text:m.csv:" + text + "}", "--out", "{out:new}"], ["measurements file"]))
    cases.append(("calibrate-not-utf8", ["calibrate", "{bytes:m.csv}", "--out", "{out:new}"], ["measurements file"]))
    return cases


CASES = _cases()

def test_the_table_is_large_enough():
    assert len(CASES) >= 150 and len({c[0] for c in CASES}) == len(CASES)


def _fill(arg: str, box: Path) -> str:
    """A placeholder of the table as a real argument (files written into ``box``)."""
    if not (arg.startswith("{") and arg.endswith("}")):
        return arg
    kind, _, spec = arg[1:-1].partition(":")
    if kind == "out":
        if spec == "empty":
            return ""
        if spec in ("file", "under-file"):
            (box / "a-file").write_text("mine\n")
            return str(box / "a-file") + ("/sub" if spec == "under-file" else "")
        if spec == "proc":
            return "/proc/hexapod-out"
        return str(box / "new-out")
    if kind == "plan":
        text = PLAN
        if spec:
            old, new = spec.split("|")
            assert old in text
            text = text.replace(old, new)
        (box / "plan.toml").write_text(text)
        return str(box / "plan.toml")
    if kind == "study":
        text = STUDY
        for item in filter(None, spec.split(",")):
            axis, count = item.split("=")
            lines = [ln for ln in text.splitlines() if ln.startswith(f"{axis} = ")]
            lo_hi = lines[0].split("[")[1].rsplit(",", 1)[0]
            text = text.replace(lines[0], f"{axis} = [{lo_hi}, {count}]")
        (box / "study.toml").write_text(text)
        return str(box / "study.toml")
    if kind == "csv" and spec == "huge":  # a sparse file: its size without writing it
        with open(box / "huge.csv", "wb") as f:
            f.truncate(100 * 2**20 + 1)
        return str(box / "huge.csv")
    if kind == "csv":
        (box / "poses.csv").write_text(CSVS[spec])
        return str(box / "poses.csv")
    if kind == "scenario":
        (box / f"{spec}.toml").write_text(SCENARIOS[spec])
        return str(box / f"{spec}.toml")
    if kind == "bytes":  # not UTF-8
        (box / spec).write_bytes(b"duration = 1\n\xff\xfe\n")
        return str(box / spec)
    if kind == "missing":
        return str(box / spec)
    if kind == "profile":
        (box / "profile.csv").write_text(PROFILE_HEAD + "1" * 200_000 + ",0,0,0.4,0,0,0\n")
        return str(box / "profile.csv")
    if kind == "hilconfig":
        (box / "hil.toml").write_text(HIL_CONFIGS[spec])
        return str(box / "hil.toml")
    if kind == "text":
        name, _, text = spec.partition(":")
        (box / name).write_text(text)
        return str(box / name)
    if kind == "timed":
        (box / f"timed-{spec}.csv").write_text(TIMED[spec])
        return str(box / f"timed-{spec}.csv")
    raise AssertionError(arg)


def _tree(folder: Path) -> dict[str, object]:
    """Every entry under ``folder``: its bytes (a large file: its size and modification time)."""
    def state(p: Path) -> object:
        if not p.is_file():
            return b"/"
        st = p.stat()
        return (st.st_size, st.st_mtime_ns) if st.st_size > 2**20 else p.read_bytes()

    return {str(p.relative_to(folder)): state(p) for p in sorted(folder.rglob("*"))}


@pytest.mark.parametrize("argv, words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_changes_nothing(tmp_path, capsys, argv, words, monkeypatch):
    box = tmp_path / "box"
    box.mkdir()
    work = tmp_path / "cwd"  # --out "" must not write into the current folder
    work.mkdir()
    monkeypatch.chdir(work)
    args = [_fill(a, box) for a in argv]
    before = _tree(box)
    try:
        code = main(args)
    except SystemExit as ex:  # argparse's usage errors leave through sys.exit (the console's status)
        code = ex.code
    out, err = capsys.readouterr()
    assert code == 2, (code, out, err)
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("hexapod: error: "), err
    for word in words:
        assert word in err, (word, err)
    assert "Traceback" not in err and "np.float64" not in err and len(err) < 400
    assert out == ""
    assert _tree(box) == before and not any(work.iterdir())


# -- answers that are "no": exit 1, with the report -------------------------------------------------


def _unreachable_legs(q: np.ndarray, stroke: tuple[float, float]) -> list[int]:
    """Legs that cannot reach q or leave the stroke there, by the numpy re-derivation."""
    theta, margin = rn.ik(q, REF.a, REF.b, REF.l)
    with np.errstate(invalid="ignore"):
        bad = ~(margin > 0) | (theta < stroke[0]) | (theta > stroke[1])
    return [i + 1 for i in np.flatnonzero(bad)]


@pytest.mark.parametrize("planner", ["cartesian", "joint"])
@pytest.mark.parametrize("z", ["0.6", "1e308"])
def test_an_unreachable_target_is_answered_at_once(tmp_path, capsys, machine, planner, z):
    code = main(["move", "0", "0", z, "0", "0", "0", "--planner", planner, "--out", str(tmp_path / "o")])
    out, err = capsys.readouterr()
    assert code == 1 and err == "", err
    legs = _unreachable_legs(np.array([0, 0, float(z), 0, 0, 0]), (machine.limits.stroke_min, machine.limits.stroke_max))
    assert legs == [1, 2, 3, 4, 5, 6]
    assert "the target unreachable: legs 1, 2, 3, 4, 5, 6" in out and "nothing profiled" in out
    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert report["ok"] is False and report["samples"] == 0 and report["unreachable"][0]["waypoint"] == 1
    assert not (tmp_path / "o" / "profile.csv").exists()


def test_move_json_is_strict_and_an_unreachable_pose_has_null(capsys):
    def strict(text: str):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))

    assert main(["move", "0", "0", "0.9", "0", "0", "0", "--json"]) == 1
    report = strict(capsys.readouterr().out)
    assert report["ok"] is False and report["duration"] is None
    assert main(["analyze", "--pose", "0", "0.3", "0.40", "0", "0", "0", "--json"]) == 0
    r = strict(capsys.readouterr().out)
    theta, margin = rn.ik(np.array([0, 0.3, 0.4, 0, 0, 0]), REF.a, REF.b, REF.l)
    assert [t is None for t in r["theta"]] == list(~(margin > 0)) and any(t is None for t in r["theta"])


def test_shortest_duration_does_not_hide_nan(model_vm):
    from hexapod.planner.profile import shortest_duration

    far = np.array([0.0, 0.3, 0.40, 0, 0, 0])
    _, margin = rn.ik(far, REF.a, REF.b, REF.l)
    assert np.any(margin <= 0)  # the end of the segment cannot be reached by some leg
    assert math.isnan(shortest_duration(model_vm, REF.home, far))


# -- result sets ---------------------------------------------------------------------------------------


def _plan(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_an_infeasible_plan_does_not_replace_a_feasible_one(tmp_path, capsys):
    out = tmp_path / "plan"
    assert main(["plan", _plan(tmp_path, "ok.toml", PLAN), "--out", str(out)]) == 0
    kept = _tree(out)
    infeasible = _plan(tmp_path, "bad.toml", (ROOT / "examples" / "plan_infeasible.toml").read_text())
    capsys.readouterr()
    assert main(["plan", infeasible, "--out", str(out)]) == 1
    text, err = capsys.readouterr()
    assert "NOT feasible" in text and "holds a feasible plan" in err and len(err.splitlines()) == 1
    assert _tree(out) == kept
    assert main(["plan", infeasible, "--out", str(out), "--force"]) == 1
    assert json.loads((out / "report.json").read_text())["ok"] is False


def test_an_unreachable_plan_leaves_no_stale_profile(tmp_path):
    out = tmp_path / "plan"
    assert main(["plan", _plan(tmp_path, "ok.toml", PLAN), "--out", str(out)]) == 0
    unreachable = _plan(tmp_path, "far.toml", PLAN.replace("0.04, 0.0, 0.42", "0.04, 0.0, 0.9"))
    assert main(["plan", unreachable, "--out", str(out), "--force"]) == 1
    assert sorted(p.name for p in out.iterdir()) == ["report.html", "report.json"]  # the page: the machine at home, the waypoint


def test_another_commands_results_are_refused_unless_force(tmp_path, capsys):
    out = tmp_path / "shared"
    assert main(["workspace", "--points", "3", "--out", str(out)]) == 0
    kept = _tree(out)
    capsys.readouterr()
    assert main(["plan", _plan(tmp_path, "ok.toml", PLAN), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "another command's results (home.json, workspace.csv, workspace.png)" in err
    assert _tree(out) == kept
    assert main(["plan", _plan(tmp_path, "ok.toml", PLAN), "--out", str(out), "--force"]) == 0
    assert {p.name for p in out.iterdir()} == set(kept) | {"profile.csv", "report.json", "profile.png"}


def test_a_full_disk_leaves_the_earlier_results(tmp_path, capsys, monkeypatch):
    from hexapod.models import fileio

    out = tmp_path / "plan"
    assert main(["plan", _plan(tmp_path, "ok.toml", PLAN), "--out", str(out)]) == 0
    kept = _tree(out)
    real = fileio.ResultSet.write_text

    def full(self, name, text):  # the second file of the set finds the disk full
        if name == "report.json":
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.path(name)))
        return real(self, name, text)

    monkeypatch.setattr(fileio.ResultSet, "write_text", full)
    capsys.readouterr()
    faster = _plan(tmp_path, "other.toml", PLAN.replace("duration = 0.8", "duration = 0.9"))
    assert main(["plan", faster, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "No space left on device" in err and "Traceback" not in err
    assert _tree(out) == kept  # no staging folder left, every earlier file as it was


def test_a_read_only_output_folder_is_refused_before_the_work(tmp_path, capsys, monkeypatch):
    from hexapod.models import fileio

    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    if os.geteuid() == 0:  # root writes anyway: the file system's answer to a read-only folder
        real = fileio.tempfile.mkdtemp

        def refuse(prefix=None, dir=None):
            if Path(dir) == folder:
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(dir))
            return real(prefix=prefix, dir=dir)

        monkeypatch.setattr(fileio.tempfile, "mkdtemp", refuse)
    try:
        for argv in (["workspace", "--points", "3"], ["plan", _plan(tmp_path, "ok.toml", PLAN)], ["sweep", _plan(tmp_path, "s.toml", STUDY)]):
            assert main([*argv, "--out", str(folder / "sub")]) == 2
            err = capsys.readouterr().err
            assert "cannot write in" in err and "Permission denied" in err and len(err.splitlines()) == 1
        assert list(folder.iterdir()) == []
    finally:
        folder.chmod(0o755)


# -- the sweep journal ------------------------------------------------------------------------------------


@pytest.fixture()
def tiny_study(tmp_path):
    from hexapod.design import load_study

    path = tmp_path / "study.toml"
    path.write_text(STUDY)
    return load_study(path), path


def _rows(study, designs) -> list[str]:
    """Journal lines written by hand: arbitrary criteria per design and eps."""
    from hexapod.design.sweep import JOURNAL_COLUMNS

    lines = [",".join(JOURNAL_COLUMNS)]
    for i in designs:
        for e in study.eps:
            lines.append(f"{i},0.3,10.0,60.0,0.4,{e!r},{i + 1},0.5,0.01,{study.digest}")
    return lines


def test_one_bad_journal_line_is_skipped_and_the_rest_kept(tiny_study, tmp_path):
    from hexapod.design.sweep import Journal

    study, _ = tiny_study
    lines = _rows(study, range(6))
    lines.insert(5, "3,0.3,oops,60.0")
    path = tmp_path / "progress.csv"
    path.write_text("\n".join(lines) + "\n")
    journal = Journal(path, study)
    journal.load()
    assert journal.finished() == set(range(6))
    assert journal.skipped == ["line 6: 4 values, expected 10"]
    assert journal.done[5][study.eps[1]] == (6, 0.5, 0.01)
    assert "oops" not in path.read_text()  # repaired: the next append starts on a clean line


@pytest.mark.parametrize("content, words", [
    ("garbage", "not a sweep journal"),
    (b"\x00\xff\xfe binary", "not UTF-8"),
])
def test_a_corrupt_journal_or_stamp_is_refused_on_resume(tiny_study, tmp_path, capsys, content, words):
    _, path = tiny_study
    for name in ("progress.csv", "study.json"):
        out = tmp_path / f"out-{name}"
        out.mkdir()
        (out / name).write_bytes(content if isinstance(content, bytes) else content.encode())
        kept = _tree(out)
        assert main(["sweep", str(path), "--out", str(out), "--resume", "--workers", "1"]) == 2
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and name in err, err
        assert words in err or "not JSON" in err
        assert _tree(out) == kept


def test_a_journal_of_another_study_is_refused_without_study_json(tiny_study, tmp_path, capsys):
    from hexapod.design import study_from_dict
    import tomllib

    study, path = tiny_study
    data = tomllib.loads(STUDY)
    data["criteria"]["eps"] = [0.0, 0.01]
    other = study_from_dict(data)
    out = tmp_path / "out"
    out.mkdir()
    (out / "progress.csv").write_text("\n".join(_rows(other, range(3))) + "\n")
    kept = _tree(out)
    assert main(["sweep", str(path), "--out", str(out), "--resume", "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert "a row of another study" in err and other.digest in err and study.digest in err
    assert _tree(out) == kept
    # a journal from before the digest column, without study.json: which study is unknown
    (out / "progress.csv").write_text("\n".join(ln.rsplit(",", 1)[0] for ln in _rows(study, range(3))) + "\n")
    assert main(["sweep", str(path), "--out", str(out), "--resume", "--workers", "1"]) == 2
    assert "cannot tell which study" in capsys.readouterr().err


def test_move_help_and_negative_numbers(capsys):
    with pytest.raises(SystemExit) as ex:
        main(["move", "--help"])
    assert ex.value.code == 0 and "X Y Z ROLL PITCH YAW" in capsys.readouterr().out
    assert main(["move", "0", "0", "0.40", "0", "0", "-1e0"]) == 0  # -1e0 is a value, not an option


def test_an_unexpected_error_is_one_line_and_debug_shows_it(capsys, monkeypatch):
    import hexapod.cli.analyze as analyze

    def broken(model, poses):
        raise ZeroDivisionError("a defect")

    monkeypatch.setattr(analyze, "analyze_poses", broken)
    assert main(["analyze", "--pose", *HOME]) == 1
    err = capsys.readouterr().err
    assert err == "hexapod: internal error: ZeroDivisionError: a defect (--debug shows the traceback)\n"
    with pytest.raises(ZeroDivisionError):
        main(["--debug", "analyze", "--pose", *HOME])


def test_a_target_out_of_reach_names_its_legs(capsys):
    q = np.array([0.2, 0.0, 0.40, 0.0, 0.0, 0.0])
    _, margin = rn.ik(q, REF.a, REF.b, REF.l)
    legs = [i + 1 for i in np.flatnonzero(margin <= 0)]
    assert legs  # the numpy re-derivation: these legs cannot reach
    assert main(["move", "0.2", "0", "0.40", "0", "0", "0"]) == 1
    out = capsys.readouterr().out
    assert f"the target unreachable: legs {', '.join(map(str, legs))} cannot reach" in out
