"""`dungeon health`, `merge`, `versions`, `rollback`: a site with a partial re-survey, end to end."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from dungeon.cli import main
from dungeon.fingerprints.merge import MergePolicy, merge_survey
from dungeon.fingerprints.store import SiteStore
from dungeon.freshness.changes import ChangeParams
from dungeon.freshness.health import floor_plans, site_health
from dungeon.types import FingerprintTable

from tests.helpers.radio_field import AP_XY, B, DAY, T0, grid, make_field


@pytest.fixture()
def site(data_dir):
    """Survey 1: the whole floor on day 0 (published). Survey 2: day 30, only x <= 10, AP 1 gone, AP 6 +9 dB."""
    with SiteStore.open(data_dir, "lab", create=True) as st:
        s1 = st.add_survey("day0", "test", start_utc=T0)
        st.publish(st.add_fingerprints(s1, make_field(grid(0, 30, 0, 12))), "first survey")
        aps = dict(AP_XY)
        del aps[B[0]]
        s2 = st.add_survey("day30-partial", "test", start_utc=T0 + 30 * DAY)
        st.add_fingerprints(s2, make_field(grid(0.5, 10, 0.5, 11.5, 1.5), aps, t=T0 + 30 * DAY, seed=5,
                                      offsets={B[5]: 9.0}))
    return data_dir


def test_health_of_a_pending_partial_resurvey(site, tmp_path, capsys):
    code = main(["health", "--site", "lab", "--data-dir", str(site), "--report", str(tmp_path / "r"), "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["summary"]["mode"] == "survey" and out["summary"]["survey"] == 2 and out["summary"]["version"] == 1
    changed = {a["bssid"]: a for a in out["changed_aps"]}
    assert changed[B[0]]["status"] == "disappeared" and changed[B[0]]["old_only"] >= 20
    assert changed[B[5]]["status"] == "shifted" and changed[B[5]]["shift_db"] == pytest.approx(9.0, abs=1.5)
    assert set(changed) == {B[0], B[5]}
    # partial: the right side is listed after every re-surveyed area, as not re-surveyed
    areas = out["areas"]
    checked = [a for a in areas if a["scans"] > 0]
    unchecked = [a for a in areas if a["scans"] == 0]
    assert checked and unchecked
    walked = {(int(x // 4), int(y // 4)) for x, y in grid(0.5, 10, 0.5, 11.5, 1.5)}
    assert {(int(a["x0"] // 4), int(a["y0"] // 4)) for a in checked} == walked  # 4 m cells
    assert sum(a["scans"] for a in checked) == len(grid(0.5, 10, 0.5, 11.5, 1.5))
    assert max(a["rank"] for a in checked) < min(a["rank"] for a in unchecked)
    assert [a["rank"] for a in areas] == sorted(a["rank"] for a in areas)
    assert [a["expected_m"] for a in checked] == sorted((a["expected_m"] for a in checked), reverse=True)
    for name in ("health.json", "aps.csv", "areas.csv", "heatmap.png", "report.md"):
        assert (tmp_path / "r" / name).stat().st_size > 0
    assert (tmp_path / "r" / "aps.csv").read_text().count("\n") == 3  # header + two APs
    assert "Areas to re-survey first" in (tmp_path / "r" / "report.md").read_text()


def test_merge_then_health_compares_with_the_base_version(site, capsys):
    assert main(["merge", "--site", "lab", "--survey", "2", "--data-dir", str(site), "--json"]) == 0
    merged = json.loads(capsys.readouterr().out)
    assert merged["version"] == 2 and merged["meta"]["superseded"] > 0
    with SiteStore.open(site, "lab", readonly=True) as st:
        rep, how = site_health(st)
        assert how == {"mode": "survey", "survey": 2, "version": 1}
        assert {a.bssid for a in rep.changed_aps()} == {B[0], B[5]}
    assert main(["versions", "--site", "lab", "--data-dir", str(site), "--json"]) == 0
    vs = json.loads(capsys.readouterr().out)["versions"]
    assert [v["current"] for v in vs] == [False, True]
    assert main(["rollback", "--site", "lab", "--version", "1", "--data-dir", str(site)]) == 0
    with SiteStore.open(site, "lab", readonly=True) as st:
        assert st.current_version() == 1 and len(st.load_table()) == 31 * 13


def test_single_survey_site_gets_a_self_check(data_dir, tmp_path, capsys):
    with SiteStore.open(data_dir, "one", create=True) as st:
        s1 = st.add_survey("day0", "test", start_utc=T0)
        st.publish(st.add_fingerprints(s1, make_field(grid(0, 30, 0, 12))))
    assert main(["health", "--site", "one", "--data-dir", str(data_dir), "--report", str(tmp_path / "r")]) == 0
    cap = capsys.readouterr()
    assert "self-check" in cap.out and "Areas to re-survey first" in cap.out
    assert (tmp_path / "r" / "heatmap.png").exists()


def _magenta(png: Path) -> int:
    """Pixels of a PNG that are the test plan's magenta (no colour map of the heatmap has it)."""
    from PIL import Image

    a = np.asarray(Image.open(png).convert("RGB")).astype(int)
    return int(((np.abs(a - [255, 0, 255]) < 30).all(axis=2)).sum())


def test_heatmap_uses_the_stored_floor_plan(site, tmp_path):
    """The heatmap draws the stored plan: a magenta plan image shows up in it, and not without the plan."""
    from PIL import Image

    before = tmp_path / "before"
    assert main(["health", "--site", "lab", "--data-dir", str(site), "--report", str(before)]) == 0
    img = Image.new("RGB", (320, 140), (255, 0, 255))
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    w2p = [[10.0, 0.0, 5.0], [0.0, -10.0, 130.0]]  # 10 px/m, y up
    with SiteStore.open(site, "lab") as st:
        st.put_asset("floorplan.png", buf.getvalue(), "image/png", {"world_to_pixel": w2p})
        plans = floor_plans(st, [0])
        assert plans[0][0].shape == (140, 320, 3)
        np.testing.assert_allclose(plans[0][1], w2p)
    assert main(["health", "--site", "lab", "--data-dir", str(site), "--report", str(tmp_path / "r")]) == 0
    assert _magenta(before / "heatmap.png") == 0
    assert _magenta(tmp_path / "r" / "heatmap.png") > 5000  # the 32 m x 14 m plan behind the areas


def test_health_refuses_unaligned_survey_and_unknown_site(site, capsys):
    with SiteStore.open(site, "lab") as st:
        own = st.add_survey("ipad-own-frame", "test", frame="own")
        st.add_fingerprints(own, make_field(grid(0, 5, 0, 5)))
    assert main(["health", "--site", "lab", "--data-dir", str(site), "--survey", str(own)]) == 4
    assert "own frame" in capsys.readouterr().err
    assert main(["merge", "--site", "lab", "--data-dir", str(site), "--survey", str(own)]) == 4
    with SiteStore.open(site, "lab", readonly=True) as st:
        assert len(st.versions()) == 1
    assert main(["health", "--site", "nope", "--data-dir", str(site)]) == 3
    err = capsys.readouterr().err
    assert "unknown site" in err and "Traceback" not in err


def test_merge_refuses_survey_far_from_the_site(site, capsys):
    with SiteStore.open(site, "lab") as st:
        far = st.add_survey("elsewhere", "test", start_utc=T0 + DAY)
        # the same radio field, but positions 200 m away: an unaligned survey marked 'site' by mistake
        st.add_fingerprints(far, _moved(make_field(grid(0, 10, 0, 10, 2.0), t=T0 + DAY), 200.0))
    code = main(["merge", "--site", "lab", "--data-dir", str(site), "--survey", str(far)])
    assert code == 4 and "does not overlap" in capsys.readouterr().err
    code = main(["health", "--site", "lab", "--data-dir", str(site), "--survey", str(far)])
    assert code == 4 and "does not overlap" in capsys.readouterr().err
    with SiteStore.open(site, "lab", readonly=True) as st:
        assert len(st.versions()) == 1


def _moved(t: FingerprintTable, dx: float) -> FingerprintTable:
    t.positions = t.positions + np.array([dx, dx, 0.0])
    return t


def test_library_merge_policy_from_health_flow(site):
    with SiteStore.open(site, "lab") as st:
        v = merge_survey(st, 2, MergePolicy(radius_m=1.0))
        cur = st.load_table(v)
        assert (cur.survey_ids == 2).sum() == len(st.load_table(survey_id=2))


def test_equad01_self_check_on_real_data(shared_data, data_dir, tmp_path, capsys):
    from dungeon.recordings.base import get_reader

    table = get_reader("dungeon-csv").read(shared_data / "dungeonassistant" / "equad01_dataset.csv",
                                           tz="America/New_York").to_fingerprints()
    with SiteStore.open(data_dir, "equad01", create=True) as st:
        sid = st.add_survey("equad01", "dungeon-csv", start_utc=float(np.nanmin(table.times)))
        st.publish(st.add_fingerprints(sid, table), "first survey")
        rep, how = site_health(st, params=ChangeParams(k=1, fill=-100.0, cell_m=5.0))
    assert how["mode"] == "self-check"
    # rows more than 30 s apart, 1-NN, -100: the reference is a 3-D mean of 6.59 m, median 5.70 m
    assert rep.summary["unknown"] == 121  # rows with no WiFi at all
    assert rep.summary["scans"] == 1957 - 121
    assert 6.0 < float(np.mean(rep.residuals)) <= 6.6 and 5.2 < rep.summary["median_m"] <= 5.71
    assert rep.ranked_areas()[0].expected_m > 2 * rep.summary["median_m"]
    assert main(["health", "--site", "equad01", "--data-dir", str(data_dir), "--report", str(tmp_path / "r"),
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["summary"]["mode"] == "self-check"


def test_areas_follow_a_turned_floor_plan(data_dir, tmp_path):
    """A plan turned by 30 degrees: areas are cells of plan metres, named with the floor label."""
    from dungeon.freshness.health import write_report
    from dungeon.labels import area_label
    from dungeon.planframe import plan_transform, site_to_plan
    from PIL import Image

    turn = 30.0
    w2p = plan_transform(turn, 10.0, (-10.0, -20.0), (40.0, 30.0))
    buf = io.BytesIO()
    Image.new("L", (500, 500), 255).save(buf, format="PNG")
    with SiteStore.open(data_dir, "turned", create=True) as st:
        s1 = st.add_survey("day0", "test", start_utc=T0)
        st.publish(st.add_fingerprints(s1, make_field(grid(0, 30, 0, 12), floor=-1)))
        s2 = st.add_survey("day30", "test", start_utc=T0 + 30 * DAY)
        new_xy = grid(0.5, 10, 0.5, 11.5, 1.5)
        st.add_fingerprints(s2, make_field(new_xy, t=T0 + 30 * DAY, seed=5, floor=-1))
        st.put_asset("floorplan.png", buf.getvalue(), "image/png", {"world_to_pixel": w2p.tolist()})
        rep, _ = site_health(st)
        files = write_report(rep, st, tmp_path / "r")
    assert rep.summary["rotation_deg"] == pytest.approx(turn) and rep.summary["frame"] == "plan"
    # every re-surveyed scan lies in a checked cell of plan metres (4 m), none elsewhere
    q = site_to_plan(new_xy, turn)
    walked = {(int(np.floor(x / 4)), int(np.floor(y / 4))) for x, y in q}
    checked = [a for a in rep.areas if a.scans > 0]
    assert {(int(np.floor(a.x0 / 4)), int(np.floor(a.y0 / 4))) for a in checked} == walked
    assert sum(a.scans for a in checked) == len(new_xy)
    a = rep.ranked_areas()[0]
    assert a.label == area_label(-1, a.x0, a.x1, a.y0, a.y1) and a.label.startswith("ground: x ")
    assert " m, y " in a.label and "-1" not in a.label.split(":")[0]
    assert "ground" in files["markdown"].read_text()
