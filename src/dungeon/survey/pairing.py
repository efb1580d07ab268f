"""Positions at scan times: trajectory interpolation that refuses to bridge long gaps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dungeon.types import Trajectory


@dataclass
class Interpolated:
    """Positions at the query times; ``ok`` False where outside the trajectory or across a gap."""

    positions: np.ndarray  # (N, 3) NaN where not ok
    ok: np.ndarray  # (N,) bool
    gap_s: np.ndarray  # (N,) spacing of the bracketing poses (inf outside)
    speed: np.ndarray  # (N,) m/s between the bracketing poses
    outside: int
    across_gap: int


def interpolate(traj: Trajectory, times_s: np.ndarray, *, max_gap_s: float = 0.5) -> Interpolated:
    """Linear interpolation of ``traj`` positions at ``times_s`` (UTC s, camera clock)."""
    t = np.asarray(times_s, dtype=float)
    tt = (traj.times_ns - traj.times_ns[0]).astype(np.float64) * 1e-9
    t0 = float(traj.times_ns[0]) * 1e-9
    q = t - t0
    n = len(q)
    pos = np.full((n, 3), np.nan)
    gap = np.full(n, np.inf)
    speed = np.zeros(n)
    if len(tt) == 0:
        return Interpolated(pos, np.zeros(n, bool), gap, speed, n, 0)
    inside = (q >= tt[0]) & (q <= tt[-1])
    j = np.clip(np.searchsorted(tt, q, side="right"), 1, max(1, len(tt) - 1))
    if len(tt) == 1:
        exact = inside
        pos[exact] = traj.positions[0]
        gap[exact] = 0.0
        return Interpolated(pos, exact, gap, speed, int((~inside).sum()), 0)
    a, b = j - 1, j
    dt = tt[b] - tt[a]
    w = np.where(dt > 0, (q - tt[a]) / np.where(dt > 0, dt, 1), 0.0)
    p = traj.positions[a] + (traj.positions[b] - traj.positions[a]) * w[:, None]
    gap = np.where(inside, dt, np.inf)
    speed = np.where(dt > 0, np.linalg.norm(traj.positions[b] - traj.positions[a], axis=1) / np.where(dt > 0, dt, 1), 0.0)
    ok = inside & (gap <= max_gap_s)
    pos[ok] = p[ok]
    return Interpolated(pos, ok, gap, speed, int((~inside).sum()), int((inside & ~ok).sum()))


def smoothed_speed(traj: Trajectory, times_s: np.ndarray, horizon_s: float = 1.0) -> np.ndarray:
    """Walking speed (m/s) around each time, over +-horizon (robust to frame jitter)."""
    t = np.asarray(times_s, dtype=float)
    a = interpolate(traj, t - horizon_s, max_gap_s=np.inf).positions
    b = interpolate(traj, t + horizon_s, max_gap_s=np.inf).positions
    v = np.linalg.norm(b - a, axis=1) / (2 * horizon_s)
    return np.where(np.isfinite(v), v, np.nan)
