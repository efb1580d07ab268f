"""`dungeon replay` and `dungeon evaluate --walks` on a folder of GetSensorData logs (simulator-written)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from dungeon.cli import main


@pytest.fixture(scope="module")
def gsd_floor(tmp_path_factory):
    from dungeon.simulate.building import make_building
    from dungeon.simulate.radio import make_radio_map
    from dungeon.simulate.scenario import simulate_phone_walk
    from dungeon.simulate.walker import WalkParams

    root = tmp_path_factory.mktemp("gsd")
    b = make_building(width=40.0, depth=30.0, seed=2)
    rm = make_radio_map(b, seed=2)
    floor = root / "floor"
    floor.mkdir()
    for k in range(4):  # four walks on four mornings
        day = simulate_phone_walk(root / f"w{k}", 1 + k, b, rm, 2, 1.5, WalkParams(fps=3.0), 1.7e9 + 86400.0 * k)
        shutil.copy(day.log, floor / f"walk{k}_{day.log.name}")
    return floor


def test_replay_and_evaluate_a_folder_of_logs(gsd_floor, capsys):
    assert main(["replay", str(gsd_floor), "--format", "getsensordata", "--test-every", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["walks"] == 2 and out["scans"] > 40 and out["database_walks"] == 2 and out["walls"] == ""
    # the marks' local metres are one frame for every log (one origin): the WiFi fixes land near them
    assert np.isfinite(out["per_scan"]["mean_2d"]) and out["per_scan"]["mean_2d"] < 8.0
    assert np.isfinite(out["tracked"]["mean_2d"]) and out["tracked"]["mean_2d"] < 10.0
    assert main(["evaluate", "--walks", str(gsd_floor), "--format", "getsensordata", "--test-every", "2",
                 "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert ev["n"] > 40 and ev["mean_2d"] == pytest.approx(out["per_scan"]["mean_2d"], rel=0.25)


def test_a_folder_of_something_else_is_refused(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("hello\n")
    assert main(["replay", str(tmp_path), "--format", "getsensordata"]) != 0
    err = capsys.readouterr().err
    assert "GetSensorData" in err and "Traceback" not in err
