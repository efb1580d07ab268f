"""Unit tests of the mapping pieces: blending, loop candidates, weak axes, correlative search."""

from __future__ import annotations

import numpy as np
import pytest

from dungeon.errors import ConfigError, StageError
from dungeon.mapping import posegraph as pg
from dungeon.mapping import registration as rg
from dungeon.mapping import trajectory as tj
from dungeon.mapping.loops import LoopConfig, loop_candidates
from dungeon.mapping.camera import arkit_to_open3d, invert
from dungeon.mapping.fragments import DepthFile, plan_windows, select_frames
from tests.helpers.mapping_sim import make_pose as _yaw


def test_camera_flip_and_invert():
    t = _yaw(0.3, (1.0, 2.0, 3.0))
    cv = arkit_to_open3d(t)
    # OpenCV looks along +z, ARKit along -z: the optical axis is the ARKit camera's -z column
    assert np.allclose(cv[:3, 2], -t[:3, 2])
    assert np.allclose(cv[:3, 1], -t[:3, 1])
    assert np.allclose(invert(t) @ t, np.eye(4))


def test_select_frames_uses_timestamps_not_counts():
    # 60 fps with a dropped stretch: selection follows time
    t = np.concatenate([np.arange(0, 60), np.arange(120, 180)]) * (1e9 / 60)
    keep = select_frames(t.astype(np.int64), 0.5)
    gaps = np.diff(t[keep]) / 1e9
    assert gaps.min() >= 0.5 - 1e-9
    assert len(keep) == 4


def test_windows_cover_walk_with_overlap():
    t = (np.arange(0, 95, 0.2) * 1e9).astype(np.int64)
    ws = plan_windows(t, 20.0, 10.0)
    assert ws[0].lo == 0 and ws[-1].hi == len(t)
    for a, b in zip(ws[:-1], ws[1:]):
        assert b.lo < a.hi  # consecutive windows overlap
    with pytest.raises(ConfigError, match="window"):
        plan_windows(t, 10.0, 20.0)


def test_blend_has_no_jumps_at_window_boundaries():
    # a straight walk at 1 m/s; each window gets a different correction (shift + yaw)
    n = 2000
    times = (np.arange(n) * 0.05e9).astype(np.int64)  # 100 s
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 0, 3] = np.arange(n) * 0.05
    spans = [(int(a * 1e9), int((a + 20) * 1e9)) for a in range(0, 90, 10)]
    rng = np.random.default_rng(0)
    corr = np.stack([_yaw(rng.normal(0, 0.01), rng.normal(0, 0.3, 3)) for _ in spans])
    out = tj.apply(poses, times, spans, corr)
    step = np.linalg.norm(np.diff(out[:, :3, 3], axis=0), axis=1)
    # the raw step is 5 cm; blended corrections change smoothly, so no step jumps
    assert step.max() < 0.05 + 0.02
    w = tj.blend_weights(times, spans)
    assert np.allclose(w.sum(1), 1.0)
    # a hard switch between corrections at the boundaries would jump by ~0.3 m
    hard = np.stack([corr[min(int(t // 10e9), len(spans) - 1)] @ p for t, p in zip(times, poses)])
    assert np.linalg.norm(np.diff(hard[:, :3, 3], axis=0), axis=1).max() > 0.1


def test_blend_identity_corrections_keep_poses():
    times = (np.arange(500) * 0.1e9).astype(np.int64)
    poses = np.stack([_yaw(0.01 * k, (0.1 * k, 0, 0)) for k in range(500)])
    spans = [(0, int(20e9)), (int(10e9), int(30e9)), (int(20e9), int(50e9))]
    out = tj.apply(poses, times, spans, np.tile(np.eye(4), (3, 1, 1)))
    assert np.allclose(out, poses, atol=1e-9)


def test_loop_candidates_from_tracks_not_centroids():
    cfg = LoopConfig(loop_radius_m=3.0, min_loop_gap_s=30.0)
    s = np.linspace(0, 30, 60)
    # two long L-shaped tracks whose centroids are ~15 m apart but which cross at one place
    a = np.stack([s, np.zeros_like(s), np.zeros_like(s)], 1)
    b = np.stack([np.full_like(s, 29.0), np.zeros_like(s), s], 1)
    far = a + [0.0, 0.0, 40.0]
    spans = [(0.0, 20.0), (100.0, 120.0), (200.0, 220.0)]
    assert np.linalg.norm(a.mean(0) - b.mean(0)) > 10
    c = loop_candidates([a, b, far], spans, cfg)
    assert [(i, j) for i, j, _ in c] == [(0, 1)]
    # pairs too close in time are the odometry chain, not loops
    assert loop_candidates([a, b], [(0.0, 20.0), (25.0, 45.0)], cfg) == []


def test_weak_direction_of_a_corridor_is_its_axis():
    rng = np.random.default_rng(1)
    n = np.concatenate([np.tile([0, 0, 1.0], (500, 1)), np.tile([0, 0, -1.0], (500, 1)),
                        np.tile([0, 1.0, 0], (300, 1))])  # corridor along x: walls +-z, floor
    weak = rg.weak_directions(n + rng.normal(0, 0.01, n.shape), 0.06)
    assert weak.shape == (1, 3) and abs(weak[0, 0]) > 0.99
    pts = rng.uniform(-5, 5, (len(n), 3))
    info, k = rg.plane_information(pts, n, rg.RegistrationConfig())
    assert k == 1
    # no information for a shift along x, plenty across
    assert info[3, 3] < 1e-6 * info[5, 5]


def _room_walls(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Points and normals of an irregular room outline (walls only), ARKit axes (y up)."""
    corners = np.array([[0, 0], [12, 0], [12, 5], [7, 5], [7, 9], [0, 9], [0, 0]], float)
    pts, nrm = [], []
    for p, q in zip(corners[:-1], corners[1:]):
        k = int(np.linalg.norm(q - p) / 0.05)
        u = rng.uniform(0, 1, k)[:, None]
        xz = p + (q - p) * u
        d = (q - p) / np.linalg.norm(q - p)
        y = rng.uniform(0, 2.5, k)
        pts.append(np.stack([xz[:, 0], y, xz[:, 1]], 1))
        nrm.append(np.tile([-d[1], 0.0, d[0]], (k, 1)))
    return np.concatenate(pts), np.concatenate(nrm)


def test_correlative_search_recovers_shift_and_yaw():
    rng = np.random.default_rng(2)
    tgt, tn = _room_walls(rng)
    src, sn = _room_walls(rng)
    true = _yaw(np.radians(5.0), (1.2, 0.0, -0.8))  # the drift the search must undo
    moved = src @ true[:3, :3].T + true[:3, 3]
    mn = sn @ true[:3, :3].T
    cfg = rg.RegistrationConfig(search_m=2.0, search_yaw_deg=8.0, search_cell_m=0.1, hypotheses=3)
    (corr, _, _), *_ = rg.search_hypotheses(moved, mn, tgt, tn, true[:3, 3], cfg)
    back = corr @ true
    assert np.linalg.norm(back[:3, 3]) < 0.25
    assert abs(np.degrees(np.arctan2(back[0, 2], back[0, 0]))) < 1.5


def test_drift_model_information_grows_weaker_with_distance():
    cfg = pg.GraphConfig()
    near = pg.odometry_information(5.0, 5.0, cfg)
    far = pg.odometry_information(50.0, 60.0, cfg)
    assert np.all(np.diag(far)[[1, 3, 4, 5]] < np.diag(near)[[1, 3, 4, 5]])  # yaw and translation
    # gravity is known: over a long stretch tilt stays far better constrained than yaw
    assert far[0, 0] > 10 * far[1, 1]


def _room_cloud(pose: np.ndarray):
    """Open3D cloud (with normals) of the irregular room's walls and floor, moved by ``pose``."""
    import open3d as o3d

    rng = np.random.default_rng(3)
    pts, nrm = _room_walls(rng)
    floor = np.stack([rng.uniform(0, 12, 4000), np.zeros(4000), rng.uniform(0, 9, 4000)], 1)
    floor = floor[(floor[:, 0] < 7) | (floor[:, 2] < 5)]
    pts = np.concatenate([pts, floor])
    nrm = np.concatenate([nrm, np.tile([0.0, 1.0, 0.0], (len(floor), 1))])
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts @ pose[:3, :3].T + pose[:3, 3]))
    pc.normals = o3d.utility.Vector3dVector(nrm @ pose[:3, :3].T)
    return pc.voxel_down_sample(0.1)


def test_registration_refuses_a_correction_that_tilts_gravity():
    tgt = _room_cloud(np.eye(4))
    cfg = rg.RegistrationConfig(search_m=1.0, search_yaw_deg=4.0, hypotheses=2)
    ok = rg.register_clouds(_room_cloud(_yaw(np.radians(2.0), (0.2, 0.0, -0.1))), tgt, 1, 0, np.eye(4), None, cfg)
    assert ok.verified, ok.reason
    tilt = np.eye(4)
    c, s = np.cos(np.radians(8.0)), np.sin(np.radians(8.0))
    tilt[1:3, 1:3] = [[c, -s], [s, c]]  # 8 deg about x: the source's gravity is off
    bad = rg.register_clouds(_room_cloud(tilt), tgt, 1, 0, np.eye(4), None, cfg)
    assert not bad.verified and "tilts gravity" in bad.reason, bad.reason


def test_depth_file_rows_are_a_plain_npy(tmp_path):
    frames = np.random.default_rng(0).random((5, 4, 6)).astype(np.float16)
    with DepthFile.create(tmp_path / "depth.npy", frames.shape) as out:
        for r in (4, 0, 2):
            out.write(r, frames[r])
        with pytest.raises(StageError, match="row 5 outside"):
            out.write(5, frames[0])  # never past the end of the cache
    stored = np.load(tmp_path / "depth.npy")
    assert stored.dtype == np.float16 and np.array_equal(stored[[0, 2, 4]], frames[[0, 2, 4]])
    assert not stored[[1, 3]].any()  # rows never written stay zero
    with DepthFile(tmp_path / "depth.npy") as depth:
        assert len(depth) == 5 and np.array_equal(depth[2], frames[2]) and np.array_equal(depth[-1], frames[4])
        with pytest.raises(IndexError):
            depth[5]
