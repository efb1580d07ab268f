"""One fitted localizer per (site, database version), refitted when the served version changes."""

from __future__ import annotations

import json
import sqlite3
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from dungeon.errors import EmptyDatabaseError, NotFoundError
from dungeon.fingerprints.store import SiteStore, site_path
from dungeon.localize.base import Estimate
from dungeon.service import floorplan as fp
from dungeon.types import FingerprintTable

REQUIRE_TOKEN_KEY = "service.require_token"


def make_localizer() -> Any:
    """The product's default localizer (self-tuned per site at fit: `dungeon.localize.tuned`), unfitted."""
    from dungeon.localize.tuned import default_localizer

    return default_localizer()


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
    base_bytes: int = 0  # estimated memory of localizer and table (set by EngineCache)
    assets_stamp: float | None = None  # newest asset time of the site when last checked

    @property
    def nbytes(self) -> int:
        """Estimated memory: localizer and table, floor plans loaded, neighbour positions cached."""
        plans = sum(len(p.png) + 200 for p in self.plans.values())
        return self.base_bytes + plans + POINT_BYTES * len(self._points)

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
            why = fp.missing_reason(self.site, st.surveys())
        pos = self.table.positions
        mask = self.table.floors == floor
        return fp.render_positions(pos, pos[mask] if mask.any() else pos, missing=why)

    def neighbour_position(self, fingerprint_id: int) -> list[float] | None:
        """Site-frame position [x, y, z] of a database fingerprint."""
        if self.positions_list is None:
            self.positions_list = self.table.positions.tolist()
        r = self.row_of.get(int(fingerprint_id))
        return None if r is None else self.positions_list[r]


#: bytes counted per cached neighbour position (a small dict) of an engine
POINT_BYTES = 400


def deep_nbytes(obj: Any, _seen: set[int] | None = None, _depth: int = 0) -> int:
    """An estimate of the memory held by ``obj``: NumPy and SciPy arrays exactly, lists, tuples and dicts
    by size (long ones from a sample of their items), objects through their attributes (a few levels)."""
    seen = _seen if _seen is not None else set()
    if id(obj) in seen or _depth > 4:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        base = obj.base
        if isinstance(base, np.ndarray):
            return deep_nbytes(base, seen, _depth + 1)
        return int(obj.nbytes)
    if hasattr(obj, "data") and hasattr(obj, "indptr") and hasattr(obj, "indices"):  # scipy sparse
        return sum(deep_nbytes(getattr(obj, k), seen, _depth + 1) for k in ("data", "indices", "indptr"))
    if isinstance(obj, (str, bytes, bytearray, int, float, bool)) or obj is None:
        return sys.getsizeof(obj)
    if isinstance(obj, (list, tuple, set, frozenset)):
        items = list(obj) if len(obj) <= 64 else list(obj)[:: max(1, len(obj) // 64)]
        each = sum(deep_nbytes(x, seen, _depth + 1) for x in items) / max(1, len(items))
        return sys.getsizeof(obj) + int(each * len(obj))
    if isinstance(obj, dict):
        items = list(obj.items()) if len(obj) <= 64 else list(obj.items())[:: max(1, len(obj) // 64)]
        each = sum(deep_nbytes(k, seen, _depth + 1) + deep_nbytes(v, seen, _depth + 1) for k, v in items)
        return sys.getsizeof(obj) + int(each / max(1, len(items)) * len(obj))
    attrs = getattr(obj, "__dict__", None)
    slots = getattr(type(obj), "__slots__", ())
    total = sys.getsizeof(obj)
    if attrs is not None:
        total += sum(deep_nbytes(v, seen, _depth + 1) for v in attrs.values())
    for name in slots if isinstance(slots, (tuple, list)) else ():
        if hasattr(obj, name):
            total += deep_nbytes(getattr(obj, name), seen, _depth + 1)
    return total


def _release_freed_memory() -> None:
    """Hand memory freed by evicted engines back to the OS (glibc keeps it per thread arena otherwise)."""
    global _LIBC
    if _LIBC is None:
        try:
            import ctypes

            _LIBC = ctypes.CDLL("libc.so.6")
            _LIBC.malloc_trim  # noqa: B018 - glibc only
        except (OSError, AttributeError):
            _LIBC = False
    if _LIBC:
        _LIBC.malloc_trim(0)


_LIBC: Any = None


class EngineCache:
    """Fitted engines by site, loaded on demand, bounded in memory, refitted when the served version changes.

    Every worker re-reads a site's current version (and its assets' time stamp) at most every
    ``version_check_s``, so a version published through any worker, or by the CLI, is served by all.
    Engines are kept least-recently-used first while their estimated memory
    (:func:`deep_nbytes` of table and localizer, plus floor plans and cached points) stays within
    ``max_bytes``; an engine that alone passes the bound is still served, alone.
    """

    def __init__(self, data_dir: Path, version_check_s: float = 1.0, *, max_bytes: int = 1 << 30,
                 keep_versions: int = 4, localizer: Callable[[], Any] = make_localizer) -> None:
        self.data_dir = Path(data_dir)
        self.make_localizer = localizer  # an unfitted localizer for each (site, version)
        self.version_check_s = version_check_s
        self.max_bytes = int(max_bytes)
        self.keep_versions = keep_versions
        self._engines: dict[str, SiteEngine] = {}
        self._fitted: "OrderedDict[tuple[str, int], SiteEngine]" = OrderedDict()  # LRU, newest last
        self._lock = threading.Lock()
        self.fits = 0  # how many times a localizer was fitted (for tests and logs)
        self.evictions = 0

    @property
    def nbytes(self) -> int:
        """Estimated memory of the engines held."""
        return sum(e.nbytes for e in self._fitted.values())

    def __len__(self) -> int:
        return len(self._fitted)

    def current_version(self, site: str) -> tuple[int | None, bool | None]:
        """(current version, per-site require_token setting) read straight from the site file."""
        v, rt, _ = self._read_meta(site)
        return v, rt

    def _read_meta(self, site: str) -> tuple[int | None, bool | None, float | None]:
        path = site_path(self.data_dir, site)
        if not path.exists():
            raise NotFoundError(f"unknown site {site!r}", field="site")
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            rows = dict(conn.execute(
                "SELECT key, value FROM meta WHERE key IN ('current_version', ?)"
                " UNION ALL SELECT 'assets', MAX(updated_at) FROM assets", (REQUIRE_TOKEN_KEY,)
            ).fetchall())
        except sqlite3.DatabaseError:
            raise NotFoundError(f"site {site!r} is not a fingerprint database", field="site") from None
        finally:
            conn.close()
        v = rows.get("current_version")
        rt = rows.get(REQUIRE_TOKEN_KEY)
        return ((None if v is None else json.loads(v)), (None if rt is None else bool(json.loads(rt))),
                rows.get("assets"))

    def peek(self, site: str) -> SiteEngine | None:
        """The cached engine if it was checked recently enough, else None."""
        e = self._engines.get(site)
        if e is not None and time.monotonic() - e.checked_at < self.version_check_s:
            return e
        return None

    def stale(self, site: str) -> SiteEngine | None:
        """The loaded engine of ``site`` while another request holds the cache (a fit in progress), else None."""
        return self._engines.get(site) if self._lock.locked() else None

    def get(self, site: str) -> SiteEngine:
        """The engine serving ``site``'s current version (fitting it if needed)."""
        e = self.peek(site)
        if e is not None:
            return e
        if not self._lock.acquire(blocking=False):
            stale = self._engines.get(site)
            if stale is not None:  # another request is fitting (maybe this site's new version): serve the
                return stale       # version loaded until that fit is done, rather than queue behind it
            self._lock.acquire()
        try:
            return self._get_locked(site)
        finally:
            self._lock.release()

    def _get_locked(self, site: str) -> SiteEngine:
        """``get`` under the lock: re-read the version, reuse or fit, bound the cache."""
        version, require, assets = self._read_meta(site)
        if version is None:
            self._engines.pop(site, None)
            raise EmptyDatabaseError(f"site {site!r} has no published database version yet", field="site")
        key = (site, int(version))
        e = self._fitted.get(key)
        if e is None:
            e = self._fit(site, int(version))
            self._fitted[key] = e
        elif e.assets_stamp != assets:
            e.clear_plans()  # a floor plan changed without a new version
        e.assets_stamp = assets
        self._fitted.move_to_end(key)
        e.require_token = require
        e.checked_at = time.monotonic()
        self._engines[site] = e
        self._bound(keep=key)
        return e

    def _bound(self, keep: tuple[str, int]) -> None:
        """Drop old versions past ``keep_versions`` per site, then least recently used engines past ``max_bytes``."""
        per_site = [k for k in self._fitted if k[0] == keep[0]]
        for k in per_site[: max(0, len(per_site) - self.keep_versions)]:
            self._evict(k)
        total = self.nbytes
        evicted = False
        for k in list(self._fitted):
            if total <= self.max_bytes:
                break
            if k == keep:
                continue
            total -= self._fitted[k].nbytes
            self._evict(k)
            evicted = True
        if evicted:
            _release_freed_memory()

    def _evict(self, key: tuple[str, int]) -> None:
        e = self._fitted.pop(key, None)
        if e is not None:
            self.evictions += 1
            if self._engines.get(key[0]) is e:
                del self._engines[key[0]]

    def invalidate(self, site: str) -> None:
        """Forget which version a site serves (the next request re-reads it); its floor plans too."""
        with self._lock:
            self._engines.pop(site, None)
            for key in [k for k in self._fitted if k[0] == site]:
                self._fitted[key].clear_plans()  # the floor plan may have changed

    def _fit(self, site: str, version: int) -> SiteEngine:
        with SiteStore(site_path(self.data_dir, site), readonly=True) as st:
            table = st.load_table(version)
        if len(table) == 0:
            raise EmptyDatabaseError(f"site {site!r} version {version} has no fingerprints", field="site")
        loc = self.make_localizer().fit(table)
        self.fits += 1
        floors = sorted({int(f) for f in table.floors})
        pos = table.positions
        extent = {
            "min": [float(v) for v in np.nanmin(pos, axis=0)],
            "max": [float(v) for v in np.nanmax(pos, axis=0)],
        }
        e = SiteEngine(
            site, version, self.data_dir, loc, table, {int(i): k for k, i in enumerate(table.ids)}, floors, extent
        )
        e.base_bytes = deep_nbytes(loc) + deep_nbytes(table) + deep_nbytes(e.row_of)
        return e
