"""`dungeon map` on a simulated survey: outputs, format, and drift actually reduced (truth known)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.helpers.mapping_sim import ate, make_day, recording_dir, truth_positions
from dungeon.cli import main


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    import contextlib
    import io

    day = make_day()
    out = tmp_path_factory.mktemp("map")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["map", str(recording_dir(day)), "--out", str(out), "--workers", "1", "--json",
                     "--truth", str(day / "truth")])
    assert code == 0
    (out.parent / f"{out.name}_summary.json").write_text(printed.getvalue())
    return day, out


@pytest.mark.slow
def test_map_writes_the_original_layout(mapped):
    day, out = mapped
    for name in ("trajectory.jsonl", "cloud.ply", "floorplan.png", "floorplan.json", "map_run.json", "poses.npz"):
        assert (out / name).is_file(), name
    rows = [json.loads(line) for line in (out / "trajectory.jsonl").read_text().splitlines()]
    assert set(rows[0]) == {"timestamp", "location"}
    assert isinstance(rows[0]["timestamp"], int) and rows[0]["timestamp"] > 1_600_000_000 * 10**9
    t_true, _ = truth_positions(day)
    assert len(rows) == len(t_true)  # every camera frame, not only the fragment frames
    run = json.loads((out / "map_run.json").read_text())
    assert run["inputs"] and all(len(h) == 64 for h in run["inputs"].values())
    assert run["config"]["fragment"]["window_s"] == 20.0 and run["config"]["fragment"]["step_s"] == 10.0
    # every loop's verdict and every detected break are recorded
    assert run["loops"] and all({"kept", "verdict", "why"} <= set(lp) for lp in run["loops"])
    assert all(lp["why"] for lp in run["loops"] if not lp["kept"])
    assert isinstance(run["breaks"], list) and "scale" in run
    plan = json.loads((out / "floorplan.json").read_text())
    assert plan["px_per_m"] == 10.0 and plan["frame"] == "site"
    assert not (out / "work").exists()


@pytest.mark.slow
def test_map_truth_option_pairs_frames_by_device_clock(mapped):
    """--truth scores the map against the simulated truth row for row; truth/trajectory.jsonl's
    timestamps are the iPad clock the map writes, so pairing by time gives the same error."""
    day, out = mapped
    summary = json.loads((out.parent / f"{out.name}_summary.json").read_text())
    t_true, truth = truth_positions(day)
    z = np.load(out / "poses.npz")
    e = summary["truth"]
    assert e["paired_by"] == "device clock" and e["frames"] == len(truth)
    assert e["raw_ate_m"] == pytest.approx(ate(z["reported"][:, :3, 3], truth))
    assert e["corrected_ate_m"] == pytest.approx(ate(z["camera_to_world"][:, :3, 3], truth))
    assert e["ratio"] < 0.75
    # the truth file's timestamps are the recording's own clock (the map's, to its anchoring), not true UTC
    rows = [json.loads(line) for line in (day / "truth" / "trajectory.jsonl").read_text().splitlines()]
    utc = np.array([r["utc_timestamp"] for r in rows], np.int64)
    ipad_off = json.loads((day / "truth" / "clock.json").read_text())["ipad_clock_minus_true_s"]
    np.testing.assert_allclose((t_true - utc) / 1e9, ipad_off, atol=1e-6)
    assert np.median(np.abs(z["times_ns"] - t_true)) / 1e9 < 0.1
    # scored as the issue scores a map: its trajectory.jsonl interpolated at the truth's timestamps
    mine = [json.loads(line) for line in (out / "trajectory.jsonl").read_text().splitlines()]
    mt = np.array([r["timestamp"] for r in mine], float)
    mp = np.array([r["location"] for r in mine], float)
    at = np.stack([np.interp(t_true.astype(float), mt, mp[:, k]) for k in range(3)], axis=1)
    assert ate(at, truth) == pytest.approx(e["corrected_ate_m"], rel=0.25, abs=0.02)


@pytest.mark.slow
def test_map_reduces_trajectory_error(mapped):
    from dungeon.mapping.pipeline import corrected_trajectory
    from dungeon.recordings.base import get_reader

    day, out = mapped
    _, truth = truth_positions(day)
    raw = get_reader("multiscan").read(recording_dir(day)).trajectory.positions
    corrected = corrected_trajectory(out)
    assert corrected.frame == "arkit" and corrected.rotations is not None
    before, after = ate(raw, truth), ate(corrected.positions, truth)
    print(f"ATE raw {before:.3f} m -> corrected {after:.3f} m")
    assert after < 0.75 * before
    # no jumps: the corrected walk moves as smoothly as the reported one
    step_c = np.linalg.norm(np.diff(corrected.positions, axis=0), axis=1)
    step_r = np.linalg.norm(np.diff(raw, axis=0), axis=1)
    assert step_c.max() < step_r.max() + 0.1


def test_map_missing_folder_is_one_clear_error(tmp_path, capsys):
    code = main(["map", str(tmp_path / "nope"), "--out", str(tmp_path / "m")])
    assert code == 3
    err = capsys.readouterr().err
    assert "does not exist" in err and "Traceback" not in err


def test_map_rejects_bad_window(tmp_path, capsys):
    code = main(["map", str(tmp_path), "--out", str(tmp_path / "m"), "--window", "5", "--step", "10"])
    assert code == 2
    assert "window" in capsys.readouterr().err


MILD = (("fps", 4.0),)  # the simulator's default (mild) ARKit drift


@pytest.mark.slow
def test_mild_drift_is_not_made_worse(tmp_path):
    from dungeon.mapping.pipeline import MapConfig, map_recording

    day = make_day(3.0, MILD, 3)
    res = map_recording(recording_dir(day), tmp_path / "map", MapConfig().replace(workers=1))
    _, truth = truth_positions(day)
    before, after = ate(res.raw.positions, truth), ate(res.trajectory.positions, truth)
    print(f"mild drift: ATE raw {before:.3f} m -> corrected {after:.3f} m ({res.stats.loops_kept} loops kept)")
    # an aliased loop closure must not bend a good trajectory: never clearly worse than raw
    assert after <= before + 0.02
    assert len(res.verdicts) == len(res.loops)
    assert all(v.reason for v in res.verdicts if not v.kept)
