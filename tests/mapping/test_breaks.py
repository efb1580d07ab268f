"""Breaks of the odometry chain and the odometry's scale, found in a simulated recording with known truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dungeon.mapping import breaks as bk
from dungeon.mapping import fragments as fr
from dungeon.mapping.scale import ScaleConfig, estimate_scale


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 2-minute walk with frequent relocalization jumps and limited tracking, depth at 4 fps."""
    from dungeon.recordings.base import get_reader
    from dungeon.simulate.scenario import simulate_scenario

    root = tmp_path_factory.mktemp("breaks")
    walk = {"fps": 8.0, "arkit.relocalize_per_min": 8.0, "arkit.relocalize_after_s": 20.0,
            "arkit.relocalize_fraction": (1.0, 1.0), "arkit.limited_per_min": 3.0, "arkit.drop_bursts_per_min": 0.0,
            "arkit.yaw_drift_deg_per_min": 3.0, "arkit.scale_error": 0.03}
    sc = simulate_scenario(root, seed=5, days=(0,), minutes=2.5,
                           building={"width": 30.0, "depth": 20.0, "corridors_x": 1, "corridors_y": 2}, walk=walk)
    d = sc.day(0)
    rec = get_reader("multiscan").read(d.recording)
    cache = fr.cache_frames(rec, root / "frames", fr.FragmentConfig())
    truth = json.loads((d.truth / "arkit_events.json").read_text())
    return rec, cache, truth, np.load(d.truth / "poses.npz")


def test_jumps_and_lost_tracking_are_found_and_checked_with_the_depth(recording):
    rec, cache, truth, poses = recording
    cfg = bk.BreakConfig()
    found = bk.check_with_depth(bk.pose_breaks(rec.times_ns, rec.camera_to_world, cfg), cache, cfg)
    events = [e for e in truth["events"] if e["kind"] != "dropped_frames" and e["record"] >= 0
              and e.get("jump_m", 1.0) > 0.1]
    assert events, "the scenario should contain jumps and limited tracking"
    for e in events:
        near = [b for b in found if b.start - 3 <= e["record"] <= b.end + 3]
        assert any(b.kept for b in near), (e, [(b.kind, b.start, b.end, b.verdict) for b in found])
    jumps = [b for b in found if b.kind == "jump"]
    assert any(b.verdict == "confirmed by depth" for b in jumps)
    # the true poses hold no break; a reported jump removed by its correction restores a smooth walk
    assert bk.pose_breaks(rec.times_ns, poses["true_c2w"], cfg) == []
    smooth = bk.smooth_poses(rec.times_ns, rec.camera_to_world, found)
    after = [b.start for b in bk.pose_breaks(rec.times_ns, smooth, cfg) if b.kind == "jump"]
    assert not [b for b in jumps if b.verdict == "confirmed by depth" and any(abs(a - b.start) <= 2 for a in after)]


def test_the_depth_measures_the_odometry_scale(recording):
    rec, cache, truth, poses = recording
    est = estimate_scale(cache, np.ones(len(cache.indices), bool), np.zeros(len(cache.indices), int), ScaleConfig())
    # jumps and frozen stretches spoil a few pairs; the joint fit still finds the drawn scale
    print(f"\nodometry scale: estimated {est.scale:.4f} +- {est.sigma:.4f}, drawn {truth['drift']['scale']:.4f}")
    assert est.applied and abs(est.scale - truth["drift"]["scale"]) < 0.006
    # a long survey's fit is bounded to max_pairs pairs spread over the walk, and still finds the scale
    # (this walk offers ~250 pairs, 84 informative; capped at 120, 61 are)
    capped = estimate_scale(cache, np.ones(len(cache.indices), bool), np.zeros(len(cache.indices), int),
                            ScaleConfig(max_pairs=120))
    assert capped.applied and capped.pairs < est.pairs
    assert abs(capped.scale - truth["drift"]["scale"]) < 0.006


def test_multiscan_depth_jump_filter_zeroes_pixels_that_changed(tmp_path):
    class Source:
        times_ns = (np.arange(4) * 1e9 / 60).astype(np.int64)
        camera_to_world = np.tile(np.eye(4), (4, 1, 1))
        depth_shape = (4, 4)
        depth_intrinsics = np.eye(3)

        def iter_frames(self, stride=1):
            for i in range(0, 4, stride):
                d = np.full((4, 4), 2.0, np.float32)
                d[0, 0] += 0.1 * i  # one pixel moves 10 cm a frame
                d[1, 1] += 0.01 * i  # another 1 cm a frame
                yield i, d, np.full((4, 4), 2, np.uint8)

    cfg = fr.FragmentConfig(frame_dt_s=0.001, min_valid_fraction=0.0, depth_jump_m=0.05)
    cache = fr.cache_frames(Source(), tmp_path / "c", cfg)
    depth = np.load(cache.depth_path)
    assert depth[1:, 0, 0].max() == 0 and depth[1:, 1, 1].min() > 0  # as MultiScan's exporter (5 cm)
    plain = np.load(fr.cache_frames(Source(), tmp_path / "d", cfg.replace(depth_jump_m=None)).depth_path)
    assert plain[:, 0, 0].min() > 0
