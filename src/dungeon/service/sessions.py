"""Tracking sessions kept in a store every worker reads, so a scan to any worker continues the same track.

A session is a small record (site, device, tracker settings, the tracker's flat state encoded by
:mod:`dungeon.service.codec`, a scan count and a *revision*) plus its track points (bounded: the
newest ``max_points``). Stores (chosen by ``ServiceSettings.sessions``):

- ``sqlite`` (default): ``<data_dir>/.service/sessions.sqlite`` in WAL mode, shared by the workers
  of one machine (:mod:`dungeon.service.session_sqlite`);
- ``redis://host:port/db``: shared by several machines (:mod:`dungeon.service.session_redis`);
- ``memory``: one process only (tests, a single worker that needs nothing on disk).

Every store expires a session ``ttl_s`` after its last scan and keeps at most ``max_sessions``
(least recently used dropped). Concurrent scans of one session never fork its track: a scan
loads the record, runs the tracker, and commits *only if the revision is still the one it loaded*
(compare-and-set); otherwise it reloads and runs again on the newer state.
"""

from __future__ import annotations

import json
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from dungeon.errors import ConflictError, NotFoundError
from dungeon.localize.base import Estimate
from dungeon.service.codec import decode_state, encode_state
from dungeon.service.session_store import MemoryStore, SessionRecord, SessionStore
from dungeon.tracking.fused import FusedConfig, FusedTracker, Walls
from dungeon.tracking.kalman import Tracker, TrackerConfig, TrackPoint
from dungeon.tracking.restore import restore_tracker

#: how often a scan retries after losing a compare-and-set to a concurrent scan of the same session
MAX_RETRIES = 50


def open_session_store(spec: str, data_dir: Path, *, ttl_s: float, max_sessions: int,
                       max_points: int) -> SessionStore:
    """The store named by ``spec`` ('sqlite', 'memory' or a redis:// URL)."""
    if spec == "memory":
        return MemoryStore(ttl_s, max_sessions, max_points)
    if spec == "sqlite":
        from dungeon.service.session_sqlite import SqliteStore

        return SqliteStore(Path(data_dir) / ".service" / "sessions.sqlite", ttl_s, max_sessions, max_points)
    from dungeon.service.session_redis import RedisStore

    return RedisStore(spec, ttl_s, max_sessions, max_points)


# ---------------------------------------------------------------------- points
def encode_point(p: TrackPoint) -> bytes:
    """A track point as compact JSON (NaN as null)."""
    return json.dumps(p.as_dict(), separators=(",", ":")).encode()


def decode_point(data: bytes) -> TrackPoint:
    """A stored track point."""
    d = json.loads(data)
    nan = float("nan")
    return TrackPoint(time=float(d["time"]), position=np.asarray([nan if v is None else v for v in d["position"]]),
                      velocity=np.asarray(d["velocity"], dtype=float), uncertainty_m=float(d["uncertainty_m"]),
                      floor=int(d["floor"]), status=str(d["status"]),
                      mahalanobis2=nan if d.get("mahalanobis2") is None else float(d["mahalanobis2"]),
                      source=str(d.get("source", "kalman")), motion=str(d.get("motion", "")))


# ---------------------------------------------------------------------- manager
@dataclass(frozen=True)
class Step:
    """What one scan did to a session."""

    session_id: str
    index: int
    point: TrackPoint
    retries: int


class SessionManager:
    """Tracking sessions on top of a store: create, step (compare-and-set), read, end."""

    def __init__(self, store: SessionStore, default_config: TrackerConfig | None = None) -> None:
        self.store = store
        self.default_config = default_config or TrackerConfig()
        self.conflicts = 0  # compare-and-set retries seen by this process

    @property
    def ttl_s(self) -> float:
        """Idle time after which a session expires (s)."""
        return self.store.ttl_s

    def __len__(self) -> int:
        return self.store.count()

    def create(self, site: str, config: TrackerConfig | FusedConfig | None = None, device: str = "") -> SessionRecord:
        """A new session on ``site`` (its tracker has no fix yet; a FusedConfig makes a fused tracker)."""
        cfg = config or self.default_config
        tracker = FusedTracker(cfg) if isinstance(cfg, FusedConfig) else Tracker(cfg)
        now = self.store.clock()
        rec = SessionRecord(secrets.token_urlsafe(16), site, device or "", cfg.as_dict(),
                            encode_state(tracker.state()), created=now, last_used=now)
        self.store.create(rec)
        return rec

    def get(self, site: str, session_id: str) -> SessionRecord:
        """The live session of ``site``, or NotFoundError (unknown, expired, or of another site)."""
        rec = self.store.load(session_id) if isinstance(session_id, str) and len(session_id) <= 64 else None
        if rec is None or rec.site != site:
            raise NotFoundError(
                f"no tracking session {str(session_id)[:40]!r} on site {site!r} (unknown or expired after "
                f"{self.ttl_s:g} s idle): create one with POST /api/v1/sites/{site}/sessions",
                field="session_id",
            )
        return rec

    def tracker_of(self, rec: SessionRecord, walls: Walls = None) -> Tracker | FusedTracker:
        """The session's tracker (by its state's kind), continuing from its stored state."""
        return restore_tracker(rec.config, decode_state(rec.state), walls)

    def step(self, site: str, session_id: str, time_s: float, estimate: Estimate,
             update: Callable[[Tracker, float, Estimate], TrackPoint] | None = None, walls: Walls = None) -> Step:
        """Feed one scan's estimate into the session: load, update, compare-and-set, retry on a race."""
        for attempt in range(MAX_RETRIES):
            rec = self.get(site, session_id)
            tracker = self.tracker_of(rec, walls)
            p = update(tracker, time_s, estimate) if update is not None else tracker.update(time_s, estimate)
            expected = rec.revision
            rec.state, rec.scans = encode_state(tracker.state()), rec.scans + 1
            if self.store.commit(rec, encode_point(p), expected):
                return Step(rec.id, rec.scans - 1, p, attempt)
            self.conflicts += 1
        raise ConflictError(f"tracking session {session_id[:40]!r} is updated by too many scans at once: "
                            "post a session's scans one at a time", field="session_id")

    def track(self, site: str, session_id: str) -> tuple[SessionRecord, list[TrackPoint]]:
        """The session and its kept track points."""
        rec = self.get(site, session_id)
        return rec, [decode_point(b) for b in self.store.points(rec.id)]

    def delete(self, site: str, session_id: str) -> None:
        """End a session."""
        self.get(site, session_id)
        self.store.delete(session_id)

    def close(self) -> None:
        """Release the store."""
        self.store.close()
