"""Floor plans for the map page: the site's own (from `dungeon.mapping.floorplan`) or a rendered stand-in.

The stored asset ``floorplan.png`` carries ``meta["world_to_pixel"]``: an affine map from the site
frame to image pixels (column u, row v, origin top left), given as 2x3 or 3x3 over ``(x, y, 1)`` or
3x4 / 4x4 over ``(x, y, z, 1)`` (:mod:`dungeon.planframe`). A LiDAR plan is turned so its walls are
axis-aligned: the turn is part of that matrix (``rotation_deg`` in the description), so the image,
``GET /sites/{site}``, the ``X-World-To-Pixel`` header and every answer's ``pixel`` agree. A
per-floor plan may be stored as ``floorplan-<floor>.png``.

When a site has no floor plan, :func:`render_positions` draws one from the fingerprint positions so
the page always has a map: a white canvas over the positions' extent plus a 3 m margin, a 1 m grid
(5 m lines darker), and each fingerprint as a grey dot, north (+y) up, at up to 20 px/m with the
longer side at most 1600 px. Its ``world_to_pixel`` is written the same way, and it says why the
site has no plan of its own and which command makes one (:func:`missing_reason`), for the map page
to show.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np

from dungeon.errors import InputError
from dungeon.planframe import as_affine, rotation_of, scale_of


@dataclass(frozen=True)
class FloorPlan:
    """One floor's image and its site-frame -> pixel transform (3x3 over (x, y, 1))."""

    png: bytes
    width: int
    height: int
    world_to_pixel: np.ndarray  # (3, 3)
    source: str  # 'asset' | 'rendered'
    missing: str | None = None  # a rendered stand-in: why the site has no plan, and the command that makes one

    def to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """Site (x, y) points (..., 2) to pixels (..., 2)."""
        p = np.asarray(xy, dtype=float)
        return p @ self.world_to_pixel[:2, :2].T + self.world_to_pixel[:2, 2]

    def pixel_of(self, x: float, y: float) -> tuple[float, float]:
        """One site (x, y) to a pixel (u, v), in plain floats (the per-request path)."""
        (a, b, c), (d, e, f) = self.world_to_pixel[0].tolist(), self.world_to_pixel[1].tolist()
        return a * x + b * y + c, d * x + e * y + f

    def describe(self) -> dict:
        """JSON-friendly summary (no image): size, source, transform, its scale and turn."""
        return {
            "width": self.width, "height": self.height, "source": self.source,
            "world_to_pixel": self.world_to_pixel.tolist(),
            "px_per_m": round(scale_of(self.world_to_pixel), 6),
            "rotation_deg": round(rotation_of(self.world_to_pixel), 4),
            "missing": self.missing,
        }


def as_affine2d(matrix: object) -> np.ndarray:
    """Normalise a stored world_to_pixel matrix to 3x3 over (x, y, 1)."""
    out = np.eye(3)
    out[:2, :] = as_affine(matrix)
    return out


def from_asset(png: bytes, meta: dict) -> FloorPlan:
    """A stored floor plan with its transform."""
    from PIL import Image

    if "world_to_pixel" not in meta:
        raise InputError("floor-plan asset has no world_to_pixel in its meta", field="world_to_pixel")
    with Image.open(io.BytesIO(png)) as im:
        w, h = im.size
    return FloorPlan(png, w, h, as_affine2d(meta["world_to_pixel"]), "asset")


def render_transform(positions: np.ndarray, margin_m: float = 3.0, max_px: int = 1600, max_ppm: float = 20.0) -> tuple[np.ndarray, int, int]:
    """The world_to_pixel (3x3), width and height of a rendered plan over ``positions`` (N, >=2)."""
    p = np.asarray(positions, dtype=float).reshape(-1, positions.shape[-1] if len(positions) else 3)[:, :2]
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        p = np.zeros((1, 2))
    lo, hi = p.min(axis=0) - margin_m, p.max(axis=0) + margin_m
    span = np.maximum(hi - lo, 1.0)
    ppm = min(max_ppm, max_px / float(span.max()))
    w, h = int(np.ceil(span[0] * ppm)), int(np.ceil(span[1] * ppm))
    m = np.array([[ppm, 0.0, -lo[0] * ppm], [0.0, -ppm, hi[1] * ppm], [0.0, 0.0, 1.0]])
    return m, max(w, 1), max(h, 1)


def missing_reason(site: str, surveys: list[dict]) -> str:
    """Why a site has no floor plan of its own, and the command that makes one (``surveys`` as
    :meth:`SiteStore.surveys` lists them)."""
    lidar = [s for s in surveys if "multiscan" in str(s.get("format", ""))]
    make = (f"dungeon map REC --out maps/{site}, then dungeon ingest --site NEW --wifi CAPTURE.csv "
            f"--multiscan REC --map maps/{site}")
    if not lidar:
        return (f"No floor plan: site {site!r} holds only imported fingerprint tables, which carry no walls. "
                f"A LiDAR survey makes one: {make}.")
    first = lidar[0]
    if not (first.get("meta") or {}).get("map_dir"):
        return (f"No floor plan: survey {first['id']} (MultiScan) was ingested without a LiDAR map, so its "
                f"walls were never drawn. Map its recording and ingest it with the map: {make}.")
    return (f"No floor plan: survey {first['id']} came with a LiDAR map, but no plan was drawn from it "
            f"(ingest printed why). Re-run {make}.")


def render_positions(all_positions: np.ndarray, floor_positions: np.ndarray | None = None,
                     missing: str | None = None) -> FloorPlan:
    """A stand-in floor plan: grid + fingerprint dots (``floor_positions`` drawn; extent from all)."""
    from PIL import Image, ImageDraw

    m, w, h = render_transform(all_positions)
    img = Image.new("RGB", (w, h), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    ppm = m[0, 0]
    inv = np.linalg.inv(m)
    x0, y1 = (inv @ [0, 0, 1])[:2]
    x1, y0 = (inv @ [w, h, 1])[:2]
    for xm in range(int(np.floor(x0)), int(np.ceil(x1)) + 1):
        u = xm * ppm + m[0, 2]
        draw.line([(u, 0), (u, h)], fill=(215, 215, 215) if xm % 5 == 0 else (240, 240, 240))
    for ym in range(int(np.floor(y0)), int(np.ceil(y1)) + 1):
        v = -ym * ppm + m[1, 2]
        draw.line([(0, v), (w, v)], fill=(215, 215, 215) if ym % 5 == 0 else (240, 240, 240))
    pts = all_positions if floor_positions is None else floor_positions
    r = max(1.5, ppm * 0.15)
    for u, v in FloorPlan(b"", w, h, m, "rendered").to_pixel(np.asarray(pts, float)[:, :2]):
        if np.isfinite(u) and np.isfinite(v):
            draw.ellipse([u - r, v - r, u + r, v + r], fill=(150, 150, 150))
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return FloorPlan(buf.getvalue(), w, h, m, "rendered", missing)
