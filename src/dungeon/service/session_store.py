"""Where tracking sessions are stored: the record, the store interface, and the in-process store.

The shared stores (SQLite, Redis) are in :mod:`dungeon.service.session_sqlite` and
:mod:`dungeon.service.session_redis`; :mod:`dungeon.service.sessions` runs the tracker on top.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Callable


@dataclass
class SessionRecord:
    """One client's tracking session as stored (the tracker state still encoded)."""

    id: str
    site: str
    device: str
    config: dict  # TrackerConfig.as_dict()
    state: bytes  # codec.encode_state(tracker.state())
    scans: int = 0
    revision: int = 0
    created: float = field(default_factory=time.time)
    last_used: float = field(default_factory=time.time)


class SessionStore(ABC):
    """Where sessions live; every method is safe to call from several threads and processes."""

    def __init__(self, ttl_s: float, max_sessions: int, max_points: int) -> None:
        self.ttl_s, self.max_sessions, self.max_points = float(ttl_s), int(max_sessions), int(max_points)
        #: the store's time (UTC s) for expiry: ``time.time``, or a test's clock
        self.clock: Callable[[], float] = time.time

    @abstractmethod
    def create(self, record: SessionRecord) -> None:
        """Store a new session (dropping expired ones, and the least recently used past the bound)."""

    @abstractmethod
    def load(self, session_id: str) -> SessionRecord | None:
        """The live session, or None (unknown or expired)."""

    @abstractmethod
    def commit(self, record: SessionRecord, point: bytes, expected_revision: int) -> bool:
        """Save ``record`` (state, scans) with revision ``expected_revision + 1`` and append ``point``,
        only if the stored revision is still ``expected_revision``; False when it is not (or gone)."""

    @abstractmethod
    def points(self, session_id: str) -> list[bytes]:
        """The session's kept track points, oldest first."""

    @abstractmethod
    def delete(self, session_id: str) -> bool:
        """Remove a session; False if it did not exist."""

    @abstractmethod
    def count(self) -> int:
        """Live sessions."""

    def ping(self) -> None:
        """Raise when the store cannot be reached (the CLI checks before serving)."""
        self.count()

    def close(self) -> None:
        """Release connections."""


class MemoryStore(SessionStore):
    """Sessions in this process only (no sharing between workers)."""

    def __init__(self, ttl_s: float, max_sessions: int, max_points: int) -> None:
        super().__init__(ttl_s, max_sessions, max_points)
        self._records: OrderedDict[str, SessionRecord] = OrderedDict()
        self._points: dict[str, list[bytes]] = {}
        self._lock = threading.Lock()

    def _expire(self, now: float) -> None:
        while self._records:
            sid, rec = next(iter(self._records.items()))
            if now - rec.last_used <= self.ttl_s:
                break
            self._drop(sid)

    def _drop(self, sid: str) -> None:
        self._records.pop(sid, None)
        self._points.pop(sid, None)

    def create(self, record: SessionRecord) -> None:
        with self._lock:
            self._expire(self.clock())
            while len(self._records) >= self.max_sessions:
                self._drop(next(iter(self._records)))
            self._records[record.id] = _copy(record)
            self._points[record.id] = []

    def load(self, session_id: str) -> SessionRecord | None:
        with self._lock:
            self._expire(self.clock())
            rec = self._records.get(session_id)
            return None if rec is None else _copy(rec)

    def commit(self, record: SessionRecord, point: bytes, expected_revision: int) -> bool:
        with self._lock:
            cur = self._records.get(record.id)
            now = self.clock()
            if cur is None or cur.revision != expected_revision or now - cur.last_used > self.ttl_s:
                return False
            new = _copy(record)
            new.revision, new.last_used = expected_revision + 1, now
            self._records[record.id] = new
            self._records.move_to_end(record.id)
            pts = self._points[record.id]
            pts.append(point)
            if len(pts) > self.max_points:
                del pts[: len(pts) - self.max_points]
            return True

    def points(self, session_id: str) -> list[bytes]:
        with self._lock:
            return list(self._points.get(session_id, []))

    def delete(self, session_id: str) -> bool:
        with self._lock:
            found = session_id in self._records
            self._drop(session_id)
            return found

    def count(self) -> int:
        with self._lock:
            self._expire(self.clock())
            return len(self._records)


def _copy(r: SessionRecord) -> SessionRecord:
    return SessionRecord(r.id, r.site, r.device, dict(r.config), r.state, r.scans, r.revision, r.created, r.last_used)
