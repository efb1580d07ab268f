"""Loop candidates: fragment pairs whose reported camera tracks pass close to each other.

Candidates from fragment centroids miss most overlapping pairs (long fragments all have
central centroids); candidates from the reported tracks passing within ``loop_radius_m``
find them (DESIGN.md, measured on the prototype). Pairs closer in time than ``min_loop_gap_s``
are the odometry chain, not loops; each fragment keeps its best ``max_loops_per_fragment``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dungeon.config import Config, setting


@dataclass(frozen=True)
class LoopConfig(Config):
    """Which fragment pairs are tried as loop closures."""

    loop_radius_m: float = setting(3.0, help="loop candidates: reported tracks passing within this (m)", gt=0)
    min_loop_gap_s: float = setting(30.0, help="fragments closer in time than this are not loops (s)", ge=0)
    max_loops_per_fragment: int = setting(4, help="best candidates kept per fragment", ge=1)
    min_track_points: int = setting(5, help="track points of one fragment near the other's track, at least", ge=1)


def loop_candidates(tracks: list[np.ndarray], spans_s: list[tuple[float, float]],
                    cfg: LoopConfig) -> list[tuple[int, int, int]]:
    """(i, j, score) for fragments apart in time whose reported tracks pass within the radius.

    ``spans_s`` are the windows' (start, end) times; the score is the number of track points of
    ``j`` near ``i``'s track.
    """
    from scipy.spatial import cKDTree

    trees = [cKDTree(t) if len(t) else None for t in tracks]
    # tracks whose bounding boxes lie further apart than the radius cannot pass within it (skips
    # the query for most of a long survey's pairs, which otherwise grow with the square of its length)
    lo = np.array([np.min(t, axis=0) if len(t) else np.full(3, np.inf) for t in tracks]).reshape(-1, 3)
    hi = np.array([np.max(t, axis=0) if len(t) else np.full(3, -np.inf) for t in tracks]).reshape(-1, 3)
    cands = []
    for i in range(len(tracks)):
        if trees[i] is None:
            continue
        near = np.all((lo[i] - cfg.loop_radius_m <= hi) & (lo <= hi[i] + cfg.loop_radius_m), axis=1)
        for j in range(i + 1, len(tracks)):
            if spans_s[j][0] - spans_s[i][1] < cfg.min_loop_gap_s or not len(tracks[j]) or not near[j]:
                continue
            d, _ = trees[i].query(tracks[j], distance_upper_bound=cfg.loop_radius_m)
            score = int(np.isfinite(d).sum())
            if score >= cfg.min_track_points:
                cands.append((i, j, score))
    cands.sort(key=lambda c: -c[2])
    used: dict[int, int] = {}
    out = []
    for i, j, s in cands:
        if used.get(i, 0) >= cfg.max_loops_per_fragment or used.get(j, 0) >= cfg.max_loops_per_fragment:
            continue
        used[i] = used.get(i, 0) + 1
        used[j] = used.get(j, 0) + 1
        out.append((i, j, s))
    return sorted(out)
