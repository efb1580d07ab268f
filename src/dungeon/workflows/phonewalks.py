"""Phone-only surveys: walks (MS traces or GetSensorData logs) placed on a site by the smoother.

:func:`ingest_walks` reads each walk (its WiFi scans and IMU; its own reference marks are never
read), localizes its scans against the site's served fingerprints with the default localizer, and
places the whole walk with :func:`dungeon.tracking.place.place_walk` (PDR steps, the fixes, the
site's LiDAR walls). The placed scans are stored as one survey per walk of kind ``phone``
(:data:`dungeon.fingerprints.store.SURVEY_KINDS`), in the site frame, each fingerprint with its
68 % radius (``sigma_m``): estimated, not surveyed. Nothing is published: ``dungeon merge``
refreshes the site from it (:mod:`dungeon.fingerprints.phone_merge`).

A walk that cannot be placed is refused with its reason (:class:`dungeon.errors.WalkRefused`:
no scans, no fixes, no motion, an unknown floor, outside every wall) and nothing of any walk given
is stored (one transaction).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dungeon.config import Config, nested, setting
from dungeon.errors import ConflictError, EmptyDatabaseError, WalkRefused
from dungeon.fingerprints.store import SiteStore
from dungeon.tracking.place import PlaceConfig, PlacedWalk

WALK_FORMATS = ("ms-trace", "getsensordata")


@dataclass(frozen=True)
class WalkIngestConfig(Config):
    """How phone-only walks become a survey (``dungeon ingest --walk``)."""

    fresh_within_s: float = setting(2.0, help="readings last seen longer ago than this (s) are dropped", gt=0)
    place: PlaceConfig = nested(PlaceConfig)


@dataclass
class PlacedSurvey:
    """One walk placed and stored: what the site got from it."""

    name: str
    path: str
    survey_id: int
    fingerprints: int
    scans: int
    floor: int
    fixes: int
    steps: int
    sigma_median_m: float
    sigma_p90_m: float


@dataclass
class WalkIngest:
    """The outcome of ``dungeon ingest --walk``: one stored phone survey per walk."""

    site: str
    format: str
    walks: list[PlacedSurvey] = field(default_factory=list)

    @property
    def survey_ids(self) -> list[int]:
        """The stored surveys' ids."""
        return [w.survey_id for w in self.walks]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"site": self.site, "format": self.format, "kind": "phone", "survey_ids": self.survey_ids,
                "walks": [asdict(w) for w in self.walks]}


def read_walks(paths: Sequence[str | Path], fmt: str | None = None) -> tuple[str, list[Any]]:
    """(format, walks) of the files or folders given: :class:`~dungeon.recordings.ms_trace.MsTrace` objects."""
    from dungeon.errors import ConfigError
    from dungeon.recordings.base import get_reader, guess_format

    walks: list[Any] = []
    found = None
    for p in paths:
        f = fmt or guess_format(p)
        if f not in WALK_FORMATS:
            raise ConfigError(f"{p}: a {f} file is not a walk: expected one of {', '.join(WALK_FORMATS)}",
                              field="format")
        if found not in (None, f):
            raise ConfigError(f"{p}: the walks given mix {found} and {f}: ingest one format at a time", field="format")
        found = f
        walks.extend(get_reader(f).read(Path(p)).traces)
    return found or (fmt or "ms-trace"), walks


def walk_floor(walk: Any) -> int | None:
    """The floor the walker marked (GetSensorData ``POSI``), None when unknown or several."""
    floors = getattr(walk, "floors", None)
    return int(floors[0]) if floors and len(floors) == 1 else None


def place_on_site(store: SiteStore, walks: Sequence[Any], config: WalkIngestConfig | None = None,
                  progress: Callable[[int, int], None] | None = None) -> list[PlacedWalk]:
    """Place each walk on the site's current version and walls (raises WalkRefused naming the walk)."""
    from dungeon.tracking.motion import SENSORS, SensorBatch
    from dungeon.tracking.place import place_walk
    from dungeon.tracking.replay import WalkInput, default_localizer
    from dungeon.tracking.walls import site_walls

    cfg = config or WalkIngestConfig()
    if store.current_version() is None:
        raise EmptyDatabaseError(f"site {store.site!r} has no published version: a phone walk is placed against "
                                 "the site's fingerprints (ingest a LiDAR survey first)", field="site")
    site = store.load_table()
    known_floors = sorted(set(site.floors.tolist()) - {-1})
    loc = default_localizer().fit(site)
    walls = site_walls(store)
    out = []
    for k, tr in enumerate(walks):
        from dungeon.recordings.ms_trace import MsTraceSet

        table = MsTraceSet(Path(tr.path), [tr]).to_fingerprints(fresh_within_s=cfg.fresh_within_s)
        imu = SensorBatch.from_ms_imu(tr.imu_of(tuple(SENSORS.values())), path=str(tr.path))
        walk = WalkInput.with_motion(tr.name, table.times, np.full((len(table), 3), np.nan), table.scans(), imu)
        floor = walk_floor(tr)
        if floor is not None and known_floors and floor not in known_floors:
            raise WalkRefused("unknown_floor", f"cannot place the walk (unknown floor): the walker marked floor {floor}: site {store.site!r} has "
                              f"fingerprints on floors {known_floors} only", path=tr.path, field="floor")
        if floor is not None and not known_floors:
            floor = None  # the site does not number its floors: one map
        try:
            out.append(place_walk(walk, loc, walls or None, cfg.place, floor=floor))
        except WalkRefused as exc:
            raise WalkRefused(exc.reason, f"cannot place the walk ({exc.reason.replace('_', ' ')}): {exc.message}",
                              path=tr.path, field=exc.field) from None
        if progress is not None:
            progress(k + 1, len(walks))
    return out


def store_placed(store: SiteStore, walks: Sequence[Any], placed: Sequence[PlacedWalk], fmt: str, *,
                 name: str | None = None, allow_duplicate: bool = False) -> list[PlacedSurvey]:
    """Store each placed walk's placed scans as a ``phone`` survey (site frame, each with its 68 % radius
    ``sigma_m``; which of them join the map is the merge's decision), in one transaction."""
    out = []
    with store.transaction():
        for tr, pw in zip(walks, placed):
            idx = np.flatnonzero(pw.placed)
            if not len(idx):
                raise WalkRefused("no_fixes", "cannot place the walk (no fixes): no scan was placed", path=tr.path)
            table = pw.table()
            table.devices = [tr.header.get("Model", "")] * len(idx)
            sigma = pw.uncertainty_m[idx]
            meta = {"placement": {"method": "place_walk (whole-walk smoother)", "floor": pw.floor, "fixes": pw.fixes,
                                  "steps": pw.steps, "scans": len(pw.times), "stored": int(len(idx)),
                                  "sigma_median_m": round(float(np.median(sigma)), 3),
                                  "sigma_p90_m": round(float(np.percentile(sigma, 90)), 3)}}
            sid = store.add_survey(name or tr.name if len(walks) == 1 else f"{name or 'walk'} {tr.name}", fmt,
                                   [tr.path], device=tr.header.get("Model", ""), start_utc=float(pw.times[0]),
                                   end_utc=float(pw.times[-1]), frame="site", meta=meta,
                                   allow_duplicate=allow_duplicate, kind="phone")
            store.add_fingerprints(sid, table, sigma_m=sigma, freqs=getattr(tr, "freqs", None))
            out.append(PlacedSurvey(tr.name, str(tr.path), sid, int(len(idx)), len(pw.times), pw.floor, pw.fixes,
                                    pw.steps, meta["placement"]["sigma_median_m"], meta["placement"]["sigma_p90_m"]))
    return out


def ingest_walks(paths: Sequence[str | Path], data_dir: str | Path | None, site: str, *, fmt: str | None = None,
                 config: WalkIngestConfig | None = None, name: str | None = None, allow_duplicate: bool = False,
                 progress: Callable[[int, int], None] | None = None) -> WalkIngest:
    """Read, place and store phone-only walks on ``site`` (see the module docstring)."""
    found, walks = read_walks(paths, fmt)
    if not walks:
        raise ConflictError("no walk in the files given", field="walk")
    with SiteStore.open(data_dir, site) as store:
        placed = place_on_site(store, walks, config, progress)
        stored = store_placed(store, walks, placed, found, name=name, allow_duplicate=allow_duplicate)
    return WalkIngest(site, found, stored)
