"""The demo's site report on a small simulated building: the plan turned to the true walls, the page
in Debian's chromium (every figure loads, Table 1 as in report.json), the demo printing its path."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tests.helpers.browser import chromium_page

#: the alignment tests' small building (30 m x 20 m)
SMALL = {"width": 30.0, "depth": 20.0, "corridors_x": 1, "corridors_y": 2}

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo (LiDAR on) on the small building: day 0 mapped, day 1 aligned and scored."""
    from dungeon.workflows.demo import DemoConfig, run_demo

    res = run_demo(tmp_path_factory.mktemp("demo") / "w",
                   DemoConfig(seed=3, days=(0, 1), minutes=1.5, test_minutes=1.5, fps=4.0), building=SMALL)
    assert res.ok and res.html_report is not None, res.stages
    return res


def _true_wall_yaw(scenario: Path) -> float:
    """Direction (deg) of the building's x axis in the site frame (day 0's ARKit frame turned z up)."""
    t = np.asarray(json.loads((scenario / "day00" / "truth" / "transform.json").read_text())["arkit_to_building"])
    # site (x, y, z) = (x, -z, y) of ARKit, so building = T @ site_to_arkit(site)
    b = t[:3, :3] @ np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    return math.degrees(math.atan2(b[0, 1], b[0, 0]))


def test_demo_plan_is_axis_aligned_with_the_true_walls(demo):
    from dungeon.fingerprints.store import SiteStore
    from dungeon.mapping.floorplan import load_from_site

    with SiteStore.open(demo.data_dir, demo.site, readonly=True) as st:
        plan = load_from_site(st)[0]
    truth = _true_wall_yaw(demo.work / "scenario")
    off = (plan.rotation_deg - truth + 45.0) % 90.0 - 45.0
    print(f"\nplan turned {plan.rotation_deg:.2f} deg; building walls at {truth:.2f} deg (mod 90: {off:+.2f} deg)")
    assert abs(off) < 2.0
    # the true walls, through the true site -> building transform, run along the plan's axes
    walls = np.asarray(json.loads((demo.work / "scenario" / "day00" / "truth" / "walls.json").read_text())["segments"])
    t = math.radians(truth)
    r = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])  # building -> site directions
    d = (walls[:, 2:4] - walls[:, :2]) @ r.T
    q = plan.to_plan(d) - plan.to_plan(np.zeros((1, 2)))
    long = np.hypot(q[:, 0], q[:, 1]) > 1.0
    along = np.degrees(np.arctan2(np.minimum(abs(q[long, 0]), abs(q[long, 1])),
                                  np.maximum(abs(q[long, 0]), abs(q[long, 1]))))
    assert along.max() < 2.0


def test_demo_prints_the_html_report_last(demo):
    from rich.console import Console

    from dungeon.cli.demo import print_result

    buf = io.StringIO()
    print_result(demo, Console(file=buf, width=200))
    last = buf.getvalue().strip().splitlines()[-1]
    assert last == f"HTML report: {demo.html_report}" and Path(demo.html_report).is_file()


def test_site_report_table1_matches_the_demo(demo):
    """The report's paper 1-NN rows come from the site alone; the demo scored the same walk itself."""
    rep = json.loads((Path(demo.html_report).parent / "report.json").read_text())
    rows = {(r["day"], r["localizer"]): r for r in rep["table1"]}
    ours = rows[(1, "paper 1-NN")]["stats"]
    theirs = demo.table1[1]["paper 1-NN"].stats
    assert ours["n"] == theirs["n"] > 10
    for k in ("mean_3d", "median_3d", "p75_3d", "max_3d"):
        assert ours[k] == pytest.approx(theirs[k], abs=1e-9), k
    assert set(rep["figures"]) >= {"cdf", "coverage", "mapping-1", "alignment-2", "heatmap", "floorplan"}
    assert rep["mapping"][0]["loops_kept"] + rep["mapping"][0]["loops_refused"] > 0
    assert rep["alignments"][0]["fitness"] == pytest.approx(demo.alignment[1].fitness)
    assert all(a["label"].startswith("ground: x ") for a in rep["health"]["areas"])


def test_site_report_in_chromium(demo, tmp_path):
    page_path = Path(demo.html_report)
    rep = json.loads((page_path.parent / "report.json").read_text())
    shot = tmp_path / "report.png"
    with chromium_page(height=900) as (page, _errors):
        requests: list[str] = []
        page.on("request", lambda r: requests.append(r.url))
        page.goto(page_path.as_uri())
        page.wait_for_load_state("load")
        images = page.evaluate("Array.from(document.images).map(i => [i.getAttribute('src'), i.complete, "
                               "i.naturalWidth, i.naturalHeight])")
        cells = page.evaluate("Array.from(document.querySelectorAll('td[data-row]')).map(td => "
                              "[Number(td.dataset.row), td.dataset.key, td.textContent])")
        page.screenshot(path=str(shot), full_page=True)
        # a narrow window: every table stays inside the page (it scrolls in its own box), the page never
        # scrolls sideways
        page.set_viewport_size({"width": 640, "height": 900})
        widths = page.evaluate(
            "() => { const b = document.body.getBoundingClientRect().right;"
            " return {page: document.documentElement.scrollWidth, view: window.innerWidth,"
            " out: Array.from(document.querySelectorAll('table')).filter(t => t.parentElement"
            ".getBoundingClientRect().right > b + 1).length, tables: document.querySelectorAll('table').length,"
            " wide: Array.from(document.querySelectorAll('table')).filter(t => t.scrollWidth > b).length}; }")
    assert widths["page"] <= widths["view"] and widths["out"] == 0, widths
    assert widths["tables"] >= 4 and widths["wide"] >= 1, widths  # some table is wider than the page
    # the later survey's stored trajectory is drawn on its alignment figure
    assert rep["alignments"] and all(a["trajectory_points"] > 10 for a in rep["alignments"]), rep["alignments"]
    # every figure of report.json is on the page and loaded (no broken image)
    assert sorted(src for src, *_ in images) == sorted(rep["figures"].values())
    broken = [src for src, done, w, h in images if not (done and w > 0 and h > 0)]
    assert not broken, broken
    assert all(u.startswith("file://") for u in requests), requests  # nothing from the network
    # Table 1 on the page is report.json's, cell by cell
    assert len(cells) == len(rep["table1"]) * 8
    for row, key, text in cells:
        v = rep["table1"][row]["stats"][key]
        assert text == (str(v) if key == "n" else f"{v:.2f}"), (row, key, text, v)
    assert shot.stat().st_size > 50_000
    print(f"\nscreenshot: {shot}")
