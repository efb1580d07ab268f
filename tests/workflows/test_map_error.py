"""Scoring a map against a simulated day's truth pairs frames by the device clock, not by timestamps."""

from __future__ import annotations

import numpy as np
import pytest

from dungeon.errors import InputError, NotFoundError
from dungeon.workflows.demo_truth import ate_m, map_error


def _poses(xyz: np.ndarray) -> np.ndarray:
    t = np.tile(np.eye(4), (len(xyz), 1, 1))
    t[:, :3, 3] = xyz
    return t


def _walk(n: int = 600, speed: float = 1.2, dt: float = 0.1) -> np.ndarray:
    """A walk down a corridor, round a corner and back along another (x, y up, z)."""
    s = np.arange(n) * speed * dt
    leg = s.max() / 2
    x = np.where(s < leg, s, leg)
    z = np.where(s < leg, 0.0, s - leg)
    return np.stack([x, np.zeros(n), z], 1)


def _write(tmp_path, offset_s: float, drop: np.ndarray | None = None, with_uptime: bool = True):
    """truth/poses.npz (true UTC) and map/poses.npz (iPad clock off by ``offset_s``; ``drop``: frames missing)."""
    n = 600
    up = 586_015_060_196_400 + np.arange(n, dtype=np.int64) * 100_000_000
    utc = 1_701_919_514_000_000_000 + np.arange(n, dtype=np.int64) * 100_000_000
    true = _walk(n)
    rng = np.random.default_rng(0)
    reported = true + np.cumsum(rng.normal(0, 0.01, (n, 3)), 0)  # drifting
    corrected = true + rng.normal(0, 0.02, (n, 3))
    keep = np.ones(n, bool) if drop is None else ~np.isin(np.arange(n), drop)
    (tmp_path / "truth").mkdir()
    (tmp_path / "map").mkdir()
    np.savez(tmp_path / "truth" / "poses.npz", times_ns=utc, uptime_ns=up, true_c2w=_poses(true),
             reported_c2w=_poses(reported))
    extra = {"uptime_ns": up[keep]} if with_uptime else {}
    np.savez(tmp_path / "map" / "poses.npz", times_ns=utc[keep] + int(offset_s * 1e9),
             camera_to_world=_poses(corrected[keep]), reported=_poses(reported[keep]), **extra)
    return true, reported, corrected, keep


def test_frames_paired_by_device_clock_whatever_the_wall_clock_offset(tmp_path):
    true, reported, corrected, keep = _write(tmp_path, offset_s=-0.35, drop=np.arange(100, 140))
    e = map_error(tmp_path / "map", tmp_path / "truth")
    assert e.paired_by == "device clock" and e.frames == int(keep.sum())
    assert e.raw_ate_m == pytest.approx(ate_m(reported[keep], true[keep]))
    assert e.corrected_ate_m == pytest.approx(ate_m(corrected[keep], true[keep]))
    assert e.corrected_ate_m < 0.04 and e.ratio == pytest.approx(e.corrected_ate_m / e.raw_ate_m)
    # the trap this avoids: pairing the map's timestamps with the truth's true-UTC ones puts every
    # frame 0.35 s (0.4 m at 1.2 m/s) along the walk (the rigid fit absorbs part of it)
    t_map = np.load(tmp_path / "map" / "poses.npz")["times_ns"]
    t_true = np.load(tmp_path / "truth" / "poses.npz")["times_ns"]
    by_time = np.clip(np.searchsorted(t_true, t_map), 0, len(t_true) - 1)
    assert ate_m(corrected[keep], true[by_time]) > 4 * e.corrected_ate_m


def test_a_map_without_uptime_pairs_by_row_only_when_counts_match(tmp_path):
    true, _, corrected, _ = _write(tmp_path, offset_s=0.2, with_uptime=False)
    e = map_error(tmp_path / "map", tmp_path / "truth")
    assert e.paired_by == "row order" and e.corrected_ate_m == pytest.approx(ate_m(corrected, true))


def test_unpairable_maps_are_refused(tmp_path):
    _write(tmp_path, offset_s=0.0, drop=np.arange(10), with_uptime=False)
    with pytest.raises(InputError, match="cannot pair"):
        map_error(tmp_path / "map", tmp_path / "truth")
    with pytest.raises(NotFoundError):
        map_error(tmp_path / "nothing", tmp_path / "truth")
