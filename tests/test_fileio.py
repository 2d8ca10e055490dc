"""The output toolkit: CSV cells read back to the same floats, JSON without NaN, files with
the process umask, fsync before rename, and a result set replaced as a whole or not at all."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from hexapod.models import fileio
from hexapod.models.fileio import ResultSet, atomic_write, csv_text, json_text, write_csv, write_json


def _bits(x: float) -> bytes:
    return struct.pack("<d", x)


def test_csv_floats_read_back_bit_for_bit():
    rng = np.random.default_rng(3)
    values = np.concatenate([rng.standard_normal(200) * 10.0 ** rng.integers(-300, 300, 200),
                             [0.0, -0.0, 5e-324, 1.7976931348623157e308, 0.1, 1 / 3, 2.0**-1074 * 3]])
    table = values.reshape(-1, 3)
    text = csv_text(["a", "b", "c"], table)
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0] == ["a", "b", "c"] and len(rows) == len(table) + 1
    back = np.array([[float(c) for c in r] for r in rows[1:]])
    assert [_bits(x) for x in back.ravel()] == [_bits(x) for x in table.ravel()]


def test_csv_cells_empty_int_and_text():
    rows = [[1.5, math.nan, 3.0, "feasible", None], [np.float64(-2.25), math.inf, np.int64(7), "a,b", ""]]
    text = csv_text(["x", "y", "status", "limit", "note"], rows, int_columns=("status",))
    assert text == 'x,y,status,limit,note\n1.5,,3,feasible,\n-2.25,,7,"a,b",\n'
    assert list(csv.reader(io.StringIO(text)))[2][3] == "a,b"
    # the format of the logs before the toolkit: repr of every float, an int status, "" for NaN
    log = np.array([[0.001, 0.1 + 0.2, 2.0, math.nan], [0.002, -1e-17, 0.0, 1.25e-4]])
    expected = "t,x,mpc_status,solve_time\n" + "".join(
        f"{repr(r[0])},{repr(r[1])},{int(r[2])},{'' if math.isnan(r[3]) else repr(r[3])}\n" for r in log.tolist())
    assert csv_text(["t", "x", "mpc_status", "solve_time"], log, int_columns={"mpc_status"}) == expected
    assert csv_text(["a"], [], int_columns=()) == "a\n"
    assert csv_text(["a", "b"], [[1.0, 2.0]], header=False) == "1.0,2.0\n"
    with pytest.raises(ValueError, match="a row of 1 values for 2 columns"):
        csv_text(["a", "b"], [[1.0]])


def test_json_numpy_and_non_finite():
    obj = {"a": np.float64(0.1), "b": np.int32(3), "c": np.array([[1.0, np.nan], [np.inf, -2.0]]),
           "d": [math.nan, (1, 2)], "e": np.bool_(True), np.int64(4): None, "f": "text"}
    text = json_text(obj)
    assert text.endswith("}\n") and not text.endswith("\n\n")
    assert text.startswith('{\n  "a": 0.1,')  # indent 2
    assert json.loads(text) == {"a": 0.1, "b": 3, "c": [[1.0, None], [None, -2.0]], "d": [None, [1, 2]],
                                "e": True, "4": None, "f": "text"}
    with pytest.raises(TypeError):
        json_text({"path": Path("x")})


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_files_get_the_process_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        write_csv(tmp_path / "a.csv", ["x"], [[1.0]])
        write_json(tmp_path / "b.json", {"x": 1})
        atomic_write(tmp_path / "c.bin", lambda p: p.write_bytes(b"\0"))
        with ResultSet(tmp_path / "run") as rs:
            rs.write_text("d.txt", "d\n")
    finally:
        os.umask(old)
    for p in (tmp_path / "a.csv", tmp_path / "b.json", tmp_path / "c.bin", tmp_path / "run" / "d.txt"):
        assert p.stat().st_mode & 0o777 == 0o666 & ~umask, p


def _record(monkeypatch) -> list[tuple[str, str]]:
    calls: list[tuple[str, str]] = []
    real_fsync, real_replace, real_open = os.fsync, os.replace, os.open
    names: dict[int, str] = {}

    def open_(path, flags, *a, **k):
        fd = real_open(path, flags, *a, **k)
        names[fd] = Path(path).name
        return fd

    monkeypatch.setattr(fileio.os, "open", open_)
    monkeypatch.setattr(fileio.os, "fsync", lambda fd: (calls.append(("fsync", names.get(fd, "?"))), real_fsync(fd))[1])
    monkeypatch.setattr(fileio.os, "replace", lambda a, b: (calls.append(("replace", Path(b).name)), real_replace(a, b))[1])
    return calls


def test_fsync_before_rename(tmp_path, monkeypatch):
    calls = _record(monkeypatch)
    write_json(tmp_path / "s.json", {"x": 1})
    kinds = [k for k, _ in calls]
    assert kinds == ["fsync", "replace", "fsync"]
    assert calls[0][1].startswith(".s.json.") and calls[2][1] == tmp_path.name  # the file, then its folder
    calls.clear()
    with ResultSet(tmp_path / "run") as rs:
        rs.write_csv("log.csv", ["t"], [[0.0]])
        rs.write_json("summary.json", {})
        rs.path("plot.png").write_bytes(b"png")
    assert calls[:3] == [("fsync", "log.csv"), ("fsync", "summary.json"), ("fsync", "plot.png")]
    assert calls[3:6] == [("replace", "log.csv"), ("replace", "summary.json"), ("replace", "plot.png")]
    assert calls[6] == ("fsync", "run")


def test_atomic_write_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "x.csv"
    target.write_text("old\n")

    def fail(p: Path) -> None:
        p.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(target, fail)
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.csv"]


def test_result_set_replaces_every_file_or_none(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "log.csv").write_text("old log\n")
    (out / "summary.json").write_text("old summary\n")
    (out / "notes.txt").write_text("not ours\n")

    with pytest.raises(RuntimeError, match="the solver failed"):
        with ResultSet(out) as rs:
            rs.write_csv("log.csv", ["t"], [[1.0]])
            rs.write_json("summary.json", {"new": True})
            raise RuntimeError("the solver failed")
    assert sorted(p.name for p in out.iterdir()) == ["log.csv", "notes.txt", "summary.json"]
    assert (out / "log.csv").read_text() == "old log\n" and (out / "summary.json").read_text() == "old summary\n"

    with pytest.raises(FileNotFoundError, match="plot.png"):  # asked for, never written: nothing moves
        with ResultSet(out) as rs:
            rs.write_json("summary.json", {"new": True})
            rs.path("plot.png")
    assert (out / "summary.json").read_text() == "old summary\n"
    assert sorted(p.name for p in out.iterdir()) == ["log.csv", "notes.txt", "summary.json"]

    with ResultSet(out) as rs:
        final = rs.write_csv("log.csv", ["t"], [[1.0]])
        rs.write_json("summary.json", {"new": True})
        assert final == out / "log.csv" and final.read_text() == "old log\n"  # not replaced before the commit
    assert (out / "log.csv").read_text() == "t\n1.0\n" and json.loads((out / "summary.json").read_text()) == {"new": True}
    assert (out / "notes.txt").read_text() == "not ours\n"
    assert sorted(p.name for p in out.iterdir()) == ["log.csv", "notes.txt", "summary.json"]


def test_result_set_removes_the_folder_it_created_on_error(tmp_path):
    out = tmp_path / "a" / "b"
    with pytest.raises(KeyboardInterrupt):
        with ResultSet(out) as rs:
            rs.write_text("x.txt", "x")
            raise KeyboardInterrupt
    assert not (tmp_path / "a").exists()
    with pytest.raises(ValueError, match="plain file name"):
        with ResultSet(out) as rs:
            rs.path("../x.txt")
    with pytest.raises(RuntimeError, match="outside"):
        ResultSet(out).path("x.txt")
