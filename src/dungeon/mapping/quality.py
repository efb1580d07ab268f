"""How well a trajectory fits its own depth: the local thickness of the walls it builds.

Depth frames projected with good poses put a wall's points on one thin sheet; pose errors between
frames spread it. :func:`wall_thickness` measures that spread on the points of the walls (a band
above the floor, ARKit frame, y up): around sampled points, the neighbours within ``radius`` are
fitted with a plane by PCA, patches that are vertical planes count as wall, and each patch's
thickness is the standard deviation of its points across the plane (the root of the smallest
eigenvalue). :func:`frames_cloud` builds the points from depth frames and any poses, so the same
measure compares an app's own poses with corrected ones.

Protocol of the figures quoted for the real 3D Scanner App walk: confidence 2, depth 0.2-4.5 m,
every 2nd frame, band 0.5-1.8 m above the floor, radius 0.25 m.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Iterable

import numpy as np

from dungeon.config import Config, setting
from dungeon.errors import InputError
from dungeon.mapping.camera import ARKIT_TO_CV
from dungeon.mapping.quickcloud import backproject
from dungeon.mapping.rigid import invert


@dataclass(frozen=True)
class QualityConfig(Config):
    """The wall-thickness measure (the map's self-consistency diagnostic)."""

    band_low_m: float = setting(0.5, help="wall band: from this height above the floor (m)", ge=0)
    band_high_m: float = setting(1.8, help="wall band: up to this height above the floor (m)", gt=0)
    radius_m: float = setting(0.25, help="neighbourhood radius of one wall patch (m)", gt=0)
    queries: int = setting(3000, help="wall patches sampled", ge=10)
    max_points: int = setting(300_000, help="band points kept (a seeded random subset beyond)", ge=1000)
    min_depth_m: float = setting(0.2, help="depth nearer than this is not used (m)", ge=0)
    max_depth_m: float = setting(4.5, help="depth farther than this is not used (m)", gt=0)
    max_frames: int = setting(200, help="frames projected at most (evenly spaced beyond)", ge=2)


@dataclass(frozen=True)
class WallThickness:
    """The walls' local thickness: median and 90th percentile over the wall patches (metres)."""

    median_m: float
    p90_m: float
    patches: int
    floor_y_m: float
    points: int

    def as_dict(self) -> dict:
        """Plain-JSON form."""
        return asdict(self)


def floor_height(y: np.ndarray, bin_m: float = 0.02) -> float:
    """The floor's height (ARKit y): the fullest 2 cm bin among the lowest 30 % of the points."""
    y = np.asarray(y, float)
    if len(y) == 0:
        raise InputError("no points: no floor", field="points")
    edges = np.arange(y.min(), y.max() + 2 * bin_m, bin_m)
    hist, edges = np.histogram(y, bins=edges)
    low = edges[:-1] <= np.percentile(y, 30)
    return float(edges[int(np.argmax(np.where(low, hist, -1)))] + bin_m / 2)


def _hash(ids: np.ndarray, salt: int) -> np.ndarray:
    """A fixed pseudo-random number in [0, 1) for each point id (the same point, the same number)."""
    x = (np.asarray(ids, np.uint64) + np.uint64(salt)) * np.uint64(0x9E3779B97F4A7C15)
    x ^= x >> np.uint64(29)
    x *= np.uint64(0xBF58476D1CE4E5B9)
    x ^= x >> np.uint64(32)
    return (x >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def wall_thickness(points_arkit: np.ndarray, cfg: QualityConfig | None = None, *, ids: np.ndarray | None = None,
                   seed: int = 0, floor_y: float | None = None) -> WallThickness:
    """Local wall thickness of an ARKit-frame cloud (M, 3), y up (see the module doc).

    ``ids`` (M,) name each point (e.g. frame and pixel, as :func:`frames_cloud` gives them): the
    points kept and the patches sampled are then chosen by id, so two sets of poses of the same
    frames are measured on the same pixels.
    """
    from scipy.spatial import cKDTree

    with np.errstate(over="ignore"):
        return _wall_thickness(np.asarray(points_arkit, float), cfg or QualityConfig(), ids, seed, floor_y, cKDTree)


def _wall_thickness(pts: np.ndarray, cfg: QualityConfig, ids: np.ndarray | None, seed: int, floor_y: float | None,
                    kdtree: Any) -> WallThickness:
    floor = floor_height(pts[:, 1]) if floor_y is None else float(floor_y)
    inside = (pts[:, 1] > floor + cfg.band_low_m) & (pts[:, 1] < floor + cfg.band_high_m)
    band = pts[inside]
    name = (np.arange(len(pts)) if ids is None else np.asarray(ids))[inside]
    key = _hash(name, seed)
    if len(band) > cfg.max_points:
        keep = key <= np.partition(key, cfg.max_points - 1)[cfg.max_points - 1]
        band, name = band[keep], name[keep]
    if len(band) < 100:
        raise InputError(f"only {len(band)} points {cfg.band_low_m:g}-{cfg.band_high_m:g} m above the floor: "
                         "no walls to measure", field="points")
    tree = kdtree(band)
    order = np.argsort(_hash(name, seed + 7919), kind="stable")
    q = band[order[:min(cfg.queries, len(band))]]
    out = []
    for idx in tree.query_ball_point(q, cfg.radius_m):
        if len(idx) < 20:
            continue
        nb = band[idx]
        nb = nb - nb.mean(0)
        w, v = np.linalg.eigh(nb.T @ nb / len(nb))
        if abs(v[1, 0]) > 0.3:  # the patch's normal is not horizontal: not a wall
            continue
        out.append(np.sqrt(max(w[0], 0.0)))
    if not out:
        raise InputError("no vertical wall patch in the band: no thickness", field="points")
    th = np.asarray(out)
    return WallThickness(float(np.median(th)), float(np.percentile(th, 90)), len(th), floor, int(len(band)))


def frames_cloud(frames: Iterable[tuple[int, np.ndarray, np.ndarray | None]], intrinsics: np.ndarray,
                 poses: np.ndarray, cfg: QualityConfig | None = None, min_confidence: int = 2
                 ) -> tuple[np.ndarray, np.ndarray]:
    """ARKit-frame points (M, 3) of ``(index, depth m, confidence)`` frames projected with ``poses[index]``,
    and each point's id (frame index x pixels + pixel).

    Pixels below ``min_confidence`` (when the frame has a confidence map) or outside the depth
    range are left out; ``intrinsics`` (N, 3, 3) and ``poses`` (N, 4, 4) are indexed like the frames.
    """
    cfg = cfg or QualityConfig()
    parts, ids = [], []
    for i, depth, conf in frames:
        d = np.asarray(depth, np.float32)
        mask = np.isfinite(d) & (d >= cfg.min_depth_m) & (d <= cfg.max_depth_m)
        if conf is not None:
            mask &= np.asarray(conf) >= min_confidence
        parts.append(backproject(d, np.asarray(intrinsics[i], float), np.asarray(poses[i], float), mask))
        ids.append(int(i) * d.size + np.flatnonzero(mask.ravel()))
    if not parts:
        raise InputError("no depth frames to project", field="frames")
    return np.concatenate(parts), np.concatenate(ids)


def recording_wall_thickness(source: Any, poses: np.ndarray | None = None, *, stride: int = 2,
                             cfg: QualityConfig | None = None) -> WallThickness:
    """Wall thickness of a LiDAR recording's confident depth (every ``stride``-th frame) with ``poses``
    (default: the recording's own)."""
    t = np.asarray(source.camera_to_world if poses is None else poses, float)
    if len(t) != len(source.times_ns):
        raise InputError(f"{len(t)} poses for {len(source.times_ns)} frames: expected one a frame", field="poses")
    pts, ids = frames_cloud(source.iter_frames(stride=stride), source.intrinsics_depth_per_frame, t, cfg)
    return wall_thickness(pts, cfg, ids=ids)


@dataclass(frozen=True)
class MapQuality:
    """A map's self-consistency: wall thickness of its frame cache with the app's and the corrected poses."""

    reported: WallThickness | None
    corrected: WallThickness | None
    frames: int
    why_not: str = ""  # why there is no figure (no walls in the band...)


def map_quality(cache: Any, poses: dict[str, np.ndarray], cfg: QualityConfig | None = None) -> MapQuality:
    """The wall thickness of a map's frame cache (filtered depth) under the ``reported`` and
    ``corrected`` poses (cache rows); the same frames, pixels and patch samples for both."""
    cfg = cfg or QualityConfig()
    rows = np.arange(len(cache.indices))
    if len(rows) > cfg.max_frames:
        rows = np.unique(np.linspace(0, len(rows) - 1, cfg.max_frames).round().astype(int))
    with cache.depth() as depth:
        frames = [(int(r), np.asarray(depth[r], np.float32), None) for r in rows]
    out: dict[str, WallThickness] = {}
    try:
        for name in ("reported", "corrected"):
            pts, ids = frames_cloud(frames, cache.intrinsics, poses[name], cfg)
            out[name] = wall_thickness(pts, cfg, ids=ids, floor_y=out["reported"].floor_y_m if out else None)
    except InputError as exc:
        return MapQuality(None, None, len(rows), exc.message)
    return MapQuality(out["reported"], out["corrected"], len(rows))


def off_axis_deg(plan: Any) -> float | None:
    """:func:`plan_axis_deg` of a :class:`~dungeon.mapping.floorplan.FloorPlan` (None: no walls drawn)."""
    try:
        return round(plan_axis_deg(plan.image(decorate=False)), 3)
    except InputError:
        return None


def plan_axis_deg(image: np.ndarray, wall_below: int = 64) -> float:
    """How far a floor plan's walls lie from its image axes (degrees, absolute, modulo 90).

    ``image``: the plan's grey levels without decorations (``FloorPlan.image(decorate=False)``);
    the wall pixels (below ``wall_below``) are searched for their dominant direction without the
    plan maker's snapping to 0.
    """
    from dungeon.mapping.floorplan import wall_direction_deg

    rows, cols = np.nonzero(np.asarray(image) < wall_below)
    if len(rows) < 10:
        raise InputError("the floor plan has no wall pixels", field="floorplan")
    return abs(wall_direction_deg(np.stack([cols, -rows], 1).astype(float), bin_m=1.0, snap_deg=0.0))


@dataclass(frozen=True)
class DepthConsistency:
    """How a LiDAR recording's confident depth agrees between nearby frames, and how much of it is confident."""

    reprojection_median_m: float  # |depth seen in frame b - frame a's point projected into b|
    reprojection_p90_m: float
    baseline_median_m: float  # distance between the two cameras of a pair
    pairs: int
    confident_share_p5: float  # share of a frame's pixels at confidence 2 (5th, 50th, 95th percentile)
    confident_share_median: float
    confident_share_p95: float

    def as_dict(self) -> dict:
        """Plain-JSON form."""
        return asdict(self)


def depth_consistency(source: Any, *, pairs: int = 60, min_baseline_m: float = 0.15,
                      cfg: QualityConfig | None = None) -> DepthConsistency:
    """Frame-to-frame reprojection error of confident depth (confidence 2, ``min_depth_m``-``max_depth_m``).

    Up to ``pairs`` frames a, evenly spaced; each paired with the first later frame b whose camera
    is at least ``min_baseline_m`` away. a's confident pixels are projected into b with both poses;
    where b also has confident depth at that pixel, the error is the difference of the depths.
    Confidence coverage is taken over every frame a.
    """
    cfg = cfg or QualityConfig()
    poses = np.asarray(source.camera_to_world, float)
    pos = poses[:, :3, 3]
    n = len(poses)
    firsts = np.unique(np.linspace(0, n - 2, min(pairs, n - 1)).round().astype(int))
    partner = {}
    for a in firsts:
        far = np.flatnonzero(np.linalg.norm(pos[a + 1:] - pos[a], axis=1) >= min_baseline_m)
        if len(far):
            partner[int(a)] = int(a + 1 + far[0])
    need = set(partner) | set(partner.values()) | {int(a) for a in firsts}
    frames = {i: (d, c) for i, d, c in source.iter_frames() if i in need}
    errors, baselines, shares = [], [], []
    k_all = np.asarray(source.intrinsics_depth_per_frame, float)

    def confident(i: int) -> np.ndarray:
        d, c = frames[i]
        ok = np.isfinite(d) & (d >= cfg.min_depth_m) & (d <= cfg.max_depth_m)
        return ok & (np.asarray(c) >= 2) if c is not None else ok

    for a in firsts:
        if int(a) in frames and frames[int(a)][1] is not None:
            shares.append(float((np.asarray(frames[int(a)][1]) >= 2).mean()))
    for a, b in partner.items():
        if a not in frames or b not in frames:
            continue
        pts = backproject(frames[a][0], k_all[a], poses[a], confident(a))
        cam_b = invert(poses[b] @ ARKIT_TO_CV)
        pc = pts @ cam_b[:3, :3].T + cam_b[:3, 3]
        z = pc[:, 2]
        front = z > 0.05
        kb = k_all[b]
        u = np.rint(kb[0, 0] * pc[front, 0] / z[front] + kb[0, 2]).astype(int)
        v = np.rint(kb[1, 1] * pc[front, 1] / z[front] + kb[1, 2]).astype(int)
        h, w = frames[b][0].shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        u, v, zp = u[inside], v[inside], z[front][inside]
        ok_b = confident(b)[v, u]
        if ok_b.sum() < 100:
            continue
        errors.append(np.abs(frames[b][0][v[ok_b], u[ok_b]] - zp[ok_b]))
        baselines.append(float(np.linalg.norm(pos[b] - pos[a])))
    if not errors:
        raise InputError("no pair of frames shares confident depth", field="frames")
    e = np.concatenate(errors)
    sh = np.asarray(shares) if shares else np.full(1, np.nan)
    return DepthConsistency(float(np.median(e)), float(np.percentile(e, 90)), float(np.median(baselines)),
                            len(errors), float(np.percentile(sh, 5)), float(np.median(sh)), float(np.percentile(sh, 95)))
