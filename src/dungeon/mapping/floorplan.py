"""Floor plans from a point cloud: a height band above each floor, rasterized to a PNG.

Decisions (documented here because the service and the alignment rely on them):

- Input points are in the **ARKit frame** by default (y up, gravity = ARKit's y axis), as written
  by the mapping stage; ``frame="site"`` takes site-frame points (z up) instead, and an optional
  4x4 ``transform`` (own -> site) is applied after the conversion to z up. Plans are always drawn
  in the site frame's (x, y).
- Floors: a histogram of point heights has one strong peak per horizontal surface (floors,
  ceilings, large table tops). A peak is floor-like when points rise right above it and not right
  below it (a ceiling is the reverse: walls below, the slab above). Floors are the floor-like
  peaks at least ``min_storey_m`` apart whose band holds wall points.
- Raster: ``px_per_m`` pixels a metre. A pixel is a wall when at least ``min_points`` band points
  fall in it. The world-to-pixel transform is a 2x3 affine ``A`` with
  ``[col, row] = A @ [x, y, 1]`` in continuous pixel coordinates (pixel ``(c, r)`` covers
  ``[c, c+1) x [r, r+1)``; its centre is ``(c+0.5, r+0.5)``); x grows to the right, y grows up
  the image (rows count down), so the picture is the usual map view from above.
- PNG: 8-bit greyscale, walls black (0) on white (255).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from dungeon.errors import InputError, NotFoundError
from dungeon.types import arkit_to_site

if TYPE_CHECKING:  # pragma: no cover
    from dungeon.fingerprints.store import SiteStore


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

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return tuple(self.occupancy.shape)  # type: ignore[return-value]

    def to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """Site (x, y) (N, 2) -> continuous pixel (col, row) (N, 2)."""
        p = np.atleast_2d(np.asarray(xy, float))[:, :2]
        return p @ self.world_to_pixel[:, :2].T + self.world_to_pixel[:, 2]

    def to_world(self, colrow: np.ndarray) -> np.ndarray:
        """Continuous pixel (col, row) (N, 2) -> site (x, y) (N, 2)."""
        a = self.world_to_pixel[:, :2]
        q = np.atleast_2d(np.asarray(colrow, float)) - self.world_to_pixel[:, 2]
        return q @ np.linalg.inv(a).T

    def image(self) -> np.ndarray:
        """The greyscale picture: walls 0, elsewhere 255."""
        return np.where(self.occupancy, 0, 255).astype(np.uint8)

    def to_png(self) -> bytes:
        """The plan as PNG bytes."""
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(self.image(), mode="L").save(buf, format="PNG", optimize=True)
        return buf.getvalue()

    def asset_meta(self) -> dict:
        """What the site stores beside the PNG (the service draws positions with it)."""
        return {
            "world_to_pixel": self.world_to_pixel.tolist(),
            "px_per_m": float(self.px_per_m),
            "floor": int(self.floor),
            "level_z": float(self.level_z),
            "band": [float(self.band[0]), float(self.band[1])],
            "width": int(self.shape[1]),
            "height": int(self.shape[0]),
            "frame": "site",
            "pixel_convention": "[col,row] = A @ [x,y,1]; pixel (c,r) covers [c,c+1)x[r,r+1); rows grow as y falls",
            **self.meta,
        }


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
) -> list[FloorPlan]:
    """One floor plan per floor found in ``points`` (a height band above each floor, rasterized)."""
    if not isinstance(px_per_m, (int, float, np.number)):
        raise TypeError(f"px_per_m must be a number, got {type(px_per_m).__name__}")
    if px_per_m <= 0:
        raise InputError(f"px_per_m must be positive, got {px_per_m}", field="px_per_m")
    if not band[0] < band[1]:
        raise InputError(f"band must be (low, high) with low < high, got {band}", field="band")
    p = to_site_points(points, frame, transform)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        raise InputError("the cloud has no finite points", field="points")
    lv = list(levels) if levels is not None else floor_levels(p[:, 2], band=band)
    if bounds is None:
        xmin, ymin = p[:, :2].min(axis=0) - margin_m
        xmax, ymax = p[:, :2].max(axis=0) + margin_m
    else:
        xmin, ymin, xmax, ymax = bounds
    s = float(px_per_m)
    w = max(1, int(np.ceil((xmax - xmin) * s)))
    hgt = max(1, int(np.ceil((ymax - ymin) * s)))
    a = np.array([[s, 0.0, -s * xmin], [0.0, -s, s * ymax]])
    plans = []
    for i, level in enumerate(lv):
        sel = (p[:, 2] >= level + band[0]) & (p[:, 2] <= level + band[1])
        q = p[sel, :2]
        cr = np.floor(q @ a[:, :2].T + a[:, 2]).astype(np.int64)
        ok = (cr[:, 0] >= 0) & (cr[:, 0] < w) & (cr[:, 1] >= 0) & (cr[:, 1] < hgt)
        counts = np.zeros((hgt, w), dtype=np.int64)
        np.add.at(counts, (cr[ok, 1], cr[ok, 0]), 1)
        plans.append(
            FloorPlan(
                occupancy=counts >= min_points, world_to_pixel=a.copy(), px_per_m=s, floor=i,
                level_z=float(level), band=(float(band[0]), float(band[1])),
                meta={"points": int(ok.sum())},
            )
        )
    return plans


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
    from PIL import Image

    names = store.get_meta("floorplans") or ["floorplan.png"]
    plans = []
    for name in names:
        try:
            data, _, meta = store.get_asset(name)
        except NotFoundError:
            continue
        img = np.asarray(Image.open(io.BytesIO(data)).convert("L"))
        extra = {k: v for k, v in meta.items() if k not in _CORE_KEYS}
        plans.append(
            FloorPlan(
                occupancy=img < 128, world_to_pixel=np.asarray(meta["world_to_pixel"], float),
                px_per_m=float(meta["px_per_m"]), floor=int(meta.get("floor", 0)),
                level_z=float(meta.get("level_z", 0.0)), band=tuple(meta.get("band", (0.3, 1.8))), meta=extra,
            )
        )
    if not plans:
        raise NotFoundError(f"site {store.site!r} has no floor plan", field="asset")
    return sorted(plans, key=lambda p: p.floor)


_CORE_KEYS = {"world_to_pixel", "px_per_m", "floor", "level_z", "band", "width", "height", "frame", "pixel_convention"}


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

