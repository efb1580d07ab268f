"""Wall thickness and plan axis measures, and frame-to-model refinement (real 3D Scanner App walk)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from dungeon.errors import InputError
from dungeon.mapping import fragments as fr
from dungeon.mapping.quality import QualityConfig, plan_axis_deg, recording_wall_thickness, wall_thickness
from dungeon.mapping.refine import RefineConfig, refine_poses
from dungeon.recordings.lidar import read_lidar

WALK = "lidar_3dscannerapp/renaissance_corridor01"


def _corridor(sigma: float, n: int = 120_000, seed: int = 0) -> np.ndarray:
    """A floor (y = 0) and two walls x = +-1 (ARKit frame, y up), the walls' points spread sigma across."""
    rng = np.random.default_rng(seed)
    floor = np.stack([rng.uniform(-1, 1, n), np.zeros(n), rng.uniform(0, 10, n)], 1)
    side = rng.choice([-1.0, 1.0], n)
    walls = np.stack([side + rng.normal(0, sigma, n), rng.uniform(0, 2.5, n), rng.uniform(0, 10, n)], 1)
    return np.concatenate([floor, walls])


@pytest.mark.parametrize("sigma", [0.005, 0.02])
def test_thickness_is_the_spread_across_the_wall(sigma):
    res = wall_thickness(_corridor(sigma), QualityConfig(queries=800))
    assert res.floor_y_m == pytest.approx(0.0, abs=0.02)
    assert res.median_m == pytest.approx(sigma, rel=0.1)
    assert res.patches > 700  # floor patches (normal up) are not walls


def test_no_walls_is_said():
    flat = _corridor(0.01)
    flat = flat[flat[:, 1] < 0.1]
    with pytest.raises(InputError, match="above the floor"):
        wall_thickness(flat)


def _plan(deg: float) -> np.ndarray:
    img = np.full((300, 300), 255, np.uint8)
    t = np.radians(deg)
    s = np.linspace(-120, 120, 2000)
    for off in (-60, 0, 60):  # three parallel walls and one across them, turned by deg
        for a, b in ((s, np.full_like(s, off)), (np.full_like(s, off), s)):
            x, y = a * np.cos(t) - b * np.sin(t), a * np.sin(t) + b * np.cos(t)
            img[np.clip((150 - y).astype(int), 0, 299), np.clip((150 + x).astype(int), 0, 299)] = 0
    return img


@pytest.mark.parametrize("deg", [0.0, 1.5, 3.0])
def test_plan_axis(deg):
    assert plan_axis_deg(_plan(deg)) == pytest.approx(deg, abs=0.3)


@pytest.fixture(scope="module")
def walk(shared_data):
    return read_lidar(shared_data / WALK)


@pytest.mark.slow
def test_real_walk_walls_with_the_apps_poses(walk):
    """Confidence 2, 0.2-4.5 m, every 2nd frame, band 0.5-1.8 m, 0.25 m patches: about 1 cm thick."""
    own = recording_wall_thickness(walk)
    assert 0.008 < own.median_m < 0.012 and 0.025 < own.p90_m < 0.033
    # the measure sees pose errors: 1 cm of random jitter across frames thickens the walls
    rng = np.random.default_rng(1)
    jittered = walk.camera_to_world.copy()
    jittered[:, :3, 3] += rng.normal(0, 0.01, (len(walk), 3))
    assert recording_wall_thickness(walk, jittered).median_m > own.median_m + 0.003


K = np.array([[212.0, 0.0, 127.5], [0.0, 212.0, 95.5], [0.0, 0.0, 1.0]])


def _corridor_cache(folder, n: int = 30, seed: int = 0) -> fr.FrameCache:
    """Depth frames (256x192, 5 Hz) of a featureless corridor 2 m wide, 2.5 m high, walked along -z.

    Rendered exactly (walls x = +-1, floor y = 0, ceiling y = 2.5; camera 1.5 m up, looking down
    the corridor, turned 20 degrees so it sees a wall), 2 mm depth noise, nothing beyond 4.5 m.
    """
    rng = np.random.default_rng(seed)
    yaw = np.radians(20)
    rot = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    v, u = np.mgrid[0:192, 0:256]
    ray_cv = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    ray = ray_cv @ (rot @ np.diag([1.0, -1.0, -1.0])).T  # world direction per unit of depth
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = rot
    poses[:, :3, 3] = np.stack([np.zeros(n), np.full(n, 1.5), -0.2 * np.arange(n)], 1)
    folder.mkdir(parents=True)
    depth = fr.DepthFile.create(folder / "depth.npy", (n, 192, 256))
    for k in range(n):
        c = poses[k, :3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            hits = [np.where(ray[..., 0] > 0, (1 - c[0]) / ray[..., 0], np.inf),
                    np.where(ray[..., 0] < 0, (-1 - c[0]) / ray[..., 0], np.inf),
                    np.where(ray[..., 1] < 0, (0 - c[1]) / ray[..., 1], np.inf),
                    np.where(ray[..., 1] > 0, (2.5 - c[1]) / ray[..., 1], np.inf)]
        d = np.min(hits, axis=0) + rng.normal(0, 0.002, (192, 256))
        depth.write(k, np.where(d < 4.5, d, 0.0))
    depth.close()
    cache = fr.FrameCache(folder, np.arange(n), (np.arange(n) * 0.2e9).astype(np.int64), poses,
                          np.tile(K, (n, 1, 1)))
    cache.save()
    return cache


def test_refinement_pulls_frames_back_across_never_along_the_corridor(tmp_path):
    cache = _corridor_cache(tmp_path / "cache")
    truth = cache.poses
    hit = np.arange(1, len(truth), 3)
    knocked = truth.copy()
    knocked[hit, 0, 3] += 0.02  # across the corridor: the walls see it
    knocked[hit, 2, 3] += 0.02  # along it: nothing can
    refined, _, stats = refine_poses(cache, knocked, RefineConfig())
    calm = np.setdiff1d(np.arange(len(truth)), hit)
    # self-consistency cannot know where the whole walk is, only where frames are from each other:
    # the knocked frames' offset across the corridor, relative to the frames left alone
    off = refined[:, 0, 3] - truth[:, 0, 3]
    across = np.abs(off[hit] - np.median(off[calm]))
    along = refined[hit, 2, 3] - knocked[hit, 2, 3]
    print(f"knocked 2 cm across -> {np.median(across) * 1000:.1f} mm; moved along {np.median(np.abs(along)) * 1000:.1f} mm")
    assert np.median(across) < 0.004 and stats.refined >= 0.9 * len(truth)
    assert np.all(np.abs(along) < 0.002)
    assert np.all(np.abs(off[calm] - np.median(off[calm])) < 0.004)


@pytest.mark.slow
def test_dungeon_map_on_the_real_walk(shared_data, walk, tmp_path, capsys):
    """`dungeon map` on the real 3D Scanner App walk: MultiScan's outputs, walls no thicker, plan on its axes."""
    import json

    from dungeon.cli import main

    out = tmp_path / "M"
    assert main(["map", str(shared_data / WALK), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    for name in ("trajectory.jsonl", "poses.npz", "cloud.ply", "floorplan.png", "floorplan.json", "map_run.json"):
        assert (out / name).is_file(), name
    z = np.load(out / "poses.npz")
    np.testing.assert_array_equal(z["reported"], walk.camera_to_world)  # the app's own, ARKit axes
    np.testing.assert_array_equal(z["uptime_ns"], walk.uptime_ns)
    own = recording_wall_thickness(walk, z["reported"])
    corrected = recording_wall_thickness(walk, z["camera_to_world"])
    print(f"walls: reported {own.median_m * 100:.2f}/{own.p90_m * 100:.2f} cm, "
          f"corrected {corrected.median_m * 100:.2f}/{corrected.p90_m * 100:.2f} cm (median/p90)")
    assert corrected.median_m <= own.median_m and corrected.p90_m <= own.p90_m
    plan = json.loads((out / "floorplan.json").read_text())
    assert plan["walls_off_axis_deg"] < 2.0
    run = json.loads((out / "map_run.json").read_text())
    q = run["stats"]["quality"]
    assert q["corrected"]["median_m"] <= q["reported"]["median_m"]
    assert summary["wall_thickness_cm"]["corrected"]["median"] <= summary["wall_thickness_cm"]["reported"]["median"]


def test_depth_consistency_of_the_real_walk(walk):
    """Confident depth agrees between frames ~0.2 m apart within ~1 cm; 59-76 % of a frame is confident."""
    from dungeon.mapping.quality import depth_consistency

    own = depth_consistency(walk, pairs=30)
    print(own)
    assert 0.15 < own.baseline_median_m < 0.3 and own.pairs >= 25
    assert 0.005 < own.reprojection_median_m < 0.015 and own.reprojection_p90_m < 0.05
    assert 0.55 < own.confident_share_p5 and own.confident_share_median < 0.8
    # the error is the poses' and the depth's: knocking every pose by 2 cm shows in it
    rng = np.random.default_rng(2)
    knocked = walk.camera_to_world.copy()
    knocked[:, :3, 3] += rng.normal(0, 0.02, (len(walk), 3))
    import dataclasses

    worse = depth_consistency(dataclasses.replace(walk, camera_to_world=knocked), pairs=30)
    assert worse.reprojection_median_m > 1.5 * own.reprojection_median_m
