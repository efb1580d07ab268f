"""The whole-walk smoother and ``place_walk`` on real MS walks; its refusals; the estimated join.

Protocol of the accuracy test (fixed): MS site1/F2, the replay's split (every 5th walk by start time
a test walk, the others the database and the motion calibration), the test walks among the first 40
by start time (8 walks); GeoJSON walls. Tolerances: the smoothed mean 2-D error at most 0.9x the
per-scan error, its 68 % radius covering between 40 % and 95 % of the scans.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dungeon.errors import InputError, WalkRefused
from dungeon.fingerprints.estimated import EstimatedPolicy, estimated_keep, join_estimated
from dungeon.localize.base import Estimate
from dungeon.recordings.ms_trace import MsTraceSet
from dungeon.tracking.kernels import _two_filter_weights, two_filter_weights
from dungeon.tracking.place import PlaceConfig, PlacedWalk, place_walk, place_walks, scans_table
from dungeon.tracking.replay import WalkInput, default_localizer, ms_walk_input, replay_ms_floor
from dungeon.tracking.walls import WallMap, load_ms_floor


def _reference(fxy, fw, bxy, bw, h, ho, hs, fx, fy, fsig, q, R):
    """The two-filter weights in NumPy (the kernel's definition)."""
    d2 = ((fxy[0][:, None] - bxy[0][None]) ** 2 + (fxy[1][:, None] - bxy[1][None]) ** 2)
    k = np.exp(-0.5 * d2 / h**2 - (1 - np.cos(fxy[2][:, None] - bxy[2][None])) / ho**2
               - 0.5 * (fxy[3][:, None] - bxy[3][None]) ** 2 / hs**2)

    def lik(xy):
        e2 = (xy[0] - fx) ** 2 + (xy[1] - fy) ** 2
        return (1 - q) / (2 * math.pi * fsig**2) * np.exp(-0.5 * e2 / fsig**2) + q / (math.pi * R**2)

    wf = fw * (k @ bw) / lik(fxy)
    wb = bw * (fw @ k) / lik(bxy)
    return 0.5 * wf / wf.sum(), 0.5 * wb / wb.sum()


def test_two_filter_kernel_matches_numpy():
    rng = np.random.default_rng(3)
    fxy = np.vstack([rng.normal(0, 2, (2, 60)), rng.normal(0, 0.2, 60), rng.normal(1, 0.1, 60)])
    bxy = np.vstack([rng.normal(1, 2, (2, 40)), rng.normal(0, 0.2, 40), rng.normal(1, 0.1, 40)])
    fw, bw = rng.random(60), rng.random(40)
    fw, bw = fw / fw.sum(), bw / bw.sum()
    args = (1.0, 0.05, 0.03, 0.5, -0.2, 3.0, 0.1, 30.0)
    for fn in (two_filter_weights, _two_filter_weights):
        wf, wb = fn(fxy, fw, bxy, bw, *args)
        ef, eb = _reference(fxy, fw, bxy, bw, *args)
        np.testing.assert_allclose(wf, ef, rtol=1e-9)
        np.testing.assert_allclose(wb, eb, rtol=1e-9)
    # clouds too far apart for any product: each side keeps its own weights
    wf, wb = two_filter_weights(fxy, fw, bxy + np.array([[1e4], [0], [0], [0]]), bw, *args)
    np.testing.assert_allclose(wf, 0.5 * fw)
    np.testing.assert_allclose(wb, 0.5 * bw)


@pytest.mark.slow
def test_smoothed_replay_beats_per_scan_on_real_walks(ms_floor):
    s = replay_ms_floor(ms_floor, walk_filter=lambda i, tr: i < 40).summary()
    assert s["walks"] == 8 and s["smoothed"]["n"] == s["scans"]
    assert s["smoothed"]["mean_2d"] <= 0.9 * s["per_scan"]["mean_2d"]
    assert 0.4 <= s["smoothed_coverage"] <= 0.95


@pytest.fixture(scope="module")
def placed_setup(ms_floor, ms_walks):
    """A localizer on eight F2 walks, the ninth walk as a phone walk (truth hidden), the floor's walls."""
    loc = default_localizer().fit(MsTraceSet(ms_floor, ms_walks[:8]).to_fingerprints(fresh_within_s=2.0))
    walk = ms_walk_input(ms_floor, ms_walks[8], 2.0, True)
    hidden = WalkInput(walk.name, walk.times, np.full_like(walk.truth, np.nan), walk.scans, walk.motions)
    return loc, walk, hidden, load_ms_floor(ms_floor)


def test_place_walk_places_a_real_walk(placed_setup):
    loc, walk, hidden, walls = placed_setup
    placed = place_walk(hidden, loc, walls)
    ok = placed.placed
    assert ok.all() and placed.fixes >= 3 and placed.steps >= 10
    assert np.all(np.isfinite(placed.uncertainty_m[ok])) and np.all(placed.uncertainty_m[ok] > 0)
    assert not walls.is_blocked(placed.positions[ok, :2]).mean() > 0.5
    err = np.linalg.norm(placed.positions[:, :2] - walk.truth[:, :2], axis=1)
    per_scan = np.array([loc.predict_one(s).position[:2] for s in walk.scans])
    assert err.mean() <= np.linalg.norm(per_scan - walk.truth[:, :2], axis=1).mean()
    table = placed.table()
    assert len(table) == int(ok.sum()) and table.meta["estimated"]
    np.testing.assert_allclose(table.positions, placed.positions[ok])


def test_place_walk_refusals(placed_setup):
    loc, _, hidden, walls = placed_setup
    no_imu = WalkInput(hidden.name, hidden.times, hidden.truth, hidden.scans, [None] * len(hidden.times))
    with pytest.raises(WalkRefused) as e:
        place_walk(no_imu, loc, walls)
    assert e.value.reason == "no_motion" and "motion" in str(e.value)
    unknown = [Estimate.unknown("no access point") for _ in hidden.scans]
    with pytest.raises(WalkRefused) as e:
        place_walk(hidden, loc, walls, estimates=unknown)
    assert e.value.reason == "no_fixes" and f"0 of {len(hidden.times)}" in str(e.value)
    with pytest.raises(WalkRefused) as e:
        place_walk(hidden, loc, {3: walls}, floor=5)
    assert e.value.reason == "unknown_floor" and "[3]" in str(e.value)
    free = np.ones((20, 20), bool)
    free[10, 10] = False  # a map of one free cell, 1 km away from the walk
    nowhere = WallMap(free, np.array([[1.0, 0.0, -1000.0], [0.0, 1.0, -1000.0]]))
    with pytest.raises(WalkRefused) as e:
        place_walk(hidden, loc, nowhere)
    assert e.value.reason == "outside_walls"
    empty = WalkInput("empty", np.zeros(0), np.zeros((0, 3)), [], [])
    with pytest.raises(WalkRefused) as e:
        place_walk(empty, loc, walls)
    assert e.value.reason == "no_scans" and isinstance(e.value, InputError)
    with pytest.raises(WalkRefused) as e:
        place_walk(hidden, loc, walls, PlaceConfig(min_steps=100000))
    assert e.value.reason == "no_motion" and "steps" in str(e.value)


def test_place_walks_grows_the_map_with_settled_walks_only(placed_setup, ms_floor, ms_walks):
    """Round 1 places both walks against the map; a settled walk's sure scans join the map the
    unsettled one is placed again against, never its own (a refusing walk stays refused)."""
    loc, _, hidden, walls = placed_setup
    map_table = MsTraceSet(ms_floor, ms_walks[:8]).to_fingerprints(fresh_within_s=2.0)
    no_imu = WalkInput("no imu", hidden.times, hidden.truth, hidden.scans, [None] * len(hidden.times))
    fitted = []

    def fit(table):
        fitted.append(len(table))
        return default_localizer().fit(table)

    cfg = PlaceConfig(rounds=3, settled_share=0.5, join=EstimatedPolicy(max_uncertainty_m=100.0))
    one = place_walk(hidden, loc, walls, cfg)
    out = place_walks([hidden, no_imu], map_table, fit, walls, cfg, localizer=loc)
    assert isinstance(out[0], PlacedWalk) and isinstance(out[1], WalkRefused) and out[1].reason == "no_motion"
    np.testing.assert_allclose(out[0].positions, one.positions)  # settled in round 1: not placed again
    joined = int(estimated_keep(one.uncertainty_m, cfg.join).sum())
    assert joined == len(hidden.times) and fitted == [len(map_table) + joined]  # round 2: map + the settled
    # walk; nothing new settles in round 2, so no round 3
    single = place_walks([hidden], map_table, fit, walls, cfg, localizer=loc)
    assert len(fitted) == 1 and isinstance(single[0], PlacedWalk)  # all settled in round 1: no refit


def test_join_estimated_keeps_the_sure_placements():
    base = scans_table([{"a": -50.0}, {"b": -60.0}], np.zeros((2, 3)), np.zeros(2))
    est = scans_table([{"a": -55.0}, {"c": -70.0}, {"d": -40.0}], np.ones((3, 3)), np.ones(3))
    joined = join_estimated(base, est, np.array([1.0, 10.0, np.nan]), EstimatedPolicy(max_uncertainty_m=4.0))
    assert len(joined) == 3 and joined.scan(2) == {"a": -55.0} and joined.scan(0) == {"a": -50.0}
    np.testing.assert_allclose(joined.positions[2], [1, 1, 1])
    assert join_estimated(base, est, np.full(3, 50.0)) is base
    with pytest.raises(InputError):
        join_estimated(base, est, np.ones(2))


def test_phone_refresh_cli(ms_floor, tmp_path, capsys):
    """The protocol on the first 25 F2 walks by file name: 12 map, 8 phone, 5 test walks."""
    import json

    from dungeon.cli import main

    d = tmp_path / "F2"
    (d / "path_data_files").mkdir(parents=True)
    for f in ("floor_info.json", "geojson_map.json", "floor_image.png"):
        (d / f).symlink_to(ms_floor / f)
    for p in sorted((ms_floor / "path_data_files").glob("*.txt.gz"))[:25]:
        (d / "path_data_files" / p.name).symlink_to(p)
    code = main(["evaluate", "--walks", str(d), "--format", "ms-trace", "--phone-refresh", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["walks"] == {"map": 12, "phone": 8, "test": 5}
    for key in ("base", "with_true", "with_estimated"):
        assert out[key]["n"] > 40 and math.isfinite(out[key]["mean_2d"])
    assert out["with_true"]["mean_2d"] < out["base"]["mean_2d"]  # the phone walks' true scans help
    p = out["placement"]
    assert p["scans"] + 0 > 30 and 0 <= p["coverage"] <= 1 and p["joined"] <= p["scans"]
    assert sum(out["refused"].values()) <= 3
    gain = (out["base"]["mean_2d"] - out["with_estimated"]["mean_2d"]) / (
        out["base"]["mean_2d"] - out["with_true"]["mean_2d"])
    assert out["gain_recovered"] == pytest.approx(gain)
    code = main(["evaluate", "--train", str(d), "--test", str(d), "--phone-refresh"])
    err = capsys.readouterr().err
    assert code == 2 and "--walks" in err and "Traceback" not in err
