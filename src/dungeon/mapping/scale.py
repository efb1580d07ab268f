"""The odometry's scale, measured with the depth: ARKit's distances are off by a percent or two, the LiDAR's are not.

Visual-inertial odometry drifts in scale as well as in yaw (Feigl et al., GRAPP 2020, measured
ARKit scale errors up to 14 cm/m in a hall). Loop closures cannot see a uniform scale error (a
scaled walk still meets itself at every revisit), so the corrected trajectory would keep it; the
depth can: for pairs of frames ``pair_dt_s`` apart, the reported rotation is kept and the
translation re-measured by point-to-plane ICP of the two depth images; each pair compares its
reported displacement with the measured one along the direction of travel, weighted by how
well the scene constrains that direction (walking down a bare corridor says little, a door
frame or a cabinet a lot). The robust mean over the walk is the scale factor of the reported
poses (one per ``block_s`` seconds when set).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dungeon.config import Config, setting
from dungeon.mapping.camera import arkit_to_open3d
from dungeon.mapping.rigid import invert


@dataclass(frozen=True)
class ScaleConfig(Config):
    """Measuring the odometry's scale error with depth frame pairs."""

    estimate: bool = setting(True, help="measure the odometry's scale with the depth and correct the poses")
    pair_dt_s: float = setting(1.5, help="time between the two frames of a pair (s)", gt=0)
    pair_every: int = setting(3, help="a pair starts at every this many cached frames", ge=1)
    max_pairs: int = setting(800, help="at most this many pairs, spread evenly over the walk (bounds the memory of "
                             "a long survey: ~0.4 MB a pair)", ge=1)
    min_move_m: float = setting(0.5, help="pairs that moved less than this tell little (m)", gt=0)
    pixel_step: int = setting(3, help="use every this many depth pixels", ge=1)
    max_range_m: float = setting(3.5, help="depth beyond this is too noisy for the scale (m)", gt=0)
    icp_distance_m: float = setting(0.15, help="ICP correspondence distance (m)", gt=0)
    icp_iterations: int = setting(12, help="Gauss-Newton iterations of the joint fit", ge=1)
    point_sigma_m: float = setting(0.02, help="noise of one point-to-plane residual (m)", gt=0)
    min_pairs: int = setting(15, help="fewer informative pairs: the scale is left alone", ge=1)
    max_error: float = setting(0.1, help="a scale error beyond this (share) is refused as implausible", gt=0, lt=1)
    huber: float = setting(2.0, help="pairs beyond this many sigmas are down-weighted", gt=0)


@dataclass(frozen=True)
class ScaleEstimate:
    """Scale of the reported poses (reported distance / true distance), and how well it is known."""

    scale: float = 1.0
    sigma: float = float("inf")
    pairs: int = 0
    applied: bool = False
    reason: str = ""
    per_pair: list = field(default_factory=list)  # (t_s, scale, weight) of the informative pairs

    def as_dict(self) -> dict:
        """JSON form for ``map_run.json`` (without the per-pair list)."""
        return {"scale": self.scale, "sigma": self.sigma, "pairs": self.pairs, "applied": self.applied,
                "reason": self.reason}


@dataclass(frozen=True)
class _Frame:
    """A depth frame as a grid of camera-frame points (OpenCV axes) with normals and a validity mask."""

    points: np.ndarray  # (h, w, 3)
    normals: np.ndarray  # (h, w, 3)
    valid: np.ndarray  # (h, w)
    k: np.ndarray  # intrinsics of the full-resolution image
    step: int


def frame_grid(depth: np.ndarray, k: np.ndarray, step: int, max_range: float) -> _Frame:
    """Camera-frame points of a depth image on its pixel grid, with normals from the grid's neighbours."""
    d = np.asarray(depth, np.float32)[::step, ::step].astype(float)
    v, u = np.mgrid[0:depth.shape[0]:step, 0:depth.shape[1]:step]
    p = np.stack([(u + 0.5 - k[0, 2]) / k[0, 0] * d, (v + 0.5 - k[1, 2]) / k[1, 1] * d, d], -1)
    du = np.zeros_like(p)
    dv = np.zeros_like(p)
    du[:, 1:-1] = p[:, 2:] - p[:, :-2]
    dv[1:-1] = p[2:] - p[:-2]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1)
    ok = (d > 0) & (d < max_range) & (norm > 1e-12)
    ok[:, [0, -1]] = False
    ok[[0, -1]] = False
    # neighbours on the same surface only (no normal across a depth edge)
    dd = np.zeros_like(d)
    dd[1:-1, 1:-1] = np.maximum(np.abs(d[2:, 1:-1] - d[:-2, 1:-1]), np.abs(d[1:-1, 2:] - d[1:-1, :-2]))
    ok &= dd < 0.1 * np.maximum(d, 0.5)
    n = np.where(ok[..., None], n / np.maximum(norm, 1e-12)[..., None], 0.0)
    n = np.where((np.einsum("hwi,hwi->hw", n, p) > 0)[..., None], -n, n)  # normals face the camera
    return _Frame(p, n, ok, np.asarray(k, float), step)


def _associate(fb: _Frame, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projective data association of points ``q`` (b's camera frame) with frame b: (index, target, normal)."""
    k, st = fb.k, fb.step
    z = q[:, 2]
    front = np.flatnonzero(z > 0.1)
    u = np.floor((q[front, 0] / z[front] * k[0, 0] + k[0, 2]) / st).astype(int)
    v = np.floor((q[front, 1] / z[front] * k[1, 1] + k[1, 2]) / st).astype(int)
    h_img, w_img = fb.valid.shape
    inside = (u >= 0) & (u < w_img) & (v >= 0) & (v < h_img)
    front, u, v = front[inside], u[inside], v[inside]
    ok = fb.valid[v, u]
    return front[ok], fb.points[v[ok], u[ok]], fb.normals[v[ok], u[ok]]


@dataclass
class _Pair:
    t_s: float
    rotated: np.ndarray  # frame a's points rotated into b's axes (reported rotation)
    t_rep: np.ndarray  # reported translation of b_from_a
    frame_b: _Frame


def _pair_terms(pair: _Pair, lam: float, cfg: ScaleConfig) -> tuple[float, float, int]:
    """Gradient and curvature of the point-to-plane cost in lambda (t = lambda * t_rep) for one pair.

    Frame a's points are projected into frame b's image and compared with the point seen there,
    so points out of b's view never pull (plain nearest neighbours shrink the motion).
    """
    q = pair.rotated + lam * pair.t_rep
    idx, tgt, n = _associate(pair.frame_b, q)
    res = np.einsum("ij,ij->i", n, q[idx] - tgt)
    close = np.abs(res) < cfg.icp_distance_m
    if close.sum() < 100:
        return 0.0, 0.0, 0
    res, n = res[close], n[close]
    jac = n @ pair.t_rep
    w = 1.0 / np.maximum(1.0, np.abs(res) / (2 * cfg.point_sigma_m))  # Huber-like on residuals
    return float((w * res * jac).sum()), float((w * jac * jac).sum()), int(close.sum())


def estimate_scale(cache: Any, trusted: np.ndarray, segment_of: np.ndarray, cfg: ScaleConfig) -> ScaleEstimate:
    """The scale of the cached frames' poses from depth frame pairs within trusted stretches.

    One factor for the whole walk, fitted jointly to every pair (Gauss-Newton on the
    point-to-plane residuals of all pairs: weakly constrained pairs weigh little by
    construction); the scatter of per-pair fits gives the uncertainty.
    """
    if not cfg.estimate:
        return ScaleEstimate(reason="off")
    t = np.asarray(cache.times_ns, np.int64)
    poses = np.asarray(cache.poses, float)
    span = int(cfg.pair_dt_s * 1e9)
    starts: list[tuple[int, int, np.ndarray]] = []
    for a in range(0, len(t), cfg.pair_every):
        b = int(np.searchsorted(t, t[a] + span))
        if b >= len(t) or not (trusted[a] and trusted[b]) or segment_of[a] != segment_of[b]:
            continue
        rel = invert(arkit_to_open3d(poses[b])) @ arkit_to_open3d(poses[a])  # b_from_a, reported
        if np.linalg.norm(rel[:3, 3]) < cfg.min_move_m:
            continue
        starts.append((a, b, rel))
    if len(starts) > cfg.max_pairs:  # evenly over the walk
        starts = [starts[k] for k in np.unique(np.linspace(0, len(starts) - 1, cfg.max_pairs).round().astype(int))]
    pairs: list[_Pair] = []
    with cache.depth() as depth:
        for a, b, rel in starts:
            fa = frame_grid(depth[a], cache.intrinsics[a], cfg.pixel_step, cfg.max_range_m)
            pts = fa.points[fa.valid]
            if len(pts) < 200:
                continue
            fb = frame_grid(depth[b], cache.intrinsics[b], cfg.pixel_step, cfg.max_range_m)
            pairs.append(_Pair(t[a] / 1e9, pts @ rel[:3, :3].T, rel[:3, 3].copy(), fb))
    if len(pairs) < cfg.min_pairs:
        return ScaleEstimate(pairs=len(pairs), reason=f"only {len(pairs)} depth pairs")
    lam = 1.0  # true displacement = lam * reported displacement, i.e. scale = 1 / lam
    for _ in range(cfg.icp_iterations):
        terms = [_pair_terms(p, lam, cfg) for p in pairs]
        g, h = sum(x[0] for x in terms), sum(x[1] for x in terms)
        if h <= 0:
            return ScaleEstimate(pairs=len(pairs), reason="the depth pairs do not constrain the distance walked")
        step = float(np.clip(-g / h, -0.05, 0.05))
        lam += step
        if abs(step) < 1e-5:
            break
    rows = []
    for p in pairs:
        g, h, n = _pair_terms(p, lam, cfg)
        if n and h > 0:
            rows.append((p.t_s, 1.0 / (lam - g / h), h / cfg.point_sigma_m ** 2))
    scale = 1.0 / lam
    if len(rows) < cfg.min_pairs:
        return ScaleEstimate(pairs=len(rows), reason=f"only {len(rows)} informative depth pairs", per_pair=rows)
    s_all = np.array([r[1] for r in rows])
    w_all = np.array([r[2] for r in rows])
    spread = float(np.median(np.abs(s_all - scale))) * 1.4826 + 1e-6
    keep = np.abs(s_all - scale) < 3 * cfg.huber * spread
    n_eff = float(w_all[keep].sum() ** 2 / max((w_all[keep] ** 2).sum(), 1e-30))
    sigma = spread / np.sqrt(max(n_eff, 1.0))
    if abs(scale - 1.0) > cfg.max_error:
        return ScaleEstimate(scale, sigma, len(rows), False, f"scale {scale:.3f} is beyond +-{cfg.max_error:g}", rows)
    return ScaleEstimate(scale, sigma, len(rows), True, "", rows)


def rescale(poses: np.ndarray, scale: float) -> np.ndarray:
    """Poses with every reported displacement divided by ``scale`` (the first pose stays put)."""
    out = np.array(poses, dtype=float, copy=True)
    p0 = out[0, :3, 3].copy()
    out[:, :3, 3] = p0 + (out[:, :3, 3] - p0) / scale
    return out
