"""Small synthetic scenes (wall segments -> sampled clouds, WiFi fingerprints) for alignment checks.

Only for development and tests of :mod:`dungeon.mapping.align` without the full simulator:
the simulator (:mod:`dungeon.simulate`) is the reference source of test data.
"""

from __future__ import annotations

import numpy as np

from dungeon.types import FingerprintTable


def asymmetric_walls() -> np.ndarray:
    """An L-shaped floor with rooms of different sizes (no rigid self-symmetry); (M, 4) segments."""
    w = [
        (0, 0, 30, 0), (30, 0, 30, 12), (30, 12, 12, 12), (12, 12, 12, 25), (12, 25, 0, 25), (0, 25, 0, 0),
        (0, 5, 8, 5), (10, 5, 22, 5), (24, 5, 30, 5),  # corridor wall with doors
        (8, 0, 8, 3), (17, 0, 17, 4), (20, 5, 20, 12),
        (0, 14, 5, 14), (7, 14, 12, 14), (6, 14, 6, 25),
    ]
    return np.asarray(w, float)


def symmetric_walls() -> np.ndarray:
    """A rectangular ring corridor with four identical rooms: 180-degree rotational symmetry."""
    w = [
        (0, 0, 40, 0), (40, 0, 40, 30), (40, 30, 0, 30), (0, 30, 0, 0),  # outer
        (3, 3, 37, 3), (37, 3, 37, 27), (37, 27, 3, 27), (3, 27, 3, 3),  # inner ring
        (10, 3, 10, 10), (30, 3, 30, 10), (10, 27, 10, 20), (30, 27, 30, 20),
        (3, 10, 8, 10), (37, 20, 32, 20), (3, 20, 8, 20), (37, 10, 32, 10),
    ]
    return np.asarray(w, float)


def sample_walls(
    walls: np.ndarray, *, height: float = 2.6, step: float = 0.05, floor_z: float = 0.0,
    noise: float = 0.01, rng: np.random.Generator | None = None, floor_step: float = 0.25,
) -> np.ndarray:
    """Points (N, 3) site frame on walls (floor to ``height``), the floor and the ceiling."""
    rng = rng or np.random.default_rng(0)
    pts = []
    zs = np.arange(0.0, height, step) + floor_z
    for x0, y0, x1, y1 in walls:
        n = max(2, int(np.hypot(x1 - x0, y1 - y0) / step))
        t = np.linspace(0, 1, n)
        xy = np.stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)], 1)
        g = np.repeat(xy, len(zs), 0)
        pts.append(np.column_stack([g, rng.uniform(floor_z, floor_z + height, len(g))]))
    lo = walls.reshape(-1, 2).min(0)
    hi = walls.reshape(-1, 2).max(0)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], floor_step), np.arange(lo[1], hi[1], floor_step))
    fl = np.column_stack([gx.ravel(), gy.ravel()])
    pts.append(np.column_stack([fl, np.full(len(fl), floor_z)]))
    pts.append(np.column_stack([fl, np.full(len(fl), floor_z + height)]))
    p = np.concatenate(pts)
    return p + rng.normal(scale=noise, size=p.shape)


def wifi_table(
    positions: np.ndarray, aps: np.ndarray, *, rng: np.random.Generator | None = None, sigma: float = 3.0,
    survey: int = 0,
) -> FingerprintTable:
    """Log-distance RSSI at ``positions`` (site frame) from APs (A, 3); below -95 dBm not heard."""
    rng = rng or np.random.default_rng(0)
    d = np.linalg.norm(positions[:, None, :] - aps[None, :, :], axis=2)
    rssi = -35.0 - 30.0 * np.log10(np.maximum(d, 0.5)) + rng.normal(scale=sigma, size=d.shape)
    rssi = np.where(rssi < -95, np.nan, np.clip(rssi, -120, 0)).astype(np.float32)
    n = len(positions)
    return FingerprintTable(
        bssids=[f"02:00:00:00:{i // 256:02x}:{i % 256:02x}" for i in range(len(aps))], rssi=rssi,
        positions=np.asarray(positions, float), floors=np.zeros(n, np.int64), buildings=np.zeros(n, np.int64),
        times=np.arange(n, dtype=float), ids=np.arange(n), survey_ids=np.full(n, survey, np.int64),
    )


def walk_positions(walls: np.ndarray, n: int, rng: np.random.Generator, z: float = 1.2) -> np.ndarray:
    """Random positions inside the walls' bounding box, away from the walls (0.5 m)."""
    from dungeon.mapping.floorplan import segment_distance

    lo = walls.reshape(-1, 2).min(0)
    hi = walls.reshape(-1, 2).max(0)
    out = np.zeros((0, 2))
    while len(out) < n:
        c = rng.uniform(lo, hi, size=(4 * n, 2))
        out = np.concatenate([out, c[segment_distance(c, walls) > 0.5]])
    return np.column_stack([out[:n], np.full(n, z)])
