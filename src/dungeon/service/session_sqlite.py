"""Tracking sessions in one SQLite file (WAL), shared by every worker process of a machine.

Each thread keeps its own connection. A scan's commit is one ``BEGIN IMMEDIATE`` transaction: the
compare-and-set ``UPDATE ... WHERE revision = ?``, the new track point, the trim of old points.
Commits are durable across a killed worker (WAL, ``synchronous=NORMAL``: a power cut may lose
the last scans, a crashed process loses nothing committed).
"""

from __future__ import annotations

import json
import sqlite3
import threading
from pathlib import Path

from dungeon.service.session_store import SessionRecord, SessionStore

_SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    site TEXT NOT NULL,
    device TEXT NOT NULL,
    config TEXT NOT NULL,
    state BLOB NOT NULL,
    scans INTEGER NOT NULL,
    revision INTEGER NOT NULL,
    created REAL NOT NULL,
    last_used REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS sessions_last_used ON sessions(last_used);
CREATE TABLE IF NOT EXISTS track_points (
    session_id TEXT NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    idx INTEGER NOT NULL,
    point BLOB NOT NULL,
    PRIMARY KEY (session_id, idx)
) WITHOUT ROWID;
"""

#: expired sessions are purged on create and on every this-many commits of a process
PURGE_EVERY = 500


class SqliteStore(SessionStore):
    """Sessions in ``path`` (created with its folder on first use)."""

    def __init__(self, path: Path, ttl_s: float, max_sessions: int, max_points: int) -> None:
        super().__init__(ttl_s, max_sessions, max_points)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._local = threading.local()
        self._all: list[sqlite3.Connection] = []
        self._lock = threading.Lock()
        self._commits = 0
        conn = self._conn()
        with self._lock:
            for stmt in _SCHEMA.split(";"):
                if stmt.strip():
                    conn.execute(stmt)

    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None:
            conn = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False, timeout=30.0)
            conn.execute("PRAGMA busy_timeout = 30000")
            conn.execute("PRAGMA journal_mode = WAL")
            conn.execute("PRAGMA synchronous = NORMAL")
            conn.execute("PRAGMA foreign_keys = ON")
            self._local.conn = conn
            with self._lock:
                self._all.append(conn)
        return conn

    def _live_after(self) -> float:
        return self.clock() - self.ttl_s

    def _purge(self, conn: sqlite3.Connection) -> None:
        conn.execute("DELETE FROM sessions WHERE last_used < ?", (self._live_after(),))

    def create(self, record: SessionRecord) -> None:
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            self._purge(conn)
            n = conn.execute("SELECT COUNT(*) FROM sessions").fetchone()[0]
            if n >= self.max_sessions:
                conn.execute("DELETE FROM sessions WHERE id IN (SELECT id FROM sessions ORDER BY last_used LIMIT ?)",
                             (n - self.max_sessions + 1,))
            conn.execute(
                "INSERT INTO sessions(id, site, device, config, state, scans, revision, created, last_used)"
                " VALUES (?,?,?,?,?,?,?,?,?)",
                (record.id, record.site, record.device, json.dumps(record.config), record.state, record.scans,
                 record.revision, record.created, self.clock()))
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def load(self, session_id: str) -> SessionRecord | None:
        row = self._conn().execute(
            "SELECT id, site, device, config, state, scans, revision, created, last_used FROM sessions"
            " WHERE id = ? AND last_used >= ?", (session_id, self._live_after())).fetchone()
        if row is None:
            return None
        return SessionRecord(row[0], row[1], row[2], json.loads(row[3]), bytes(row[4]), int(row[5]), int(row[6]),
                             float(row[7]), float(row[8]))

    def commit(self, record: SessionRecord, point: bytes, expected_revision: int) -> bool:
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            cur = conn.execute(
                "UPDATE sessions SET state = ?, scans = ?, revision = ?, last_used = ?"
                " WHERE id = ? AND revision = ? AND last_used >= ?",
                (record.state, record.scans, expected_revision + 1, self.clock(), record.id, expected_revision,
                 self._live_after()))
            if cur.rowcount != 1:
                conn.execute("ROLLBACK")
                return False
            idx = record.scans - 1
            conn.execute("INSERT OR REPLACE INTO track_points(session_id, idx, point) VALUES (?,?,?)",
                         (record.id, idx, point))
            if idx >= self.max_points:
                conn.execute("DELETE FROM track_points WHERE session_id = ? AND idx <= ?",
                             (record.id, idx - self.max_points))
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")
        self._commits += 1
        if self._commits % PURGE_EVERY == 0:
            conn.execute("BEGIN IMMEDIATE")
            self._purge(conn)
            conn.execute("COMMIT")
        return True

    def points(self, session_id: str) -> list[bytes]:
        rows = self._conn().execute("SELECT point FROM track_points WHERE session_id = ? ORDER BY idx",
                                    (session_id,)).fetchall()
        return [bytes(r[0]) for r in rows]

    def delete(self, session_id: str) -> bool:
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        cur = conn.execute("DELETE FROM sessions WHERE id = ?", (session_id,))
        conn.execute("COMMIT")
        return cur.rowcount == 1

    def count(self) -> int:
        return int(self._conn().execute("SELECT COUNT(*) FROM sessions WHERE last_used >= ?",
                                        (self._live_after(),)).fetchone()[0])

    def close(self) -> None:
        with self._lock:
            for conn in self._all:
                try:
                    conn.close()
                except sqlite3.ProgrammingError:
                    pass
            self._all.clear()
        self._local = threading.local()
