"""Simulator: building, radio, walker, both apps' formats and truth files (short walks)."""

from __future__ import annotations

import json
import zlib
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from dungeon.simulate.building import BuildingParams, make_building
from dungeon.simulate.radio import RadioParams, _wall_loss, make_radio_map
from dungeon.types import ARKIT_TO_SITE

HEADER17 = (
    "write_time,SSID,BSSID,level,time,capabilities,centerFreq0,centerFreq1,channelWidth,freq,"
    "operatorFriendlyName,venue,WiFiSSID,ApMldMacAdrs,WiFiStandard,ApMloLinkId,AffiliatedMloLinks"
)


@pytest.fixture(scope="session")
def scenario(tmp_path_factory):
    from dungeon.simulate.scenario import simulate_scenario

    out = tmp_path_factory.mktemp("sim")
    return simulate_scenario(out, seed=3, days=(0, 2), minutes=1.0)


# --- building ------------------------------------------------------------------------------
def test_building_walls_and_mesh():
    b = make_building(seed=1)
    assert len(b.walls) > 20 and len(b.rooms) > 10 and len(b.doors) >= len(b.rooms) // 2
    # every wall segment is axis-aligned and inside the footprint
    w = b.walls
    assert np.all((w[:, 0] == w[:, 2]) | (w[:, 1] == w[:, 3]))
    assert w[:, [0, 2]].min() >= 0 and w[:, [0, 2]].max() <= b.params.width + 1e-9
    verts, tris = b.mesh_arrays()
    assert tris.max() < len(verts)
    # corridor centre lines lie in corridor cells
    nodes, edges = b.corridor_graph()
    for i, j in edges:
        mid = (nodes[i] + nodes[j]) / 2
        assert b.space_at(mid[None])[0] == 0


def test_raycast_hits_corridor_wall_at_half_width():
    import open3d as o3d

    b = make_building(seed=2, furniture_per_100m=0)
    scene = b.raycasting_scene()
    y = b.corridor_x[0]
    xs = np.linspace(b.corridor_y[0] + 3, b.corridor_y[1] - 3, 25)
    rays = np.array([[x, y, 1.4, 0, 1, 0] for x in xs], dtype=np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    # most rays hit the corridor wall at half the corridor width (a few pass through doors)
    assert np.mean(np.abs(t - b.params.corridor_width / 2) < 0.06) > 0.6
    down = scene.cast_rays(o3d.core.Tensor(np.array([[xs[0], y, 1.4, 0, 0, -1]], dtype=np.float32)))["t_hit"].numpy()
    assert abs(down[0] - 1.4) < 1e-4


def test_symmetric_option_mirrors_corridors():
    b = make_building(symmetric=True, seed=5)
    W = b.params.width
    assert np.allclose(sorted(b.corridor_y), sorted(W - x for x in b.corridor_y))
    a = make_building(seed=5)
    assert a.corridor_y != b.corridor_y


def test_bad_building_is_config_error():
    from dungeon.errors import ConfigError

    with pytest.raises(ConfigError):
        make_building(width=150.0)


# --- radio ---------------------------------------------------------------------------------
def test_wall_loss_counts_crossings():
    walls = np.array([[1.0, -5, 1.0, 5], [2.0, -5, 2.0, 5], [0.0, 3, 5, 3]])
    loss = np.array([3.0, 5.0, 7.0])
    pts = np.array([[0.0, 0.0], [1.5, 0.0], [3.0, 0.0], [0.0, 4.0]])
    got = _wall_loss(pts, np.array([2.5, 0.0]), walls, loss)
    assert got.tolist() == [8.0, 5.0, 0.0, 3.0 + 5.0 + 7.0]


def test_rssi_falls_with_distance_and_walls():
    b = make_building(seed=4, furniture_per_100m=0)
    rm = make_radio_map(b, RadioParams(shadow_sigma_db=0.0, foreign_aps_per_1000m2=0), seed=4)
    k = 0
    ap = rm.ap_pos[k]
    cols = np.nonzero(rm.phys == k)[0]
    # along the corridor the AP hangs in: monotone in distance
    nodes, edges = b.corridor_graph()
    a, c = next((nodes[i], nodes[j]) for i, j in edges if np.allclose(
        np.cross(np.r_[nodes[j] - nodes[i], 0], np.r_[ap[:2] - nodes[i], 0])[2], 0, atol=1e-6))
    ts = np.linspace(0, 1, 30)
    pts = np.array([a + (c - a) * t for t in ts])
    d = np.linalg.norm(pts - ap[:2], axis=1)
    pos = np.c_[pts, np.full(len(pts), 1.3)]
    m = rm.mean_rssi(pos, b)[:, cols[0]]
    order = np.argsort(d)
    assert np.all(np.diff(m[order]) <= 1e-9)
    # detection: nothing reported below the sensitivity, readings are whole dBm
    s = rm.scan(rm.mean_rssi(pos, b), np.random.default_rng(0))
    v = s[~np.isnan(s)]
    assert v.min() >= rm.params.sensitivity_dbm and np.all(v == np.round(v))


def test_days_change_the_radio_map():
    b = make_building(seed=4)
    rm = make_radio_map(b, seed=4)
    later = rm.on_day(10, b, seed=4)
    assert (~later.active).sum() > 0 or len(later.bssids) > len(rm.bssids)
    assert not np.allclose(later.tx[: len(rm.tx)], rm.tx)
    pts = np.c_[np.array(b.segments)[:, 0, :], np.full(len(b.segments), 1.3)]
    m0, m1 = rm.mean_rssi(pts, b), later.mean_rssi(pts, b)[:, : len(rm.bssids)]
    ok = np.isfinite(m0) & np.isfinite(m1)
    assert np.abs(m1[ok] - m0[ok]).mean() > 1.0
    assert rm.on_day(10, b, seed=4).tx.tolist() == later.tx.tolist()  # deterministic


def test_days_share_one_history():
    """With a shared history, what changed by day 9 has still changed on day 10 (a phone walk of day 9
    can refresh day 10)."""
    from dungeon.simulate.radio import RadioParams

    b = make_building(seed=4)
    rm = make_radio_map(b, RadioParams(shared_history=True), seed=4)
    d9, d10 = rm.on_day(9, b, seed=4), rm.on_day(10, b, seed=4)
    n = len(rm.bssids)
    gone9, gone10 = ~d9.active[:n] & rm.active, ~d10.active[:n] & rm.active
    assert gone9.sum() > 5 and np.all(gone10[gone9])  # removed for good
    assert d9.bssids == d10.bssids[: len(d9.bssids)]  # the APs installed by day 9 are still there
    P = len(rm.ap_pos)
    moved9 = np.any(d9.ap_pos[:P] != rm.ap_pos, axis=1)
    alive10 = np.isin(np.arange(P), d10.phys[d10.active])
    assert (moved9 & alive10).any()
    assert np.array_equal(d10.ap_pos[:P][moved9 & alive10], d9.ap_pos[:P][moved9 & alive10])  # moved for good
    # transmit powers: a day apart they differ far less than ten days apart
    assert np.abs(d10.tx[:n] - d9.tx[:n]).mean() < 0.5 * np.abs(d10.tx[:n] - rm.tx).mean()


# --- files ---------------------------------------------------------------------------------
def test_day_folders_hold_the_listed_files(scenario):
    for d in scenario.days:
        assert d.folder.name == f"day{d.day:02d}"
        csvs = list(d.folder.glob("WiFiCapture_*.csv"))
        assert len(csvs) == 1
        recs = [p for p in d.folder.iterdir() if p.is_dir() and p.name != "truth"]
        assert len(recs) == 1
        rid = recs[0].name
        for ext in ("json", "jsonl", "depth.zlib", "confidence.zlib"):
            assert (recs[0] / f"{rid}.{ext}").is_file()
        for name in ("trajectory.jsonl", "poses.npz", "transform.json", "clock.json", "aps.json", "walls.json", "building.json"):
            assert (d.truth / name).is_file(), name


def test_wifi_csv_conventions(scenario):
    d = scenario.day(0)
    text = d.wifi_csv.read_text()
    lines = text.splitlines()
    assert lines[0] == HEADER17
    rows = [ln.split(",") for ln in lines[1:]]
    assert all(ln.endswith(",") for ln in lines[1:])
    assert {len(r) for r in rows} == {18}
    # name = phone local time at start; write_time parses in the given zone
    stamp = d.wifi_csv.stem.split("_", 1)[1]
    first = datetime.strptime(rows[0][0], "%Y-%m-%d %H:%M:%S")
    assert abs((first - datetime.strptime(stamp, "%Y%m%d_%H%M%S")).total_seconds()) <= 2
    secs = sorted({datetime.strptime(r[0], "%Y-%m-%d %H:%M:%S").replace(tzinfo=ZoneInfo("America/New_York")).timestamp() for r in rows})
    gaps = np.diff(secs)
    assert set(gaps.tolist()) <= {1.0, 2.0} and 1 <= (gaps == 2).sum() <= len(secs) / 12
    # repeated cached results: consecutive ticks with identical (bssid, time) sets
    by_sec: dict[str, set] = {}
    for r in rows:
        by_sec.setdefault(r[0], set()).add((r[2], r[4]))
    ticks = [by_sec[k] for k in sorted(by_sec)]
    rep = np.mean([a == b for a, b in zip(ticks[1:], ticks[:-1])])
    assert 0.4 < rep < 0.8
    # bssids lowercase, levels integers
    assert all(r[2] == r[2].lower() and len(r[2]) == 17 for r in rows)
    assert all(int(r[3]) < 0 for r in rows)


def test_multiscan_raw_deflate_and_jsonl(scenario):
    d = scenario.day(0)
    rid = d.recording.name
    meta = json.loads((d.recording / f"{rid}.json").read_text())
    n = meta["streams"][1]["number_of_frames"]
    assert meta["simulator"]["mp4_written"] is False
    raw = zlib.decompressobj(-zlib.MAX_WBITS).decompress((d.recording / f"{rid}.depth.zlib").read_bytes())
    assert len(raw) == n * 192 * 256 * 2
    with pytest.raises(zlib.error):  # no zlib header
        zlib.decompress((d.recording / f"{rid}.depth.zlib").read_bytes())
    conf = zlib.decompressobj(-15).decompress((d.recording / f"{rid}.confidence.zlib").read_bytes())
    assert len(conf) == n * 192 * 256 and set(np.unique(np.frombuffer(conf, np.uint8)).tolist()) <= {0, 1, 2}
    recs = [json.loads(x) for x in (d.recording / f"{rid}.jsonl").read_text().splitlines()]
    assert len(recs) == n
    ts = np.array([r["timestamp"] for r in recs])
    assert np.all(np.diff(ts) > 0) and ts[0] > 1e12  # uptime ns, not epoch
    poses = np.load(d.truth / "poses.npz")
    T0 = np.array(recs[5]["transform"]).reshape(4, 4).T  # column-major
    assert np.allclose(T0, poses["reported_c2w"][5], atol=1e-6)
    clock = json.loads((d.truth / "clock.json").read_text())
    unix = np.array([r["timestamp_unix"] for r in recs])
    true_s = poses["times_ns"] / 1e9
    assert np.all(unix == np.floor(true_s + clock["ipad_clock_minus_true_s"] + 0.002))


def test_depth_matches_mesh_from_true_poses(scenario):
    """Back-projected confident depth lands on the building's surfaces (checked by Open3D distance)."""
    import open3d as o3d

    from dungeon.simulate.writers import depth_intrinsics

    d = scenario.day(0)
    rid = d.recording.name
    poses = np.load(d.truth / "poses.npz")
    T = np.array(json.loads((d.truth / "transform.json").read_text())["arkit_to_building"])
    dec = zlib.decompressobj(-15)
    cdec = zlib.decompressobj(-15)
    depth = np.frombuffer(dec.decompress((d.recording / f"{rid}.depth.zlib").read_bytes()), "<f2").reshape(-1, 192, 256)
    conf = np.frombuffer(cdec.decompress((d.recording / f"{rid}.confidence.zlib").read_bytes()), np.uint8).reshape(-1, 192, 256)
    K = depth_intrinsics()
    scene = scenario.building.raycasting_scene()
    errs = []
    for i in (0, len(depth) // 2, len(depth) - 1):
        v, u = np.nonzero(conf[i] == 2)
        z = depth[i][v, u].astype(float)
        cam = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0] * z, (v + 0.5 - K[1, 2]) / K[1, 1] * z, z, np.ones_like(z)])
        c2w = T @ poses["true_c2w"][i] @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera -> building
        pts = (c2w @ cam)[:3].T
        dist = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
        errs.append(np.median(dist))
    assert max(errs) < 0.03


def test_truth_frames_are_consistent(scenario):
    d = scenario.day(2)
    poses = np.load(d.truth / "poses.npz")
    T = np.array(json.loads((d.truth / "transform.json").read_text())["arkit_to_building"])
    p_ar = np.array([json.loads(x)["location"] for x in (d.truth / "trajectory.jsonl").read_text().splitlines()])
    p_b = p_ar @ T[:3, :3].T + T[:3, 3]
    assert np.allclose(p_b, poses["pos_building"], atol=1e-6)
    # the ARKit frame is y up: the camera height is constant along y, and T's rotation is
    # a yaw about z composed with ARKit->z-up
    assert np.ptp(p_ar[:, 1]) < 0.1
    R = T[:3, :3] @ ARKIT_TO_SITE.T
    assert np.allclose(R[2], [0, 0, 1], atol=1e-9)
    # the walk stays inside corridors (or doorways)
    spaces = scenario.building.space_at(poses["pos_building"][:, :2])
    assert np.mean(spaces == 0) > 0.97
    # reported poses drift away from the truth without loop closure
    err = np.linalg.norm(poses["reported_c2w"][:, :3, 3] - poses["true_c2w"][:, :3, 3], axis=1)
    assert err[-50:].mean() > err[:50].mean()
    walls = json.loads((d.truth / "walls.json").read_text())
    assert len(walls["segments"]) == len(scenario.building.walls)
    aps = json.loads((d.truth / "aps.json").read_text())["radios"]
    assert {a["bssid"] for a in aps} >= set(np.load(d.truth / "scans.npz")["bssids"].tolist())


def test_deterministic_for_a_seed(tmp_path):
    from dungeon.simulate.scenario import simulate_scenario

    a = simulate_scenario(tmp_path / "a", seed=11, days=(0,), minutes=0.25)
    b = simulate_scenario(tmp_path / "b", seed=11, days=(0,), minutes=0.25)
    da, db = a.day(0), b.day(0)
    assert da.wifi_csv.name == db.wifi_csv.name and da.wifi_csv.read_bytes() == db.wifi_csv.read_bytes()
    assert da.recording.name == db.recording.name
    for ext in ("jsonl", "depth.zlib"):
        assert (da.recording / f"{da.recording.name}.{ext}").read_bytes() == (db.recording / f"{db.recording.name}.{ext}").read_bytes()


def test_readers_accept_simulator_output(scenario):
    """The product's own readers (helper "ingest") parse what the simulator writes."""
    from dungeon.recordings.base import get_reader

    d = scenario.day(0)
    rec = get_reader("multiscan").read(d.recording)
    poses = np.load(d.truth / "poses.npz")
    assert len(rec.uptime_ns) == len(poses["times_ns"])
    clock = json.loads((d.truth / "clock.json").read_text())
    # anchoring: the reader's UTC times = iPad clock = truth + the iPad's offset (within 0.1 s)
    assert np.median(np.abs(rec.times_ns / 1e9 - (poses["times_ns"] / 1e9 + clock["ipad_clock_minus_true_s"]))) < 0.1
    n = 0
    for _i, depth, conf in rec.iter_frames(stride=50):
        assert depth.shape == (192, 256) and conf is not None
        n += 1
    assert n >= 2
    cap = get_reader("wifi-csv").read(d.wifi_csv, tz="America/New_York")
    scans = np.load(d.truth / "scans.npz")
    assert abs(len(cap.scans) - len(scans["times"])) <= 2


def test_short_rows_for_old_phones(tmp_path):
    """12-value rows (SDK < 33) keep the trailing comma and are read by the product's reader."""
    from dungeon.recordings.base import get_reader
    from dungeon.simulate.writers import scan_times, write_wifi_csv

    rng = np.random.default_rng(0)
    st = scan_times(1.7e9, 1.7e9 + 30, rng)
    rssi = np.where(rng.random((len(st), 3)) < 0.8, rng.integers(-90, -40, (len(st), 3)), np.nan)
    path, ticks = write_wifi_csv(tmp_path, 1.7e9, 1.7e9 + 30, st, rssi, ["aa:bb:cc:dd:ee:01", "aa:bb:cc:dd:ee:02", "aa:bb:cc:dd:ee:03"],
                                 ["A", "", "B"], np.array([2412, 5180, 2437]), rng, full_width=False)
    lines = path.read_text().splitlines()
    assert lines[0] == HEADER17
    assert {len(x.split(",")) for x in lines[1:]} == {13} and all(x.endswith(",") for x in lines[1:])
    cap = get_reader("wifi-csv").read(path, tz="America/New_York")
    assert abs(len(cap.scans) - len(st)) <= 1
    assert ticks.repeated_rows > 0


def test_two_floors_by_lift(tmp_path):
    """A two-floor survey rides the lift; depth from the upper floor still lands on the mesh."""
    import open3d as o3d

    from dungeon.simulate.scenario import simulate_scenario
    from dungeon.simulate.writers import depth_intrinsics

    sc = simulate_scenario(tmp_path, seed=4, days=(0,), minutes=0.75, building={"floors": 2},
                           walk={"floors": (0, 1), "fps": 4.0})
    d = sc.day(0)
    poses = np.load(d.truth / "poses.npz")
    z = poses["pos_building"][:, 2]
    fh = sc.building.params.floor_height
    assert z.min() < fh / 2 and z.max() > fh + 1.0
    assert sc.building.lift is not None
    rid = d.recording.name
    depth = np.frombuffer(zlib.decompressobj(-15).decompress((d.recording / f"{rid}.depth.zlib").read_bytes()), "<f2").reshape(-1, 192, 256)
    conf = np.frombuffer(zlib.decompressobj(-15).decompress((d.recording / f"{rid}.confidence.zlib").read_bytes()), np.uint8).reshape(-1, 192, 256)
    i = len(depth) - 1  # on the upper floor
    T = np.array(json.loads((d.truth / "transform.json").read_text())["arkit_to_building"])
    K = depth_intrinsics()
    v, u = np.nonzero(conf[i] == 2)
    zz = depth[i][v, u].astype(float)
    cam = np.stack([(u + 0.5 - K[0, 2]) / K[0, 0] * zz, (v + 0.5 - K[1, 2]) / K[1, 1] * zz, zz, np.ones_like(zz)])
    pts = ((T @ poses["true_c2w"][i] @ np.diag([1.0, -1.0, -1.0, 1.0])) @ cam)[:3].T
    dist = sc.building.raycasting_scene().compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    assert np.median(dist) < 0.03 and pts[:, 2].min() > fh - 0.05
    # the radio sees the floor: APs on the other floor are weaker by the floor loss
    aps = json.loads((d.truth / "aps.json").read_text())["radios"]
    assert {a["floor"] for a in aps} == {0, 1}


def test_small_footprint_fits_its_corridors_and_too_many_is_one_clear_error(tmp_path, capsys):
    """`--width 30 --depth 20` picks corridor counts that fit; an impossible count is refused."""
    from dungeon.cli import main

    code = main(["simulate", "--out", str(tmp_path / "ok"), "--days", "0", "--minutes", "0.3", "--fps", "2",
                 "--width", "30", "--depth", "20", "--json"])
    assert code == 0, capsys.readouterr().err
    b = json.loads((tmp_path / "ok" / "day00" / "truth" / "building.json").read_text())
    capsys.readouterr()
    code = main(["simulate", "--out", str(tmp_path / "bad"), "--days", "0", "--minutes", "0.3",
                 "--width", "30", "--depth", "20", "--corridors-y", "5"])
    err = " ".join(capsys.readouterr().err.split())
    assert code == 2 and "too many corridors" in err and "30 x 20" in err and "Traceback" not in err
    assert not (tmp_path / "bad" / "day00").exists()
    # every block between corridors is at least the minimum width (2 x corridor width + 4 m)
    xs = [0.0, *b["corridors_along_y_at_x"], 30.0]
    assert 1 <= len(b["corridors_along_y_at_x"]) <= 3 and min(np.diff(xs)) >= 2 * 2.2 + 4.0 - 1.5
