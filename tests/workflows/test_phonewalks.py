"""Phone-only surveys end to end: `dungeon ingest --walk` on a small simulated site, the refusals,
and the phone refresh merge (`dungeon merge`) with its guard.

The site: a simulated 40 m x 30 m building whose day-0 fingerprints are the simulator's own scans
along every corridor (positions = the building frame = the site frame), its walls drawn into the
site's floor-plan asset. The phone walk: the simulator's day-9 GetSensorData log (radio of day 9).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from dungeon.cli import main
from dungeon.fingerprints.store import SiteStore

SITE = "lab"
T0 = 1.70e9  # day 9's start (true UTC); day 0 nine days before
PX = 10.0  # floor plan pixels per metre


def _floorplan(building) -> tuple[bytes, list]:
    from PIL import Image, ImageDraw

    w, h = int(building.params.width * PX) + 20, int(building.params.depth * PX) + 20
    img = Image.new("L", (w, h), 255)
    d = ImageDraw.Draw(img)
    w2p = [[PX, 0.0, 10.0], [0.0, -PX, h - 10.0]]
    for x0, y0, x1, y1 in building.walls.tolist():
        d.line([(PX * x0 + 10, h - 10 - PX * y0), (PX * x1 + 10, h - 10 - PX * y1)], fill=0, width=2)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue(), w2p


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    from dungeon.fingerprints.build import table_from_scans
    from dungeon.simulate.building import make_building
    from dungeon.simulate.radio import RadioParams, make_radio_map
    from dungeon.simulate.scenario import simulate_phone_walk
    from dungeon.simulate.walker import WalkParams

    root = tmp_path_factory.mktemp("lab")
    b = make_building(width=40.0, depth=30.0, seed=3)
    rm = make_radio_map(b, RadioParams(shared_history=True), seed=3)
    nodes, edges = b.corridor_graph()
    pts = np.vstack([np.linspace(nodes[i], nodes[j], max(int(np.linalg.norm(nodes[j] - nodes[i]) / 0.7), 2))
                     for i, j in edges])
    pos = np.column_stack([pts, np.full(len(pts), 1.3)])
    rng = np.random.default_rng(5)
    rows = np.vstack([rm.scan(rm.mean_rssi(pos, b), rng) for _ in range(2)])
    scans = [{rm.bssids[k]: float(r[k]) for k in np.flatnonzero(np.isfinite(r))} for r in rows]
    keep = [i for i, s in enumerate(scans) if s]
    table = table_from_scans([scans[i] for i in keep], np.vstack([pos, pos])[keep],
                             times=np.full(len(keep), T0 - 9 * 86400.0))
    data = root / "data"
    with SiteStore.open(data, SITE, create=True) as st:
        sid = st.add_survey("day 0", "simulated", device="sim", start_utc=T0 - 9 * 86400.0)
        ids = st.add_fingerprints(sid, table)
        st.publish(ids, "day 0")
        png, w2p = _floorplan(b)
        st.put_asset("floorplan.png", png, "image/png", {"world_to_pixel": w2p})
    day = simulate_phone_walk(root / "sim", 9, b, rm, 3, 3.0, WalkParams(fps=3.0), T0)
    return {"data": data, "building": b, "radio": rm, "day": day, "root": root}


def _ingest(lab, *extra: str) -> int:
    return main(["ingest", "--site", SITE, "--data-dir", str(lab["data"]), *extra])


@pytest.fixture(scope="module")
def placed(lab):
    import contextlib

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert _ingest(lab, "--walk", str(lab["day"].log), "--json") == 0
    return json.loads(buf.getvalue())


def test_ingest_walk_stores_an_estimated_phone_survey(lab, placed):
    (w,) = placed["walks"]
    assert placed["format"] == "getsensordata" and placed["kind"] == "phone"
    with SiteStore.open(lab["data"], SITE, readonly=True) as st:
        s = st.survey(w["survey_id"])
        assert s["kind"] == "phone" and s["frame"] == "site"
        assert st.current_version() == 1  # stored, not published
        t = st.load_table(survey_id=w["survey_id"])
        sigma = st.placement_sigma(t.ids)
        base = st.placement_sigma(st.load_table().ids)
    assert len(t) == w["fingerprints"] >= 0.7 * w["scans"]
    assert np.all(np.isfinite(sigma) & (sigma > 0)) and np.all(np.isnan(base))  # estimated vs surveyed
    # placed where the walker was: the simulator's truth (building frame = site frame here)
    z = np.load(lab["day"].truth / "scans.npz")
    clock = json.loads((lab["day"].truth / "clock.json").read_text())
    j = np.searchsorted(z["times"], t.times - clock["phone_clock_minus_true_s"] - 1e-3)
    err = np.linalg.norm(t.positions[:, :2] - z["pos_building_rssi"][j, :2], axis=1)
    # (how much better than the scans' own WiFi fixes is the smoother's business: tests/tracking/test_smoother.py)
    assert np.median(err) < 6.0
    # the radius means something: the scans it calls surer are placed better
    sure = sigma <= np.median(sigma)
    assert np.mean(err[sure]) <= np.mean(err[~sure]) + 0.5


def test_walks_that_cannot_be_placed_are_refused_and_nothing_is_stored(lab, tmp_path, capsys):
    from dungeon.recordings.getsensordata import parse_log

    log = lab["day"].log.read_text().splitlines()
    no_imu = tmp_path / "no_imu.txt"
    no_imu.write_text("\n".join(x for x in log if not x.startswith(("ACCE", "GYRO", "MAGN", "AHRS"))) + "\n")
    other_floor = tmp_path / "floor3.txt"
    other_floor.write_text("\n".join(x if not x.startswith("POSI") else ";".join(x.split(";")[:5] + ["3", "0"])
                                     for x in log) + "\n")
    still = tmp_path / "still.txt"  # standing still: the phone flat, no steps
    still.write_text("\n".join(x if not x.startswith("ACCE") else ";".join(x.split(";")[:3] + ["0.0", "0.0", "9.81", "3"])
                               for x in log) + "\n")
    parse_log(still)  # a valid log
    with SiteStore.open(lab["data"], SITE, readonly=True) as st:
        before = (len(st.surveys()), len(st.versions()))
        floors = sorted(set(st.load_table().floors.tolist()))
    assert floors == [-1]  # the site does not number floors: a marked floor is not refused by number
    cases = [(no_imu, "no ACCE, GYRO, MAGN or AHRS line"), (still, "motion")]
    for path, words in cases:
        code = _ingest(lab, "--walk", str(path))
        err = capsys.readouterr().err
        assert code != 0 and words in err and str(path.name) in err, err
    # a numbered site refuses a floor it does not have
    numbered = tmp_path / "numbered"
    with SiteStore.open(lab["data"], SITE, readonly=True) as st:
        t = st.load_table()
    t.floors[:] = 0
    with SiteStore.open(numbered, SITE, create=True) as st:
        st.publish(st.add_fingerprints(st.add_survey("d0", "simulated"), t), "d0")
    code = main(["ingest", "--site", SITE, "--data-dir", str(numbered), "--walk", str(other_floor)])
    err = capsys.readouterr().err
    assert code != 0 and "floor 3" in err and "floors [0]" in err
    with SiteStore.open(numbered, SITE, readonly=True) as st:
        assert len(st.surveys()) == 1
    with SiteStore.open(lab["data"], SITE, readonly=True) as st:
        assert (len(st.surveys()), len(st.versions())) == before
    # a walk outside every wall: the site's floor plan lies 200 m away from its fingerprints
    away = tmp_path / "away"
    away.mkdir()
    (away / f"{SITE}.sqlite").write_bytes((lab["data"] / f"{SITE}.sqlite").read_bytes())
    with SiteStore.open(away, SITE) as st:
        png, ctype, meta = st.get_asset("floorplan.png")
        w2p = np.asarray(meta["world_to_pixel"], float)
        w2p[0, 2] += 200.0 * PX
        st.put_asset("floorplan.png", png, ctype, {"world_to_pixel": w2p.tolist()})
        n = len(st.surveys())
    code = main(["ingest", "--site", SITE, "--data-dir", str(away), "--walk", str(lab["day"].log), "--allow-duplicate"])
    err = capsys.readouterr().err
    assert code != 0 and "walls" in err, err
    with SiteStore.open(away, SITE, readonly=True) as st:
        assert len(st.surveys()) == n


def test_phone_refresh_merge(lab, placed, capsys):
    sid = placed["walks"][0]["survey_id"]
    rm, b = lab["radio"], lab["building"]
    with SiteStore.open(lab["data"], SITE, readonly=True) as st:
        site = st.load_table()
        new = st.load_table(survey_id=sid)
    from dungeon.errors import ConflictError
    from dungeon.fingerprints.merge import merge_survey

    with SiteStore.open(lab["data"], SITE) as st, pytest.raises(ConflictError, match="phone-only walk"):
        merge_survey(st, sid)  # the surveyed rule never takes estimated positions for surveyed ones
    assert main(["merge", "--site", SITE, "--data-dir", str(lab["data"]), "--survey", str(sid), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    meta = out["meta"]
    assert meta["kind"] == "phone_refresh" and meta["added"] > 0
    with SiteStore.open(lab["data"], SITE, readonly=True) as st:
        members = st.members()
        retired = st.retired_aps()
        served = st.load_table()
    # the estimated fingerprints joined; old ones only where the walk went (within the policy's 3 m)
    assert np.isin(new.ids, members).sum() == meta["added"]
    gone = site.subset(~np.isin(site.ids, members))
    assert len(gone) == meta["superseded"] > 0
    d = np.min(np.linalg.norm(gone.positions[:, None, :2] - new.positions[None, :, :2], axis=2), axis=1)
    assert d.max() <= 3.0 + 1e-6
    # dead APs: every AP retired is truly off on day 9 (none wrongly), and they are no longer served
    d9 = rm.on_day(9, b, seed=3)
    off9 = {bssid for bssid, on in zip(d9.bssids, d9.active) if not on}
    assert retired and set(retired) <= off9
    kept_old = served.subset(served.survey_ids != sid)
    heard = set(np.asarray(kept_old.bssids)[kept_old.heard_columns()].tolist())
    assert not heard & set(retired)
    # new APs (installed by day 9) that the walk heard are adopted
    installed = set(d9.bssids[len(rm.bssids):])
    assert set(meta["phone_refresh"]["adopted_aps"]) & installed
    assert meta["phone_refresh"]["areas"] and meta["phone_refresh"]["sigma_median_m"] > 0
    # health and the site report say which areas the phone walk refreshed and how sure it was
    rep_dir = lab["root"] / "health"
    assert main(["health", "--site", SITE, "--data-dir", str(lab["data"]), "--report", str(rep_dir)]) == 0
    text = (rep_dir / "report.md").read_text()
    assert "## Areas refreshed by phone walks" in text and f"| {out['version']} | {sid} |" in text
    assert "refreshed by phone walk" in capsys.readouterr().out
    site_dir = lab["root"] / "site-report"
    assert main(["report", "--site", SITE, "--data-dir", str(lab["data"]), "--out", str(site_dir)]) == 0
    page = next(site_dir.rglob("index.html")).read_text()
    assert "Areas refreshed by phone walks" in page and "phone-only walk: estimated positions" in page


def test_refresh_that_raises_the_error_is_refused(lab, tmp_path):
    """A phone survey placed wrongly (and sure of it), on a site re-surveyed by LiDAR the day before: the
    held-back guard (the fresh surveyed fingerprints) refuses it, nothing is published."""
    from dungeon.errors import ConflictError
    from dungeon.fingerprints.build import table_from_scans
    from dungeon.freshness.phone_refresh import merge_phone_survey

    data = tmp_path / "copy"
    data.mkdir()
    (data / f"{SITE}.sqlite").write_bytes((lab["data"] / f"{SITE}.sqlite").read_bytes())
    rm, b = lab["radio"], lab["building"]
    d9 = rm.on_day(9, b, seed=3)
    z = np.load(lab["day"].truth / "scans.npz")  # the day-9 walk's scans, as the simulator heard them
    walk = [{str(z["bssids"][k]): float(r[k]) for k in np.flatnonzero(np.isfinite(r))} for r in z["rssi"]]
    t = table_from_scans(walk, z["pos_building_rssi"] + [15.0, 10.0, 0.0], times=np.asarray(z["times"], float))
    with SiteStore.open(data, SITE) as st:
        day0 = st.load_table(version=1)
        # yesterday's LiDAR re-survey of the corridors (day-9 radio, surveyed positions)
        rows = d9.scan(d9.mean_rssi(day0.positions, b), np.random.default_rng(9))
        scans = [{d9.bssids[k]: float(r[k]) for k in np.flatnonzero(np.isfinite(r))} for r in rows]
        keep = [i for i, x in enumerate(scans) if x]
        fresh = table_from_scans([scans[i] for i in keep], day0.positions[keep],
                                 times=np.full(len(keep), float(t.times[0]) - 0.5 * 86400.0))
        sf = st.add_survey("yesterday", "simulated", start_utc=float(fresh.times[0]))
        v1 = st.publish(np.concatenate([day0.ids, st.add_fingerprints(sf, fresh)]), "day 0 + yesterday")
        # the walk placed 18 m off where it was, and sure of it
        sid = st.add_survey("misplaced", "getsensordata", kind="phone", frame="site", start_utc=float(t.times[0]))
        st.add_fingerprints(sid, t, sigma_m=np.full(len(t), 1.0))
        n = len(st.versions())
        with pytest.raises(ConflictError, match="would raise the error"):
            merge_phone_survey(st, sid)
        assert len(st.versions()) == n and st.current_version() == v1
        # the same walk where it was is taken (the guard tells the two apart)
        t.positions = z["pos_building_rssi"].copy()
        ok = st.add_survey("where it was", "getsensordata", kind="phone", frame="site", start_utc=float(t.times[0]),
                           allow_duplicate=True)
        st.add_fingerprints(ok, t, sigma_m=np.full(len(t), 1.0))
        assert merge_phone_survey(st, ok) == n + 1


def test_store_migrates_a_schema_1_site(tmp_path):
    import sqlite3

    from dungeon.fingerprints.schema import MIGRATIONS

    p = tmp_path / "old.sqlite"
    con = sqlite3.connect(p)
    con.executescript(MIGRATIONS[0] + "; PRAGMA user_version = 1;")
    con.execute("INSERT INTO surveys(name, format, created_at) VALUES ('s', 'multiscan', 0)")
    con.commit()
    con.close()
    with SiteStore.open(tmp_path, "old") as st:
        (s,) = st.surveys()
        assert s["kind"] == "survey" and st.retired_aps() == {}
        with pytest.raises(Exception, match="kind"):
            st.add_survey("x", "y", kind="lidar")
