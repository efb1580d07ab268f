"""`dungeon demo` and `dungeon simulate` end to end on a tiny scenario."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dungeon.cli import main

#: the alignment tests' small building (30 m x 20 m)
SMALL = {"width": 30.0, "depth": 20.0, "corridors_x": 1, "corridors_y": 2}


def _truth(scenario: Path, day: int) -> tuple[list[str], np.ndarray, np.ndarray]:
    """A day's simulated scans: BSSIDs, RSSI (NaN = not heard), where each was generated (building frame)."""
    z = np.load(scenario / f"day{day:02d}" / "truth" / "scans.npz")
    return [str(b) for b in z["bssids"]], np.asarray(z["rssi"], float), np.asarray(z["pos_building"], float)


def _references(scenario: Path, day: int) -> dict[str, float]:
    """References that use none of the product's localizers, from the simulator's files alone: the
    paper's 1-NN written out here (Euclidean over dBm, -100 for unheard APs) of day N's scans against
    day 0's at their true positions, and the error of guessing day 0's centroid for every scan."""
    b0, r0, p0 = _truth(scenario, 0)
    b, r, p = _truth(scenario, day)
    col = {x: i for i, x in enumerate(sorted(set(b0) | set(b)))}

    def dense(bs: list[str], rr: np.ndarray) -> np.ndarray:
        out = np.full((len(rr), len(col)), -100.0)
        for j, x in enumerate(bs):
            out[:, col[x]] = np.where(np.isfinite(rr[:, j]), rr[:, j], -100.0)
        return out

    q, db = dense(b, r), dense(b0, r0)
    nearest = ((q[:, None, :] - db[None, :, :]) ** 2).sum(axis=2).argmin(axis=1)
    err = np.linalg.norm(p0[nearest] - p, axis=1)
    guess = np.linalg.norm(p - p0.mean(axis=0), axis=1)
    return {"1-NN mean": float(err.mean()), "1-NN median": float(np.median(err)), "guess median": float(np.median(guess))}


def _check_against_references(t1: dict, refs: dict[str, float], suffix: str = "") -> None:
    """The demo's Table 1 of a day against the independent references (tolerances: module notes)."""
    paper, default = t1["paper 1-NN" + suffix], t1["default" + suffix]
    # the demo's paper 1-NN (ingest, store, frames, pairing, scoring) against the 1-NN written out here on
    # the simulator's own positions: no better than it, worse by at most the pairing error of database
    # and queries (each ~1.4 m; seed 5: 5.80 vs 3.07 m on day 1, 10.47 vs 11.24 m on day 10)
    assert 0.8 * refs["1-NN mean"] - 1.0 <= paper["mean_3d"] <= 1.25 * refs["1-NN mean"] + 3.0, (paper, refs)
    # the self-tuned default is no worse than the paper's 1-NN through the same pipeline (3.84 vs 5.80 m)
    assert default["mean_3d"] <= paper["mean_3d"] + 0.5, (default, paper)


def test_demo_wifi_only_path(tmp_path: Path):
    from dungeon.workflows.demo import REF_TRUTH, DemoConfig, run_demo

    # the references' tolerances were measured on each day's changes drawn on their own (shared_history off)
    cfg = DemoConfig(seed=5, days=(0, 1, 10), minutes=1.0, test_minutes=0.75, fps=4.0, lidar=False,
                     shared_history=False)
    res = run_demo(tmp_path / "w", cfg, building={})
    status = {s.stage: s.status for s in res.stages}
    assert status["simulate"] == "ok" and status["ingest day 0"] == "ok" and res.ok
    assert status["map day 0 (LiDAR)"] == "skipped" and not any(k.startswith("align") for k in status)
    assert status["localize day 1"] == "ok" and status["localize day 10"] == "ok"
    assert res.reference[1] == REF_TRUTH and not res.alignment and res.mapping is None
    t1 = {day: {name: score.stats for name, score in cfgs.items()} for day, cfgs in res.table1.items()}
    for day in (1, 10):
        s = t1[day]["paper 1-NN"]
        assert s["n"] > 10
        assert s["min_3d"] <= s["p25_3d"] <= s["median_3d"] <= s["p75_3d"] <= s["max_3d"]
        assert np.isfinite(s["mean_3d"])
    refs = {day: _references(res.work / "scenario", day) for day in (1, 10)}
    # a WiFi map works on day 1: well below guessing the survey's centroid (seed 5: 3.26 and 2.52 m vs
    # 11.5 m); day 10's aged radio leaves the paper's 1-NN near the guess (8.1 vs 10.9 m)
    assert t1[1]["paper 1-NN"]["median_3d"] < 0.6 * refs[1]["guess median"], (t1[1], refs[1])
    assert t1[1]["default"]["median_3d"] < 0.4 * refs[1]["guess median"], (t1[1], refs[1])
    for day in (1, 10):  # means: with ~15 queries a median moves by metres with a dropped scan
        _check_against_references(t1[day], refs[day])
    assert res.report.is_dir() and any(res.report.iterdir())
    # the day-9 phone-only walk placed and merged; day 10 scored against the refreshed site as well
    assert status["phone refresh day 9"] == "ok" and status["localize day 10 (phone refresh)"] == "ok", res.stages
    pr = res.phone_refresh
    assert pr.day == 9 and pr.fingerprints > 0 and np.isfinite(pr.placement_error_mean_m)
    refreshed = t1[10]["default + phone refresh"]
    assert refreshed["n"] == t1[10]["default"]["n"] and np.isfinite(refreshed["mean_3d"])
    assert res.to_dict()["table1"][10]["default + phone refresh"] == refreshed
    for day in (1, 10):  # each later day's walk tracked with its phone IMU, as a typed record
        assert status[f"track day {day}"] == "ok", res.stages
        tr = res.tracking[day]
        assert tr.walks == 1 and tr.scans > 10 and 0.0 <= tr.tracked_by_particles <= 1.0
        assert np.isfinite(tr.per_scan["mean_2d"]) and np.isfinite(tr.tracked["mean_2d"])
        assert set(res.to_dict()["tracking"][day]) == {"walks", "scans", "per_scan", "tracked", "tracked_wifi_only",
                                                       "tracked_by_particles", "motion_status"}


@pytest.mark.slow
def test_demo_maps_and_aligns(tmp_path: Path):
    """LiDAR on: day 0 mapped and ingested with the corrected trajectory, day 1 aligned and scored."""
    from dungeon.fingerprints.store import SiteStore
    from dungeon.workflows.demo import REF_ALIGNED, SITE, DemoConfig, run_demo

    cfg = DemoConfig(seed=3, days=(0, 1), minutes=1.5, test_minutes=1.5, fps=4.0)
    res = run_demo(tmp_path / "w", cfg, building=SMALL)
    status = {s.stage: s.status for s in res.stages}
    assert all(v == "ok" for v in status.values()), res.stages
    assert res.ok
    m = res.mapping
    assert 0 <= m.ate_corrected_m < 1.0 and 0 <= m.ate_raw_m < 1.0 and m.fragments >= 5
    assert Path(m.map_dir, "cloud.ply").is_file() and Path(m.map_dir, "trajectory.jsonl").is_file()
    # the day-0 fingerprints sit where the simulator generated their RSSI, within the pairing error
    assert m.fingerprint_error_corrected_m < 2.5
    a = res.alignment[1]
    assert a.rotation_error_deg < 3.0 and a.translation_error_m < 1.0, a
    assert a.fingerprint_error_m < 3.0
    # the clock offset the ingest used, and how far off the simulator's clocks it was (N(0, 1 s) apart;
    # validated on 12 later 2-minute walks: |error| <= 2.3 s, up to 5.7 s before the revisit check)
    assert a.clock_method in ("estimated", "assumed") and abs(a.clock_error_s) < 3.0, a
    assert res.to_dict()["alignment"][1]["clock_error_s"] == pytest.approx(a.clock_error_s)
    t1 = {name: score.stats for name, score in res.table1[1].items()}
    assert res.reference[1] == REF_ALIGNED
    refs = _references(res.work / "scenario", 1)
    for name in ("paper 1-NN", "default", "paper 1-NN vs true pos.", "default vs true pos."):
        s = t1[name]
        assert s["n"] > 20 and s["min_3d"] <= s["median_3d"] <= s["max_3d"]
        # a WiFi map works: well below guessing the survey's centroid (MEASURED_SMALL)
        assert s["median_3d"] < 0.6 * refs["guess median"], (name, s, refs)
    for suffix in ("", " vs true pos."):  # scored against the aligned LiDAR positions, and the truth
        _check_against_references(t1, refs, suffix)
    with SiteStore.open(res.data_dir, SITE, readonly=True) as store:
        surveys = {s["id"]: s for s in store.surveys()}
        s0 = surveys[min(surveys)]
        assert s0["meta"]["positions"].startswith("drift-corrected") and s0["meta"]["map_dir"] == m.map_dir
        s1 = surveys[max(surveys)]
        assert s1["frame"] == "site" and s1["meta"]["alignment"]["fitness"] == pytest.approx(a.fitness)
        assert len(store.members()) == s0["fingerprints"]  # day 1 aligned but not merged: Table 1 is vs day 0
        png, _, meta = store.get_asset("floorplan.png")
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and meta
    rep = res.report
    for f in ("table.md", "table.json", "cdf.png", "floorplan.png"):
        assert (rep / f).is_file(), f
    tj = json.loads((rep / "table.json").read_text())
    assert {r["config"] for r in tj["rows"]} >= {"day 1 paper 1-NN", "day 1 default vs true pos."}
    assert tj["alignment"]["1"]["rotation_error_deg"] == pytest.approx(a.rotation_error_deg)


def test_demo_falls_back_when_mapping_fails(tmp_path: Path):
    """A map the recording cannot give: the map stage fails with its reason, day 0 keeps the raw poses."""
    from dungeon.fingerprints.store import SiteStore
    from dungeon.mapping.pipeline import MapConfig
    from dungeon.workflows.demo import SITE, DemoConfig, run_demo

    bad = MapConfig().replace(**{"fragment.max_depth_m": 0.01})  # every depth pixel is beyond 1 cm
    res = run_demo(tmp_path / "w", DemoConfig(seed=4, days=(0,), minutes=0.75, fps=3.0), building=SMALL,
                   map_config=bad)
    st = {s.stage: s for s in res.stages}
    assert st["map day 0 (LiDAR)"].status == "failed" and "valid pixels" in st["map day 0 (LiDAR)"].detail
    assert st["ingest day 0"].status == "ok" and res.ok and res.mapping is None
    with SiteStore.open(res.data_dir, SITE, readonly=True) as store:
        assert store.surveys()[0]["meta"]["positions"].startswith("raw ARKit")


def test_truth_in_site_matches_the_ingested_frame(tmp_path: Path):
    """Day-0 scans' true site positions sit next to the ingested fingerprints (raw ARKit poses)."""
    from dungeon.fingerprints.store import SiteStore
    from dungeon.workflows.demo import SITE, DemoState, stage_ingest, stage_simulate
    from dungeon.workflows.demo_truth import truth_in_site

    st = DemoState(work=tmp_path, data_dir=tmp_path / "d", seed=2, days=[0])
    stage_simulate(st, 0.75, 0.5, 5.0)
    stage_ingest(st)
    with SiteStore.open(st.data_dir, SITE, readonly=True) as store:
        table = store.load_table()
    clock = json.loads((st.scenario.day(0).truth / "clock.json").read_text())
    # fingerprint times are on the camera (iPad) clock; truth_in_site takes phone-clock times
    truth = truth_in_site(st.scenario, 0, table.times + clock["phone_minus_ipad_s"])
    err = np.linalg.norm(table.positions - truth, axis=1)
    assert np.median(err) < 0.7


def test_simulate_cli_json(tmp_path: Path, capsys):
    rc = main(["simulate", "--out", str(tmp_path / "o"), "--seed", "3", "--days", "0", "--minutes", "0.2",
               "--fps", "5", "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["days"][0]["day"] == 0 and (tmp_path / "o" / "day00" / "truth" / "transform.json").is_file()


def test_simulate_cli_bad_days_is_one_line(tmp_path: Path, capsys):
    rc = main(["simulate", "--out", str(tmp_path / "o"), "--days", "zero"])
    assert rc != 0
    err = capsys.readouterr().err
    assert "--days" in err and "Traceback" not in err


def test_demo_cli_json_no_lidar(tmp_path: Path, capsys):
    rc = main(["demo", "--out", str(tmp_path / "w"), "--seed", "2", "--days", "0,1", "--minutes", "0.5",
               "--test-minutes", "0.5", "--fps", "2", "--no-lidar", "--json"])
    o = capsys.readouterr()
    assert rc == 0, o.err
    d = json.loads(o.out)
    assert d["ok"] and d["table1"]["1"]["paper 1-NN"]["n"] > 5
    assert {s["stage"]: s["status"] for s in d["stages"]}["map day 0 (LiDAR)"] == "skipped"


def test_demo_cli_bad_cloud_is_one_line(tmp_path: Path, capsys):
    rc = main(["demo", "--out", str(tmp_path / "w"), "--cloud", "fancy"])
    err = capsys.readouterr().err
    assert rc == 2 and "--cloud" in err and "'quick', 'map'" in err and "Traceback" not in err
    assert not (tmp_path / "w").exists()  # refused before any work


def test_demo_cli_bad_value_names_its_option(tmp_path: Path, capsys):
    rc = main(["demo", "--out", str(tmp_path / "w"), "--minutes", "0"])
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 2 and "--minutes" in err and "expected > 0" in err
    assert not (tmp_path / "w").exists()


def test_demo_cloud_choices_are_the_cloud_builders():
    from dungeon.config import field_of
    from dungeon.mapping.siteclouds import BUILDERS
    from dungeon.workflows.demo import DemoConfig

    assert set(field_of(DemoConfig, "cloud").metadata["choices"]) == set(BUILDERS)

