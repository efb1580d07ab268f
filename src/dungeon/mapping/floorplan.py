"""Floor plans from a point cloud: a height band above each floor, rasterized to a PNG that reads as a plan.

Decisions (documented here because the service, the reports and the alignment rely on them):

- Input points are in the **ARKit frame** by default (y up, gravity = ARKit's y axis), as written
  by the mapping stage; ``frame="site"`` takes site-frame points (z up) instead, and an optional
  4x4 ``transform`` (own -> site) is applied after the conversion to z up.
- **Plan frame**: the site frame (x, y) turned about its origin by ``-rotation_deg`` so that the
  dominant wall direction (:func:`wall_direction_deg`, in (-45, 45] degrees) runs along the image
  axes. Plan metres are what figures and health areas use; every position stored or served stays
  in the site frame, and the rotation lives only in the world-to-pixel transform, so the map page,
  the API's ``pixel`` and the reports agree by construction.
- Floors: a histogram of point heights has one strong peak per horizontal surface (floors,
  ceilings, large table tops). A peak is floor-like when points rise right above it and not right
  below it (a ceiling is the reverse: walls below, the slab above). Floors are the floor-like
  peaks at least ``min_storey_m`` apart whose band holds wall points.
- Raster: ``px_per_m`` pixels a metre. A pixel is a wall when at least ``min_points`` band points
  fall in it; gaps up to ``gap_m`` along a wall (rows or columns of the turned plan) are closed,
  doors (0.8 m and wider) stay open. The world-to-pixel transform is a 2x3 affine ``A`` with
  ``[col, row] = A @ [x, y, 1]`` in continuous pixel coordinates (pixel ``(c, r)`` covers
  ``[c, c+1) x [r, r+1)``); plan x grows to the right and plan y up the image (rows count down):
  ``A[:, :2] = px_per_m * [[cos t, sin t], [sin t, -cos t]]`` for ``t = rotation_deg``.
- PNG: 8-bit greyscale, walls black (0); the floor the LiDAR saw a light grey (240), a grid of
  plan metres (every 1, 5 or 10 m by size, :func:`grid_step`), a scale bar and the site axes (x,
  y arrows) drawn in greys >= 96 on white, so walls decode as ``pixel < 64``.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from dungeon.errors import InputError, NotFoundError
from dungeon.planframe import as_affine, pixel_to_plan, plan_extent, plan_transform, rotation_of, scale_of, site_to_plan
from dungeon.types import arkit_to_site

if TYPE_CHECKING:  # pragma: no cover
    from dungeon.fingerprints.store import SiteStore

#: a dominant wall direction closer than this to the site axes leaves the plan unturned (degrees)
MIN_TURN_DEG = 0.25
#: greys of the PNG (walls decode as < WALL_BELOW)
WALL, SEEN, GRID, INK, WALL_BELOW = 0, 240, 218, 96, 64


@dataclass
class FloorPlan:
    """One floor's occupancy raster and how site coordinates map onto it."""

    occupancy: np.ndarray  # (H, W) bool, True = wall
    world_to_pixel: np.ndarray  # (2, 3): [col, row] = A @ [x, y, 1]
    px_per_m: float
    floor: int = 0
    level_z: float = 0.0  # height of this floor's surface in the site frame
    band: tuple[float, float] = (0.3, 1.8)
    meta: dict = field(default_factory=dict)
    seen: np.ndarray | None = None  # (H, W) bool: floor surface the LiDAR saw (drawn light grey)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return tuple(self.occupancy.shape)  # type: ignore[return-value]

    @property
    def rotation_deg(self) -> float:
        """How far the site frame is turned to draw the plan (degrees, counter-clockwise)."""
        return rotation_of(self.world_to_pixel)

    def to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """Site (x, y) (N, 2) -> continuous pixel (col, row) (N, 2)."""
        p = np.atleast_2d(np.asarray(xy, float))[:, :2]
        return p @ self.world_to_pixel[:, :2].T + self.world_to_pixel[:, 2]

    def to_world(self, colrow: np.ndarray) -> np.ndarray:
        """Continuous pixel (col, row) (N, 2) -> site (x, y) (N, 2)."""
        a = self.world_to_pixel[:, :2]
        q = np.atleast_2d(np.asarray(colrow, float)) - self.world_to_pixel[:, 2]
        return q @ np.linalg.inv(a).T

    def to_plan(self, xy: np.ndarray) -> np.ndarray:
        """Site (x, y) (N, 2) -> plan metres (N, 2) (the site frame turned by ``-rotation_deg``)."""
        return pixel_to_plan(self.world_to_pixel, self.to_pixel(xy))

    def extent_m(self) -> tuple[float, float, float, float]:
        """(left, right, bottom, top) of the image in plan metres (matplotlib ``imshow`` extent)."""
        return plan_extent(self.world_to_pixel, self.shape[1], self.shape[0])

    def image(self, decorate: bool = True) -> np.ndarray:
        """The greyscale picture: walls 0 on white; with ``decorate`` the seen floor, grid, scale bar, axes."""
        h, w = self.shape
        img = np.full((h, w), 255, np.uint8)
        if decorate:
            if self.seen is not None:
                img[self.seen] = SEEN
            img = _decorate(img, self.world_to_pixel, self.occupancy)
        img[self.occupancy] = WALL
        return img

    def to_png(self, decorate: bool = True) -> bytes:
        """The plan as PNG bytes."""
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(self.image(decorate), mode="L").save(buf, format="PNG", optimize=True)
        return buf.getvalue()

    def asset_meta(self) -> dict:
        """What the site stores beside the PNG (the service draws positions with it)."""
        return {
            "world_to_pixel": self.world_to_pixel.tolist(),
            "px_per_m": float(self.px_per_m),
            "rotation_deg": round(self.rotation_deg, 4),
            "floor": int(self.floor),
            "level_z": float(self.level_z),
            "band": [float(self.band[0]), float(self.band[1])],
            "width": int(self.shape[1]),
            "height": int(self.shape[0]),
            "frame": "site",
            "pixel_convention": "[col,row] = A @ [x,y,1]; pixel (c,r) covers [c,c+1)x[r,r+1); rows grow as plan y "
                                "falls; plan = site turned by -rotation_deg; walls are pixels < 64",
            **self.meta,
        }


# -- the plan ---------------------------------------------------------------------------------
def wall_direction_deg(xy: np.ndarray, bin_m: float = 0.1, max_points: int = 60_000,
                       snap_deg: float | None = None) -> float:
    """Dominant wall direction of wall points (N, 2), in (-45, 45] degrees (modulo 90).

    Turned by minus this angle, walls line up with the axes: the 1-D histograms of x and y are
    then as peaked as they get (the sum of squared counts is largest). 1-degree search, then
    0.05-degree refinement (the middle of the flat top); within ``snap_deg`` (default ``MIN_TURN_DEG``)
    of 0 it is 0.
    """
    p = np.asarray(xy, float)[:, :2]
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < 10:
        return 0.0
    if len(p) > max_points:
        p = p[np.random.default_rng(0).choice(len(p), max_points, replace=False)]
    p = p - p.mean(axis=0)

    def peakiness(deg: float) -> float:
        q = site_to_plan(p, deg)
        total = 0.0
        for k in range(2):
            h = np.bincount(np.floor((q[:, k] - q[:, k].min()) / bin_m).astype(np.int64)).astype(float)
            total += float(h @ h)
        return total

    coarse = np.arange(-44.0, 46.0, 1.0)
    best = float(coarse[int(np.argmax([peakiness(a) for a in coarse]))])
    fine = best + np.arange(-1.0, 1.0001, 0.05)
    score = np.convolve([peakiness(a) for a in fine], np.ones(5) / 5.0, mode="same")  # flat-topped near the best
    best = float(fine[2 + int(np.argmax(score[2:-2]))])
    if abs(best) < (MIN_TURN_DEG if snap_deg is None else snap_deg):
        return 0.0
    best = best % 90.0
    return round(best - 90.0 if best > 45.0 else best, 3)


def close_gaps(occupancy: np.ndarray, gap_px: int) -> np.ndarray:
    """Walls with gaps up to ``gap_px`` pixels along rows or columns filled (doors wider stay open)."""
    from scipy import ndimage

    occ = np.asarray(occupancy, bool)
    if gap_px < 1 or not occ.any():
        return occ.copy()
    n = int(gap_px) + 1
    pad = np.pad(occ, n)
    rows = ndimage.binary_closing(pad, structure=np.ones((1, n), bool))
    cols = ndimage.binary_closing(pad, structure=np.ones((n, 1), bool))
    return (pad | rows | cols)[n:-n, n:-n]


def nice_length(span_m: float) -> float:
    """A round scale-bar length (1, 2, 5 x 10^k m) of about a fifth of ``span_m``."""
    target = max(span_m / 5.0, 1e-3)
    base = 10.0 ** math.floor(math.log10(target))
    return float(max(m * base for m in (1.0, 2.0, 5.0) if m * base <= target))


def grid_step(span_m: float) -> float:
    """Metres between grid lines: 1 m on a small plan, 5 m on a building, 10 m beyond 150 m."""
    return 1.0 if span_m < 25.0 else 5.0 if span_m < 150.0 else 10.0


def _decorate(img: np.ndarray, world_to_pixel: np.ndarray, occupancy: np.ndarray) -> np.ndarray:
    """A metre grid (5 m darker), a scale bar and the site's x/y axes on ``img`` (greys >= INK)."""
    from PIL import Image, ImageDraw, ImageFont

    h, w = img.shape
    k = scale_of(world_to_pixel)
    left, right, bottom, top = plan_extent(world_to_pixel, w, h)
    a = np.asarray(world_to_pixel, float)
    step = grid_step(max(right - left, top - bottom))
    for m in np.arange(math.ceil(left / step) * step, right, step):
        c = int(math.floor(k * m + a[0, 2]))
        if 0 <= c < w:
            img[:, c] = np.minimum(img[:, c], GRID)
    for m in np.arange(math.ceil(bottom / step) * step, top, step):
        r = int(math.floor(a[1, 2] - k * m))
        if 0 <= r < h:
            img[r] = np.minimum(img[r], GRID)
    pil = Image.fromarray(img, mode="L")
    draw = ImageDraw.Draw(pil)
    size = int(np.clip(min(w, h) / 40, 10, 18))
    font = ImageFont.load_default(size=size)
    length = nice_length((right - left))
    bar = length * k
    box = (int(bar + 6 * size), int(5 * size))
    x0, y0 = _emptiest_corner(occupancy, box)
    # scale bar: a bar with end ticks, the length above it
    yb = y0 + box[1] - size
    xb = x0 + size
    draw.rectangle([xb, yb - 2, xb + bar, yb + 2], fill=INK)
    for xt in (xb, xb + bar):
        draw.line([(xt, yb - 6), (xt, yb + 6)], fill=INK, width=2)
    draw.text((xb, yb - 8 - size), f"{length:g} m", fill=INK, font=font)
    # the site axes: where the site frame's x and y point on this (turned) plan
    cx, cy = xb + bar + 3.5 * size, yb - 0.5 * size
    arm = 2.0 * size
    for name, vec in (("x", (1.0, 0.0)), ("y", (0.0, 1.0))):
        d = a[:, :2] @ np.asarray(vec)
        d = d / np.linalg.norm(d) * arm
        tip = (cx + d[0], cy + d[1])
        draw.line([(cx, cy), tip], fill=INK, width=2)
        draw.text((tip[0] + 0.2 * d[0] - size / 4, tip[1] + 0.2 * d[1] - size / 2), name, fill=INK, font=font)
    return np.maximum(np.asarray(pil, np.uint8), INK)


def _emptiest_corner(occupancy: np.ndarray, box: tuple[int, int]) -> tuple[int, int]:
    """Top-left pixel of the image corner (``box`` = width, height) holding the fewest walls."""
    h, w = occupancy.shape
    bw, bh = min(box[0], w), min(box[1], h)
    corners = [(0, h - bh), (w - bw, h - bh), (0, 0), (w - bw, 0)]  # bottom-left first
    counts = [int(occupancy[y:y + bh, x:x + bw].sum()) for x, y in corners]
    return corners[int(np.argmin(counts))]


def to_site_points(points: np.ndarray, frame: str = "arkit", transform: np.ndarray | None = None) -> np.ndarray:
    """Points (N, 3) in ``frame`` ('arkit' y up or 'site' z up) -> site frame, then ``transform``."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"points must be an (N, 3) array, got shape {p.shape}", field="points")
    if frame == "arkit":
        p = arkit_to_site(p)
    elif frame != "site":
        raise InputError(f"unknown frame {frame!r}: expected 'arkit' or 'site'", field="frame")
    if transform is not None:
        t = np.asarray(transform, float)
        p = p @ t[:3, :3].T + t[:3, 3]
    return p


def floor_levels(
    z: np.ndarray,
    *,
    bin_m: float = 0.05,
    slab_m: float = 0.5,  # thinnest floor slab expected
    min_storey_m: float = 2.2,
    band: tuple[float, float] = (0.3, 1.8),
    min_peak_frac: float = 0.15,
    min_band_frac: float = 0.2,
) -> list[float]:
    """Heights of the floors (site z) seen in a cloud, lowest first."""
    z = np.asarray(z, float)
    z = z[np.isfinite(z)]
    if z.size == 0:
        return []
    lo, hi = float(z.min()), float(z.max())
    nb = max(1, int(np.ceil((hi - lo) / bin_m)) + 1)
    hist, edges = np.histogram(z, bins=nb, range=(lo, lo + nb * bin_m))
    centres = 0.5 * (edges[:-1] + edges[1:])
    h = np.convolve(hist, np.ones(3) / 3.0, mode="same")
    # a surface peak stands well above the wall background (walls spread evenly over heights)
    floor_h = max(min_peak_frac * h.max(), 3.0 * float(np.median(h[h > 0])))
    peak = (h >= np.roll(h, 1)) & (h >= np.roll(h, -1)) & (h >= floor_h) & (h > 0)
    cand = centres[peak]
    if cand.size == 0:
        return [lo]
    def count(a: float, b: float) -> int:
        return int(np.count_nonzero((z >= a) & (z <= b)))

    # a floor has walls rising right above it and nothing right below (the slab); a ceiling the reverse
    near = max(slab_m / 2.0, 0.3)
    floorlike = [float(c) for c in cand if count(c + 0.1, c + 0.1 + near) > 1.5 * count(c - 0.1 - near, c - 0.1)]
    if not floorlike:
        return [float(cand[0])]
    levels = [floorlike[0]]
    ref = count(levels[0] + band[0], levels[0] + band[1])
    for c in floorlike[1:]:
        if c - levels[-1] >= min_storey_m and count(c + band[0], c + band[1]) >= min_band_frac * max(ref, 1):
            levels.append(c)
    return levels


def floorplan_from_cloud(
    points: np.ndarray,
    px_per_m: float = 10.0,
    band: tuple[float, float] = (0.3, 1.8),
    *,
    frame: str = "arkit",
    transform: np.ndarray | None = None,
    margin_m: float = 1.0,
    min_points: int = 2,
    levels: Sequence[float] | None = None,
    bounds: tuple[float, float, float, float] | None = None,
    rotation_deg: float | None = None,
    gap_m: float = 0.5,
) -> list[FloorPlan]:
    """One floor plan per floor found in ``points`` (a height band above each floor, rasterized).

    ``rotation_deg`` None turns the plan so the dominant wall direction of all floors is
    axis-aligned (0 keeps the site axes); ``bounds`` (xmin, ymin, xmax, ymax) are plan metres.
    """
    if isinstance(px_per_m, bool) or not isinstance(px_per_m, (int, float, np.number)) or px_per_m <= 0:
        raise InputError(f"px_per_m must be positive, got {px_per_m}", field="px_per_m")
    if not band[0] < band[1]:
        raise InputError(f"band must be (low, high) with low < high, got {band}", field="band")
    if gap_m < 0:
        raise InputError(f"gap_m must be >= 0, got {gap_m}", field="gap_m")
    p = to_site_points(points, frame, transform)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        raise InputError("the cloud has no finite points", field="points")
    lv = list(levels) if levels is not None else floor_levels(p[:, 2], band=band)
    in_band = [(p[:, 2] >= level + band[0]) & (p[:, 2] <= level + band[1]) for level in lv]
    if rotation_deg is None:
        walls = np.any(in_band, axis=0) if in_band else np.ones(len(p), bool)
        rotation_deg = wall_direction_deg(p[walls, :2])
    q = site_to_plan(p[:, :2], rotation_deg)
    if bounds is None:
        lo, hi = q.min(axis=0) - margin_m, q.max(axis=0) + margin_m
    else:
        lo, hi = np.array(bounds[:2], float), np.array(bounds[2:], float)
    s = float(px_per_m)
    w = max(1, int(np.ceil((hi[0] - lo[0]) * s)))
    hgt = max(1, int(np.ceil((hi[1] - lo[1]) * s)))
    a = plan_transform(rotation_deg, s, lo, hi)
    plans = []
    for i, (level, sel) in enumerate(zip(lv, in_band)):
        counts = _counts(p[sel, :2], a, (hgt, w))
        seen = _counts(p[np.abs(p[:, 2] - level) <= 0.1, :2], a, (hgt, w)) > 0
        plans.append(
            FloorPlan(
                occupancy=close_gaps(counts >= min_points, int(round(gap_m * s))), world_to_pixel=a.copy(),
                px_per_m=s, floor=i, level_z=float(level), band=(float(band[0]), float(band[1])),
                meta={"points": int(counts.sum()), "gap_m": float(gap_m)}, seen=_fill_seen(seen, s),
            )
        )
    return plans


def _counts(xy: np.ndarray, a: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """How many of the site points ``xy`` fall in each pixel of a plan with transform ``a``."""
    h, w = shape
    cr = np.floor(np.asarray(xy, float).reshape(-1, 2) @ a[:, :2].T + a[:, 2]).astype(np.int64)
    ok = (cr[:, 0] >= 0) & (cr[:, 0] < w) & (cr[:, 1] >= 0) & (cr[:, 1] < h)
    counts = np.zeros((h, w), dtype=np.int64)
    np.add.at(counts, (cr[ok, 1], cr[ok, 0]), 1)
    return counts


def _fill_seen(seen: np.ndarray, px_per_m: float, fill_m: float = 0.3) -> np.ndarray:
    """The seen floor as an area: points of a voxel-thinned cloud closed over ``fill_m``."""
    from scipy import ndimage

    r = max(1, int(round(fill_m * px_per_m)))
    st = ndimage.generate_binary_structure(2, 1)
    return ndimage.binary_closing(np.pad(seen, r), st, iterations=r)[r:-r, r:-r] if seen.any() else seen


def coverage_holes(plan: FloorPlan, positions: np.ndarray, radius_m: float = 3.0) -> np.ndarray:
    """(H, W) bool: floor the LiDAR saw farther than ``radius_m`` from every fingerprint in ``positions``."""
    from scipy import ndimage

    if plan.seen is None:
        return np.zeros(plan.shape, bool)
    near = np.zeros(plan.shape, bool)
    cr = np.floor(plan.to_pixel(np.asarray(positions, float).reshape(-1, np.shape(positions)[-1] or 2)[:, :2]))
    cr = cr.astype(np.int64)
    ok = (cr[:, 0] >= 0) & (cr[:, 0] < plan.shape[1]) & (cr[:, 1] >= 0) & (cr[:, 1] < plan.shape[0])
    near[cr[ok, 1], cr[ok, 0]] = True
    if not near.any():
        return plan.seen.copy()
    far = ndimage.distance_transform_edt(~near) > radius_m * plan.px_per_m
    return plan.seen & far


# -- agreement with the true walls -------------------------------------------------------------
def rasterize_walls(walls: np.ndarray, like: FloorPlan, thickness_m: float = 0.1) -> np.ndarray:
    """Wall segments (M, 4) x0,y0,x1,y1 (site metres) drawn on ``like``'s grid, ``thickness_m`` wide."""
    segs = np.asarray(walls, float).reshape(-1, 4)
    h, w = like.shape
    cols, rows = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    xy = like.to_world(np.stack([cols.ravel(), rows.ravel()], axis=1))
    d = segment_distance(xy, segs)
    half = max(thickness_m / 2.0, 0.5 / like.px_per_m)
    return (d <= half).reshape(h, w)


def segment_distance(xy: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance of each point (N, 2) to the nearest segment (M, 4)."""
    xy = np.asarray(xy, float)
    best = np.full(len(xy), np.inf)
    for x0, y0, x1, y1 in np.asarray(segs, float).reshape(-1, 4):
        a = np.array([x0, y0])
        d = np.array([x1 - x0, y1 - y0])
        ll = float(d @ d)
        t = np.zeros(len(xy)) if ll == 0 else np.clip((xy - a) @ d / ll, 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(xy - (a + t[:, None] * d), axis=1))
    return best


def floorplan_agreement(
    plan: FloorPlan, walls: np.ndarray, tolerance_m: float = 0.15,
    observed_xy: np.ndarray | None = None, seen_within_m: float = 4.0,
) -> dict[str, float]:
    """IoU of the plan with the true walls (both dilated by ``tolerance_m``) and distance figures.

    With ``observed_xy`` (e.g. the true camera track) only true walls within ``seen_within_m`` of
    it count (a walk that never passed a wall cannot map it).
    """
    from scipy import ndimage

    truth = rasterize_walls(walls, plan, thickness_m=0.0)
    if observed_xy is not None:
        seen = np.zeros(plan.shape, bool)
        cr = np.floor(plan.to_pixel(np.asarray(observed_xy, float)[:, :2])).astype(np.int64)
        ok = (cr[:, 0] >= 0) & (cr[:, 0] < plan.shape[1]) & (cr[:, 1] >= 0) & (cr[:, 1] < plan.shape[0])
        seen[cr[ok, 1], cr[ok, 0]] = True
        if seen.any():
            truth &= ndimage.distance_transform_edt(~seen) <= seen_within_m * plan.px_per_m
    r = max(0, int(round(tolerance_m * plan.px_per_m)))
    st = ndimage.generate_binary_structure(2, 1)
    occ_d = ndimage.binary_dilation(plan.occupancy, st, iterations=r) if r else plan.occupancy
    tru_d = ndimage.binary_dilation(truth, st, iterations=r) if r else truth
    inter = np.count_nonzero(occ_d & tru_d)
    union = np.count_nonzero(occ_d | tru_d)
    rows, cols = np.nonzero(plan.occupancy)
    xy = plan.to_world(np.stack([cols + 0.5, rows + 0.5], axis=1))
    dist = segment_distance(xy, walls) if len(xy) else np.zeros(0)
    precision = float(np.count_nonzero(plan.occupancy & tru_d) / max(1, np.count_nonzero(plan.occupancy)))
    recall = float(np.count_nonzero(truth & occ_d) / max(1, np.count_nonzero(truth)))
    return {
        "iou": inter / union if union else 0.0,
        "precision": precision,
        "recall": recall,
        "median_dist_m": float(np.median(dist)) if dist.size else float("nan"),
        "p90_dist_m": float(np.percentile(dist, 90)) if dist.size else float("nan"),
    }


# -- site store --------------------------------------------------------------------------------
def asset_name(floor: int, n_floors: int) -> str:
    """'floorplan.png' for a one-floor site, else 'floorplan-<floor>.png'."""
    return "floorplan.png" if n_floors == 1 else f"floorplan-{floor}.png"


def save_to_site(store: "SiteStore", plans: Sequence[FloorPlan]) -> list[str]:
    """Store each plan as a PNG asset with its transform; returns the asset names."""
    names = []
    with store.transaction():
        for plan in plans:
            name = asset_name(plan.floor, len(plans))
            store.put_asset(name, plan.to_png(), "image/png", meta=plan.asset_meta())
            names.append(name)
        # "floorplan.png" always exists (floor 0) so a one-floor viewer finds it
        if len(plans) > 1:
            store.put_asset("floorplan.png", plans[0].to_png(), "image/png", meta=plans[0].asset_meta())
        store.set_meta("floorplans", names)
    return names


def load_from_site(store: "SiteStore") -> list[FloorPlan]:
    """The site's floor plans (floor order), read back from its PNG assets."""
    names = store.get_meta("floorplans") or ["floorplan.png"]
    plans = []
    for name in names:
        try:
            data, _, meta = store.get_asset(name)
        except NotFoundError:
            continue
        plans.append(decode_png(data, meta))
    if not plans:
        raise NotFoundError(f"site {store.site!r} has no floor plan", field="asset")
    return sorted(plans, key=lambda p: p.floor)


_CORE_KEYS = {"world_to_pixel", "px_per_m", "rotation_deg", "floor", "level_z", "band", "width", "height", "frame",
              "pixel_convention"}


def decode_png(data: bytes, meta: dict) -> FloorPlan:
    """A stored plan PNG and its meta back as a :class:`FloorPlan` (walls, and the seen floor)."""
    from PIL import Image
    from scipy import ndimage

    if "world_to_pixel" not in meta:
        raise InputError("floor-plan asset has no world_to_pixel in its meta", field="world_to_pixel")
    a = as_affine(meta["world_to_pixel"])
    img = np.asarray(Image.open(io.BytesIO(data)).convert("L"))
    seen = img == SEEN
    seen = ndimage.binary_closing(np.pad(seen, 1), np.ones((3, 3), bool))[1:-1, 1:-1] if seen.any() else None
    return FloorPlan(
        occupancy=img < WALL_BELOW, world_to_pixel=a, px_per_m=float(meta.get("px_per_m", scale_of(a))),
        floor=int(meta.get("floor", 0)), level_z=float(meta.get("level_z", 0.0)),
        band=tuple(meta.get("band", (0.3, 1.8))), meta={k: v for k, v in meta.items() if k not in _CORE_KEYS},
        seen=seen,
    )


def walls_from_json(path: Any) -> np.ndarray:
    """Wall segments (M, 4) from a simulator ``truth/walls.json`` (list of [x0,y0,x1,y1] or dicts)."""
    from pathlib import Path

    p = Path(path)
    try:
        obj = json.loads(p.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read wall segments: {exc}", path=p) from exc
    if isinstance(obj, dict):
        obj = obj.get("walls", obj.get("segments", []))
    segs = []
    for i, w in enumerate(obj):
        if isinstance(w, dict):
            if "a" in w and "b" in w:
                w = [*w["a"][:2], *w["b"][:2]]
            else:
                w = [w.get("x0"), w.get("y0"), w.get("x1"), w.get("y1")]
        try:
            segs.append([float(v) for v in list(w)[:4]])
        except (TypeError, ValueError) as exc:
            raise InputError(f"wall {i} is not [x0, y0, x1, y1]", path=p, field="walls") from exc
    return np.asarray(segs, float).reshape(-1, 4)

