"""One fitted localizer per (site, database version), refitted when the served version changes."""

from __future__ import annotations

import json
import math
import sqlite3
import threading
from collections import OrderedDict
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from dungeon.errors import EmptyDatabaseError, NotFoundError
from dungeon.fingerprints.store import SiteStore, site_path
from dungeon.localize.base import Estimate
from dungeon.service import floorplan as fp
from dungeon.types import FingerprintTable

REQUIRE_TOKEN_KEY = "service.require_token"


def make_localizer() -> Any:
    """The recommended localizer (`dungeon.localize.knn.best_localizer`), unfitted."""
    from dungeon.localize.knn import best_localizer

    return best_localizer()


@dataclass
class SiteEngine:
    """A site's fitted localizer at one version, with its floor plans and summary."""

    site: str
    version: int
    data_dir: Path
    localizer: Any
    table: FingerprintTable
    row_of: dict[int, int]
    floors: list[int]
    extent: dict
    plans: dict[int, fp.FloorPlan] = field(default_factory=dict)
    require_token: bool | None = None
    checked_at: float = 0.0
    positions_list: list | None = None
    _points: dict = field(default_factory=dict)  # fingerprint id -> {x, y, z}
    _pixel: dict = field(default_factory=dict)  # floor -> (a, b, c, d, e, f) of the plan's world_to_pixel

    def locate(self, scan: Mapping[str, float]) -> Estimate:
        """The localizer's answer for one scan (called inline on the event loop: a scan costs tens of
        microseconds, less than handing it to a thread; batching concurrent requests gained nothing, as
        the single-query path is also the cheapest per scan for request-sized batches)."""
        return self.localizer.predict_one(scan)

    def locate_many(self, scans: Sequence[Mapping[str, float]]) -> list[Estimate]:
        """Answers for many scans (the single-query fast path per scan: the same answers as the
        localizer's batch path, and cheaper per scan for request-sized batches)."""
        one = self.localizer.predict_one
        return [one(s) for s in scans]

    def plan(self, floor: int) -> fp.FloorPlan:
        """The floor plan for ``floor`` (the site's own, else rendered from the fingerprints)."""
        key = floor if floor in self.floors else (self.floors[0] if self.floors else -1)
        if key not in self.plans:
            self.plans[key] = self._load_plan(key)
        return self.plans[key]

    def pixel_of(self, floor: int, x: float, y: float) -> tuple[float, float]:
        """Site (x, y) on ``floor`` to floor-plan pixels (u, v), with the plan's transform cached."""
        c = self._pixel.get(floor)
        if c is None:
            m = self.plan(floor).world_to_pixel
            c = self._pixel[floor] = tuple(m[0].tolist()[:3] + m[1].tolist()[:3])
        return c[0] * x + c[1] * y + c[2], c[3] * x + c[4] * y + c[5]

    def clear_plans(self) -> None:
        """Forget the loaded floor plans (the site's plan may have changed)."""
        self.plans.clear()
        self._pixel.clear()

    def neighbour_point(self, fingerprint_id: int) -> dict | None:
        """``{"x", "y", "z"}`` site-frame position of a database fingerprint (cached; do not modify)."""
        p = self._points.get(fingerprint_id)
        if p is None:
            pos = self.neighbour_position(fingerprint_id)
            if pos is None:
                return None
            p = self._points[fingerprint_id] = {"x": pos[0], "y": pos[1], "z": pos[2]}
        return p

    def _load_plan(self, floor: int) -> fp.FloorPlan:
        with SiteStore(site_path(self.data_dir, self.site), readonly=True) as st:
            for name in (f"floorplan-{floor}.png", "floorplan.png"):
                try:
                    png, _, meta = st.get_asset(name)
                except NotFoundError:
                    continue
                return fp.from_asset(png, meta)
        pos = self.table.positions
        mask = self.table.floors == floor
        return fp.render_positions(pos, pos[mask] if mask.any() else pos)

    def neighbour_position(self, fingerprint_id: int) -> list[float] | None:
        """Site-frame position [x, y, z] of a database fingerprint."""
        if self.positions_list is None:
            self.positions_list = self.table.positions.tolist()
        r = self.row_of.get(int(fingerprint_id))
        return None if r is None else self.positions_list[r]


class EngineCache:
    """Fitted engines by site; a site is refitted when its current version changes."""

    def __init__(self, data_dir: Path, version_check_s: float = 1.0) -> None:
        self.data_dir = Path(data_dir)
        self.version_check_s = version_check_s
        self._engines: dict[str, SiteEngine] = {}
        self._fitted: "OrderedDict[tuple[str, int], SiteEngine]" = OrderedDict()  # recent versions, for rollback
        self.keep_versions = 4
        self._lock = threading.Lock()
        self.fits = 0  # how many times a localizer was fitted (for tests and logs)

    def current_version(self, site: str) -> tuple[int | None, bool | None]:
        """(current version, per-site require_token setting) read straight from the site file."""
        path = site_path(self.data_dir, site)
        if not path.exists():
            raise NotFoundError(f"unknown site {site!r}", field="site")
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            rows = dict(conn.execute(
                "SELECT key, value FROM meta WHERE key IN ('current_version', ?)", (REQUIRE_TOKEN_KEY,)
            ).fetchall())
        except sqlite3.DatabaseError:
            raise NotFoundError(f"site {site!r} is not a fingerprint database", field="site") from None
        finally:
            conn.close()
        v = rows.get("current_version")
        rt = rows.get(REQUIRE_TOKEN_KEY)
        return (None if v is None else json.loads(v)), (None if rt is None else bool(json.loads(rt)))

    def peek(self, site: str) -> SiteEngine | None:
        """The cached engine if it was checked recently enough, else None."""
        e = self._engines.get(site)
        if e is not None and time.monotonic() - e.checked_at < self.version_check_s:
            return e
        return None

    def get(self, site: str) -> SiteEngine:
        """The engine serving ``site``'s current version (fitting it if needed)."""
        e = self.peek(site)
        if e is not None:
            return e
        with self._lock:
            version, require = self.current_version(site)
            e = self._engines.get(site)
            if e is not None and e.version == version:
                e.checked_at, e.require_token = time.monotonic(), require
                return e
            if version is None:
                raise EmptyDatabaseError(f"site {site!r} has no published database version yet", field="site")
            e = self._fitted.get((site, int(version)))
            if e is None:
                e = self._fit(site, int(version))
                self._fitted[(site, int(version))] = e
                while len(self._fitted) > self.keep_versions * max(1, len(self._engines)):
                    self._fitted.popitem(last=False)
            self._fitted.move_to_end((site, int(version)))
            e.require_token = require
            e.checked_at = time.monotonic()
            self._engines[site] = e
            return e

    def invalidate(self, site: str) -> None:
        """Forget a site's engine (next request re-reads it)."""
        with self._lock:
            self._engines.pop(site, None)
            for key in [k for k in self._fitted if k[0] == site]:
                self._fitted[key].clear_plans()  # the floor plan may have changed

    def _fit(self, site: str, version: int) -> SiteEngine:
        with SiteStore(site_path(self.data_dir, site), readonly=True) as st:
            table = st.load_table(version)
        if len(table) == 0:
            raise EmptyDatabaseError(f"site {site!r} version {version} has no fingerprints", field="site")
        loc = make_localizer().fit(table)
        self.fits += 1
        floors = sorted({int(f) for f in table.floors})
        pos = table.positions
        extent = {
            "min": [float(v) for v in np.nanmin(pos, axis=0)],
            "max": [float(v) for v in np.nanmax(pos, axis=0)],
        }
        return SiteEngine(
            site, version, self.data_dir, loc, table, {int(i): k for k, i in enumerate(table.ids)}, floors, extent
        )


def finite_or_none(v: float) -> float | None:
    """None for NaN/inf (JSON has no NaN)."""
    return float(v) if v is not None and math.isfinite(float(v)) else None
