"""Clock sync of a short later walk on the simulator: no revisits must not give a made-up offset.

A 2-minute walk through a large floor never comes back to a place, so the WiFi scans that sound
alike are metres apart whatever the offset; the estimate used to slide to several seconds (the
demo's day 2: -3.4 s, its fingerprints 5.4 m from the truth although aligned to 0.2 m).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dungeon.recordings.base import get_reader
from dungeon.survey.ingest import prepare_survey
from dungeon.types import ARKIT_TO_SITE

TZ = "America/New_York"
#: a floor large enough that a 2-minute walk does not come back (the demo's Equad-like floor)
FLOOR = {"width": 100.0, "depth": 80.0, "corridors_x": 3, "corridors_y": 4}


@pytest.fixture(scope="module", params=[3, 11])
def walk(request, tmp_path_factory) -> Path:
    from dungeon.simulate.scenario import simulate_scenario

    out = tmp_path_factory.mktemp(f"short_walk_{request.param}")
    simulate_scenario(out, seed=request.param, days=(2,), minutes=2.0, building=FLOOR, walk={"fps": 2.0}, tz=TZ)
    return out / "day02"


def _truth(day: Path, times_cam: np.ndarray, offset_s: float) -> tuple[np.ndarray, float]:
    """True positions (building frame) where each fingerprint's readings were taken, and the true offset.

    The fingerprint times are on the camera clock through the estimated offset; undoing it and the
    reader's boot-time bias gives the true times of the readings (truth/clock.json).
    """
    clock = json.loads((day / "truth" / "clock.json").read_text())
    cap = get_reader("wifi-csv").read(next(day.glob("WiFiCapture_*.csv")), tz=TZ)
    boot_bias = cap.boot_offset_s - clock["phone_boot_epoch_s"]
    true_t = times_cam - offset_s - boot_bias - clock["phone_clock_minus_true_s"]
    poses = np.load(day / "truth" / "poses.npz")
    tt = poses["times_ns"] / 1e9
    pb = np.stack([np.interp(np.clip(true_t, tt[0], tt[-1]), tt, poses["pos_building"][:, k]) for k in range(3)], 1)
    true_offset = clock["ipad_clock_minus_true_s"] - clock["phone_clock_minus_true_s"] - boot_bias
    return pb, true_offset


def test_short_walk_gets_no_made_up_clock_offset(walk: Path):
    rec = next(p for p in walk.iterdir() if p.is_dir() and p.name != "truth")
    survey = prepare_survey(next(walk.glob("WiFiCapture_*.csv")), rec, tz=TZ, check_depth=False).survey
    truth, true_offset = _truth(walk, survey.table.times, survey.clock.offset_s)
    # the simulator's clocks differ by N(0, 1 s); a fake estimate was 2.5-4.5 s off on such walks
    assert abs(survey.clock.offset_s - true_offset) < 1.5, survey.clock
    if survey.clock.method == "assumed":
        assert "revisit" in survey.clock.note or "identifiable" in survey.clock.note
    # the fingerprints (own frame, z up) through the true ARKit -> building transform, vs the truth
    t = np.asarray(json.loads((walk / "truth" / "transform.json").read_text())["arkit_to_building"])
    own_arkit = survey.table.positions @ ARKIT_TO_SITE  # inverse of arkit_to_site
    pos_b = own_arkit @ t[:3, :3].T + t[:3, 3]
    err = np.linalg.norm(pos_b - truth, axis=1)
    # validated (seeds 3, 7, 11, 21 x days 1, 2, 10): medians 0.2-1.9 m after, 2.4-5.5 m before
    assert np.median(err) < 2.0, np.median(err)


def test_scans_record_where_their_rssi_was_generated(walk: Path):
    """truth/scans.npz: ``pos_building_rssi`` lies on the walk 0.7-1.65 s before the scan's end
    (the 5 GHz and 2.4 GHz sweeps), ``pos_building`` at the end; the demo's truth takes the former."""
    z = np.load(walk / "truth" / "scans.npz")
    poses = np.load(walk / "truth" / "poses.npz")
    tt = poses["times_ns"] / 1e9
    inside = (z["times"] - 1.7 > tt[0]) & (z["times"] < tt[-1])
    lags = np.linspace(0.6, 1.7, 23)
    on_walk = np.stack([np.stack([np.interp(z["times"][inside] - u, tt, poses["pos_building"][:, k]) for k in range(3)], 1)
                        for u in lags], 1)  # (S, lags, 3)
    gap = np.linalg.norm(on_walk - z["pos_building_rssi"][inside][:, None], axis=2)
    assert np.median(gap.min(axis=1)) < 0.05 and np.quantile(gap.min(axis=1), 0.9) < 0.5
    # ... and not at the scan's end: the walker moves ~1.2 m/s, so over a metre before it (median)
    assert np.median(np.linalg.norm(z["pos_building_rssi"] - z["pos_building"], axis=1)) > 0.8
