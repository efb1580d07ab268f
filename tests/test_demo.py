"""`dungeon demo` and `dungeon simulate` end to end on a tiny scenario."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dungeon.cli import main


def test_demo_runs_every_available_stage(tmp_path: Path):
    from dungeon.simulate.demo import run_demo

    res = run_demo(tmp_path / "w", seed=5, days=(0, 1, 10), minutes=1.0, test_minutes=0.75, fps=4.0, building={})
    status = {s["stage"]: s["status"] for s in res["stages"]}
    assert status["simulate"] == "ok" and status["ingest day 0"] == "ok"
    assert status["localize day 1"] == "ok" and status["localize day 10"] == "ok"
    t1 = res["table1"]
    for day in (1, 10):
        s = t1[day]["paper 1-NN"]
        assert s["n"] > 10
        assert s["min_3d"] <= s["p25_3d"] <= s["median_3d"] <= s["p75_3d"] <= s["max_3d"]
        assert np.isfinite(s["mean_3d"])
    # a WiFi fingerprint map works at all: far better than the floor's size on day 1
    assert t1[1]["paper 1-NN"]["median_3d"] < 10.0
    assert Path(res["report"]).is_dir() and any(Path(res["report"]).iterdir())


def test_truth_in_site_matches_the_ingested_frame(tmp_path: Path):
    """Day-0 scans' true site positions sit next to the ingested fingerprints (raw ARKit poses)."""
    from dungeon.fingerprints.store import SiteStore
    from dungeon.simulate.demo import SITE, DemoState, stage_ingest, stage_simulate, truth_in_site

    st = DemoState(work=tmp_path, data_dir=tmp_path / "d", seed=2, days=[0])
    stage_simulate(st, 0.75, 0.5, 5.0)
    stage_ingest(st)
    with SiteStore.open(st.data_dir, SITE, readonly=True) as store:
        table = store.load_table()
    clock = json.loads((st.scenario.day(0).truth / "clock.json").read_text())
    # fingerprint times are on the camera (iPad) clock; truth_in_site takes phone-clock times
    truth = truth_in_site(st, 0, table.times + clock["phone_minus_ipad_s"])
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
