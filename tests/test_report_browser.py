"""report.html of every command opened in headless Chromium (Debian's package, driven by Playwright).

One short run per command (module fixture), then per page: no console error, no request to
anything but the file itself, the 3-D scene drawn; for runs and plans the time slider and
play/pause, and dragging the slider moves the drawn machine to the pose of the frame's time,
checked against the plain numpy re-derivation of the geometry (tests/reference_numpy.py, the
reference machine's numbers from docs/conventions.md). Also: the page loads nothing remote
(its text), the animation stays within its frame budget.

``pytest tests/test_report_browser.py --report-screenshot docs/figures/report.png`` also saves
the README's screenshot of the simulate report (tests/report_screenshot.py takes it from a
longer run).
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from tests import reference_numpy as rn
from tests.browser import Browser

from hexapod.cli.main import main
from hexapod.design import study_from_dict
from hexapod.design.sweep import JOURNAL, Journal, evaluate_chunk, finish, task_spec

pytestmark = pytest.mark.timeout(600)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
MOVING = 2
"""Index of the first moving trace of the machine figure: sliders, then six rods, then the platform."""
STUDY = {
    "machine": "reference",
    "design": {"l": [0.30, 0.45, 2], "psi_p": [10, 40, 2], "psi_b": [60, 110, 2], "ratio": [0.4, 0.7, 2]},
    "poses": {"x": [-0.08, 0.08, 3], "y": [-0.08, 0.08, 3], "z": [0.30, 0.50, 2],
              "roll": [-15, 15, 2], "pitch": [-15, 15, 2], "yaw": [-15, 15, 2]},
    "criteria": {"eps": [0.0, 0.004]},
}


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    root = tmp_path_factory.mktemp("reports")
    runs = {
        "simulate": (["simulate", "figure8", "--duration", "0.3"], 0),
        "hil": (["hil", "figure8", "--duration", "0.3"], 0),
        "plan": (["plan", str(EXAMPLES / "plan_infeasible.toml")], 1),  # a limit broken: a normal answer, exit 1
        "workspace": (["workspace", "--points", "21"], 0),
    }
    for name, (argv, code) in runs.items():
        assert main([*argv, "--out", str(root / name)]) == code, name
    # the sweep's final files (the writer of `hexapod sweep`) without starting a Dask cluster
    study = study_from_dict(STUDY)
    (root / "sweep").mkdir()
    journal = Journal(root / "sweep" / JOURNAL, study)
    journal.append(evaluate_chunk(task_spec(study), [(i, *study.design_values(i)) for i in range(study.n_designs)]))
    finish(study, root / "sweep", journal, 1.0, study.n_designs, 1, [])
    return root


@pytest.fixture(scope="module")
def browser():
    with Browser() as b:
        yield b


def _open(browser: Browser, path: Path):
    browser.errors.clear()
    browser.remote.clear()
    page = browser.open(path)
    return page


def _scene_state(page) -> dict:
    return page.evaluate("""() => {
        const gd = document.getElementById('report-scene');
        const s = (gd.layout.sliders || [])[0];
        return {scene: !!gd._fullLayout.scene, canvas: gd.querySelectorAll('canvas').length,
                frames: (gd._transitionData && gd._transitionData._frames || []).length,
                steps: s ? s.steps.map(x => x.label) : [], active: s ? (s.active || 0) : null,
                buttons: (gd.layout.updatemenus || []).flatMap(m => m.buttons.map(b => b.label)),
                names: gd.data.map(d => d.name || ''),
                data: gd.data.map(d => ({x: Array.from(d.x || []), y: Array.from(d.y || []), z: Array.from(d.z || []),
                                         text: d.text || null}))};
    }""")


def _drawn_pose(state: dict) -> tuple[np.ndarray, np.ndarray]:
    """The platform joints A (6, 3) and the sliders C (6, 3) as the page draws them."""
    plat = state["data"][MOVING + 7]
    A = np.column_stack([plat["x"], plat["y"], plat["z"]])[:6].astype(float)
    sl = state["data"][MOVING]
    C = np.column_stack([sl["x"], sl["y"], sl["z"]]).astype(float)
    return A, C


def _pose_at(path: Path, t: float) -> np.ndarray:
    """The pose (x .. yaw) of the row nearest t of a CSV with those columns (a log, a profile)."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    row = min(rows, key=lambda r: abs(float(r["t"]) - t))
    return np.array([float(row[k]) for k in ("x", "y", "z", "roll", "pitch", "yaw")])


def _rendered_scene(browser: Browser, path: Path) -> dict:
    """The scene of a report page, opened without a script error or a remote request."""
    state = _scene_state(_open(browser, path))
    assert browser.errors == [] and browser.remote == []
    assert state["scene"] and state["canvas"] >= 1
    return state


@pytest.mark.parametrize("kind", ["simulate", "hil", "plan", "workspace", "sweep"])
def test_page_is_self_contained(reports, kind):
    text = (reports / kind / "report.html").read_text(encoding="utf-8")
    assert "<script type='text/javascript'>" in text and "Plotly" in text  # plotly's script inlined
    assert not re.search(r"""<(script|link|img|iframe)\b[^>]*\b(src|href)\s*=\s*["']?\s*(https?:)?//""", text, re.I)
    assert len(text) < 12e6  # plotly's script and a bounded amount of data


@pytest.mark.parametrize("kind, log", [("simulate", "log.csv"), ("hil", "loop.csv"), ("plan", "profile.csv")])
def test_run_report_slider_moves_the_machine(reports, browser, ref, kind, log, request):
    page = _open(browser, reports / kind / "report.html")
    before = _scene_state(page)
    assert browser.errors == [] and browser.remote == []
    assert before["scene"] and before["canvas"] >= 1  # the WebGL scene is drawn
    assert {"▶ play", "❚❚ pause"} <= set(before["buttons"])
    assert 2 <= len(before["steps"]) == before["frames"] <= 200
    shot0 = page.locator("#report-scene").screenshot() if kind == "simulate" else None  # WebGL read-back is slow: once

    page.locator("#report-scene").scroll_into_view_if_needed()
    rail = page.locator("#report-scene .slider-rail-rect").bounding_box()
    page.mouse.click(rail["x"] + 0.8 * rail["width"], rail["y"] + rail["height"] / 2)
    page.wait_for_function("() => (document.getElementById('report-scene').layout.sliders[0].active || 0) > 0")
    page.wait_for_timeout(300)
    after = _scene_state(page)
    assert browser.errors == []
    k = after["active"]
    assert k > len(after["steps"]) // 2
    t = float(after["steps"][k])
    q = _pose_at(reports / kind / log, t)

    # the drawn pose is the logged pose at the frame's time, by the plain numpy geometry
    A, C = _drawn_pose(after)
    np.testing.assert_allclose(A, rn.platform_points(q, ref.a), atol=1e-9)
    theta, _ = rn.ik(q, ref.a, ref.b, ref.l)
    np.testing.assert_allclose(C, rn.slider_points(theta, ref.b), atol=1e-9)
    A0, _ = _drawn_pose(before)
    q0 = _pose_at(reports / kind / log, float(before["steps"][0]))
    np.testing.assert_allclose(A0, rn.platform_points(q0, ref.a), atol=1e-9)
    assert np.max(np.abs(A - A0)) > 1e-4  # the machine moved
    if shot0 is not None:
        assert page.locator("#report-scene").screenshot() != shot0  # what is drawn changed too

    series = page.evaluate("""() => { const gd = document.getElementById('report-series');
        return {names: gd.data.map(d => d.name), shapes: (gd.layout.shapes || []).map(s => [s.yref, s.x0])}; }""")
    if kind == "plan":  # every violation marked on the time axes
        report = json.loads((reports / kind / "report.json").read_text())
        marked = {round(x, 6) for yref, x in series["shapes"] if yref == "paper"}
        assert report["violations"] and {round(v["time"], 6) for v in report["violations"]} <= marked
    else:
        assert {"e_x", "e_roll", "Q1", "σ·det(E) margin", "α margin", "solve time"} <= set(series["names"])
    screenshot = request.config.getoption("--report-screenshot", default=None)
    if screenshot and kind == "simulate":
        page.set_viewport_size({"width": 1280, "height": 900})
        page.locator("#report-scene").screenshot(path=screenshot)


def test_workspace_report_colours_every_point(reports, browser):
    state = _rendered_scene(browser, reports / "workspace" / "report.html")
    with open(reports / "workspace" / "workspace.csv") as f:
        rows = list(csv.DictReader(f))
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["limit"]] = counts.get(r["limit"], 0) + 1
    slice_traces = {n: len(d["x"]) for n, d in zip(state["names"], state["data"]) if n.startswith("slice")}
    drawn = {("feasible" if "every limit holds" in n else n.split("first broken: ")[1].split(" (")[0]): k
             for n, k in slice_traces.items()}
    assert drawn == counts  # every grid point of workspace.csv drawn once, in its first broken limit's trace
    assert any(n.startswith("volume: every limit holds") for n in state["names"])
    assert any(n.startswith("holds for every orientation") for n in state["names"])


def test_sweep_report_names_every_design(reports, browser):
    state = _rendered_scene(browser, reports / "sweep" / "report.html")
    with open(reports / "sweep" / "pareto.csv") as f:
        pareto = list(csv.DictReader(f))
    eps = sorted({float(r["eps"]) for r in pareto})
    for e in eps:
        rows = [r for r in pareto if float(r["eps"]) == e]
        trace = next(d for n, d in zip(state["names"], state["data"]) if n.startswith(f"ε = {e:.3g} m³: Pareto"))
        assert len(trace["x"]) == len(rows)
        for r, text in zip(rows, trace["text"]):
            assert f"H1 = l = {float(r['l']) * 1e3:.1f} mm" in text and f"H2 = ψ_p = {float(r['psi_p_deg']):.2f}°" in text
            assert f"H3 = ψ_b = {float(r['psi_b_deg']):.2f}°" in text and f"H4 = R_p/R_b = {float(r['ratio']):.3f}" in text
            assert f"N_p = {r['N_p']}<" in text and "(Pareto)" in text
    assert sum("reference machine" in n for n in state["names"]) == len(eps)
