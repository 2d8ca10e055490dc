"""docs/outputs.md against the files the commands write: every CSV file the commands emit has
a table, and each table lists exactly the file's header, in order, with a unit for each."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hexapod.cli.main import main
from hexapod.design import study_from_dict
from hexapod.design.sweep import JOURNAL, Journal, evaluate_chunk, finish, task_spec

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "outputs.md"

TINY = {
    "machine": "reference",
    "design": {"l": [0.30, 0.45, 2], "psi_p": [10, 40, 2], "psi_b": [80, 80, 1], "ratio": [0.5, 0.5, 1]},
    "poses": {"x": [-0.05, 0.05, 2], "y": [-0.05, 0.05, 2], "z": [0.35, 0.45, 2],
              "roll": [-5, 5, 2], "pitch": [0, 0, 1], "yaw": [0, 0, 1]},
    "criteria": {"eps": [0.0, 0.004]},
}


def documented() -> dict[str, list[tuple[str, str]]]:
    """{file name: [(column, unit)]} from the page's sections whose heading names CSV files."""
    tables: dict[str, list[tuple[str, str]]] = {}
    for section in re.split(r"^## ", DOC.read_text(encoding="utf-8"), flags=re.M)[1:]:
        heading, _, body = section.partition("\n")
        files = re.findall(r"`([\w.]+\.csv)`", heading)
        if not files:
            continue
        rows = []
        for line in body.splitlines():
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip().strip("|"))] if line.startswith("|") else []
            if len(cells) == 3 and cells[0].startswith("`"):
                rows += [(name, cells[1]) for name in re.findall(r"`(\w+)`", cells[0])]
        for f in files:
            tables[f] = rows
    return tables


def _calibration_measurements(path: Path) -> None:
    """Twelve poses of the reference machine with their slider readings (numpy IK)."""
    import numpy as np
    from tests import reference_numpy as rn
    from tests.conftest import REF, reference_box_poses

    poses = reference_box_poses(np.random.default_rng(1), 12)
    lines = ["theta1,theta2,theta3,theta4,theta5,theta6,x,y,z,roll,pitch,yaw"]
    for q in poses:
        values = [*rn.ik(q, REF.a, REF.b, REF.l)[0].tolist(), *q[:3].tolist(), *np.degrees(q[3:]).tolist()]
        lines.append(",".join(repr(float(v)) for v in values))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> dict[str, Path]:
    """Every CSV file of a short run of each command that writes one."""
    out = tmp_path_factory.mktemp("outputs")
    assert main(["simulate", "figure8", "--duration", "0.02", "--out", str(out / "sim")]) == 0
    assert main(["hil", "figure8", "--duration", "0.02", "--out", str(out / "hil")]) == 0
    assert main(["plan", str(ROOT / "examples" / "plan_two_moves.toml"), "--out", str(out / "plan")]) == 0
    assert main(["workspace", "--points", "3", "--out", str(out / "ws")]) == 0
    _calibration_measurements(out / "tracker.csv")
    assert main(["calibrate", str(out / "tracker.csv"), "--out", str(out / "cal")]) == 0
    (out / "tracker.csv").unlink()
    study = study_from_dict(TINY)  # the sweep's writers, without starting a Dask cluster
    journal = Journal(out / "sweep" / JOURNAL, study)
    (out / "sweep").mkdir()
    journal.append(evaluate_chunk(task_spec(study), [(i, *study.design_values(i)) for i in range(study.n_designs)]))
    finish(study, out / "sweep", journal, 1.0, study.n_designs, 1, [])
    files: dict[str, Path] = {}
    for p in sorted(out.rglob("*.csv")):
        assert p.name not in files, f"two commands write {p.name}"
        files[p.name] = p
    return files


def test_every_csv_written_is_documented(written):
    assert sorted(written) == sorted(documented())


def test_the_tables_are_the_headers(written):
    tables = documented()
    for name, path in written.items():
        header = path.read_text(encoding="utf-8").splitlines()[0].split(",")
        assert [c for c, _ in tables[name]] == header, name
        assert all(unit for _, unit in tables[name]), f"{name}: a column without a unit"
