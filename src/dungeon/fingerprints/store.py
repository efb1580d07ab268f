"""The fingerprint store: one SQLite file per site, versioned, written in single transactions.

Layout (``<data_dir>/<site>.sqlite``):

- ``surveys`` (+ ``survey_sources`` with file hashes): one row per imported survey, with its
  device, time range, timezone, clock offset, and its frame (``site`` when its positions are in
  the site frame, ``own`` when it still awaits alignment; ``transform`` maps own -> site).
- ``access_points``: BSSID, SSID, frequency.
- ``fingerprints``: time, x, y, z (site frame, z up), floor, building, device, survey, and the
  pairing error bound in seconds; ``readings``: (fingerprint, AP, dBm).
- ``versions`` + ``version_members``: a published database version is an explicit set of
  fingerprints. ``meta.current_version`` names the one served; rollback moves that pointer, and
  every earlier version stays readable.
- ``assets``: named blobs (the floor-plan PNG, its world-to-pixel transform in ``meta``).
- Schema 2: ``surveys.kind`` (:data:`SURVEY_KINDS`: ``phone`` = a phone-only walk whose positions
  are estimated), ``fingerprints.sigma_m`` (an estimated position's 68 % radius, NULL when
  surveyed), ``retired_aps``: APs a version no longer trusts in fingerprints older than
  ``before_t`` (a phone refresh found them dead; a later version keeps its parent's).

The schema version is ``PRAGMA user_version``; :data:`MIGRATIONS` upgrades older files in order.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sqlite3
import time
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from dungeon.config import check_site_name, data_dir as resolve_data_dir
from dungeon.errors import ConfigError, ConflictError, InputError, NotFoundError
from dungeon.fingerprints.schema import MIGRATIONS, SCHEMA_VERSION, SURVEY_KINDS  # noqa: F401 - re-exported
from dungeon.types import FingerprintTable, RssiMatrix

#: SQLite files in a data directory that are not sites (the service's token store).
RESERVED_NAMES = frozenset({"tokens"})


def site_path(data_dir: str | Path | None, site: str) -> Path:
    """The SQLite file of ``site`` in ``data_dir`` (name checked for path characters)."""
    return resolve_data_dir(data_dir) / f"{check_site_name(site)}.sqlite"


def list_sites(data_dir: str | Path | None) -> list[str]:
    """Names of the sites in ``data_dir``."""
    d = resolve_data_dir(data_dir)
    if not d.is_dir():
        return []
    return sorted(p.stem for p in d.glob("*.sqlite") if p.stem not in RESERVED_NAMES)


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file, or of every file in a folder (sorted by name)."""
    h = hashlib.sha256()
    p = Path(path)
    files = sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]
    for f in files:
        if p.is_dir():
            h.update(str(f.relative_to(p)).encode())
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()


def _path_bytes(path: Path) -> int:
    return sum(q.stat().st_size for q in path.rglob("*") if q.is_file()) if path.is_dir() else path.stat().st_size


class SiteStore:
    """One site's SQLite database. Use :meth:`open` or :func:`open_site`."""

    def __init__(self, path: Path, *, readonly: bool = False) -> None:
        self.path = Path(path)
        self.site = self.path.stem
        uri = f"file:{self.path}?mode=ro" if readonly else str(self.path)
        self.conn = sqlite3.connect(uri, uri=readonly, isolation_level=None, check_same_thread=False)
        self.conn.row_factory = sqlite3.Row
        self.conn.execute("PRAGMA foreign_keys = ON")
        if not readonly:
            self.conn.execute("PRAGMA journal_mode = WAL")
            self.conn.execute("PRAGMA busy_timeout = 10000")
            self._migrate()
        else:
            self._check_version()

    # -- lifecycle -----------------------------------------------------------------------------
    @classmethod
    def open(
        cls, data_dir: str | Path | None, site: str, *, create: bool = False, readonly: bool = False
    ) -> "SiteStore":
        """Open ``site`` in ``data_dir``; with ``create`` make it (and the folder) if missing."""
        path = site_path(data_dir, site)
        if not path.exists():
            if not create:
                raise NotFoundError(f"unknown site {site!r} (no {path.name} in {path.parent})", field="site")
            path.parent.mkdir(parents=True, exist_ok=True)
        return cls(path, readonly=readonly)

    def close(self) -> None:
        """Close the connection."""
        self.conn.close()

    def __enter__(self) -> "SiteStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_version(self) -> None:
        v = self.conn.execute("PRAGMA user_version").fetchone()[0]
        if v > SCHEMA_VERSION:
            raise ConflictError(
                f"database schema version {v} is newer than this program's {SCHEMA_VERSION}", path=self.path
            )

    def _migrate(self) -> None:
        self._check_version()
        v = self.conn.execute("PRAGMA user_version").fetchone()[0]
        if v == SCHEMA_VERSION:
            return
        with self.transaction():
            for i in range(v, SCHEMA_VERSION):
                for stmt in MIGRATIONS[i].split(";"):
                    if stmt.strip():
                        self.conn.execute(stmt)
            self.conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    @contextlib.contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One write transaction: everything inside commits together or not at all."""
        if self.conn.in_transaction:  # nested: join the outer one
            yield self.conn
            return
        self.conn.execute("BEGIN IMMEDIATE")
        try:
            yield self.conn
        except BaseException:
            self.conn.execute("ROLLBACK")
            raise
        else:
            self.conn.execute("COMMIT")

    # -- meta ----------------------------------------------------------------------------------
    def get_meta(self, key: str, default: Any = None) -> Any:
        """A site-level setting (JSON value)."""
        row = self.conn.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return default if row is None else json.loads(row[0])

    def set_meta(self, key: str, value: Any) -> None:
        """Store a site-level setting (JSON value)."""
        with self.transaction():
            self.conn.execute(
                "INSERT INTO meta(key, value) VALUES (?, ?) ON CONFLICT(key) DO UPDATE SET value = excluded.value",
                (key, json.dumps(value)),
            )

    # -- surveys -------------------------------------------------------------------------------
    def add_survey(
        self,
        name: str,
        fmt: str,
        sources: Sequence[str | Path] = (),
        *,
        device: str = "",
        start_utc: float | None = None,
        end_utc: float | None = None,
        timezone: str | None = None,
        clock_offset_s: float | None = None,
        frame: str = "site",
        transform: np.ndarray | None = None,
        meta: dict | None = None,
        allow_duplicate: bool = False,
        kind: str = "survey",
    ) -> int:
        """Record a survey and its source files (with hashes); returns its id. ``kind``: :data:`SURVEY_KINDS`."""
        if kind not in SURVEY_KINDS:
            raise ConfigError(f"survey kind {kind!r}: expected one of {', '.join(SURVEY_KINDS)}", field="kind")
        hashes = [(Path(s), file_sha256(s), _path_bytes(Path(s))) for s in sources]
        with self.transaction():
            if not allow_duplicate:
                for p, sha, _ in hashes:
                    row = self.conn.execute(
                        "SELECT survey_id FROM survey_sources WHERE sha256 = ?", (sha,)
                    ).fetchone()
                    if row is not None:
                        raise ConflictError(
                            f"already imported as survey {row[0]} (same SHA-256); use a new site or "
                            "--allow-duplicate",
                            path=p,
                        )
            cur = self.conn.execute(
                "INSERT INTO surveys(name, format, device, start_utc, end_utc, timezone, clock_offset_s,"
                " frame, transform, created_at, meta, kind) VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                (
                    name, fmt, device, start_utc, end_utc, timezone, clock_offset_s, frame,
                    None if transform is None else json.dumps(np.asarray(transform, float).tolist()),
                    time.time(), json.dumps(meta or {}), kind,
                ),
            )
            sid = int(cur.lastrowid)
            self.conn.executemany(
                "INSERT INTO survey_sources(survey_id, path, sha256, bytes) VALUES (?,?,?,?)",
                [(sid, str(p.resolve()), sha, n) for p, sha, n in hashes],
            )
        return sid

    def surveys(self) -> list[dict]:
        """Every survey with its sources and fingerprint count."""
        rows = self.conn.execute(
            "SELECT s.*, (SELECT COUNT(*) FROM fingerprints f WHERE f.survey_id = s.id) AS fingerprints"
            " FROM surveys s ORDER BY s.id"
        ).fetchall()
        out = []
        for r in rows:
            d = dict(r)
            d["meta"] = json.loads(d["meta"])
            d["transform"] = json.loads(d["transform"]) if d["transform"] else None
            d["sources"] = [
                dict(s) for s in self.conn.execute(
                    "SELECT path, sha256, bytes FROM survey_sources WHERE survey_id = ?", (r["id"],)
                )
            ]
            out.append(d)
        return out

    def survey(self, survey_id: int) -> dict:
        """One survey, or NotFoundError."""
        for s in self.surveys():
            if s["id"] == survey_id:
                return s
        raise NotFoundError(f"no survey {survey_id} in site {self.site!r}", field="survey")

    def update_survey(self, survey_id: int, **fields: Any) -> None:
        """Change a survey's frame, transform, meta, times (inside the caller's transaction if any)."""
        allowed = {"frame", "transform", "meta", "start_utc", "end_utc", "clock_offset_s", "device", "name"}
        bad = set(fields) - allowed
        if bad:
            raise ConfigError(f"cannot update survey field(s) {sorted(bad)}: expected one of {sorted(allowed)}",
                              field=sorted(bad)[0])
        self.survey(survey_id)
        for k, v in fields.items():
            if k == "transform" and v is not None:
                v = json.dumps(np.asarray(v, float).tolist())
            if k == "meta":
                v = json.dumps(v)
            with self.transaction():
                self.conn.execute(f"UPDATE surveys SET {k} = ? WHERE id = ?", (v, survey_id))

    # -- fingerprints --------------------------------------------------------------------------
    def _ap_ids(self, bssids: Sequence[str], ssids: dict[str, str], freqs: dict[str, int] | None) -> list[int]:
        freqs = freqs or {}
        self.conn.executemany(
            "INSERT INTO access_points(bssid, ssid, freq) VALUES (?,?,?) ON CONFLICT(bssid) DO UPDATE SET"
            " ssid = CASE WHEN excluded.ssid != '' THEN excluded.ssid ELSE access_points.ssid END,"
            " freq = COALESCE(excluded.freq, access_points.freq)",
            [(b, ssids.get(b, ""), freqs.get(b)) for b in bssids],
        )
        ids = dict(self.conn.execute("SELECT bssid, id FROM access_points").fetchall())
        return [ids[b] for b in bssids]

    def add_fingerprints(
        self,
        survey_id: int,
        table: FingerprintTable,
        *,
        pair_errors: np.ndarray | None = None,
        freqs: dict[str, int] | None = None,
        sigma_m: np.ndarray | None = None,
    ) -> np.ndarray:
        """Insert every row of ``table`` into ``survey_id``; returns the new fingerprint ids.

        ``sigma_m``: each estimated position's 68 % radius (m; phone-only surveys), None when surveyed."""
        if sigma_m is not None:
            sigma_m = np.asarray(sigma_m, dtype=float)
            if sigma_m.shape != (len(table),) or not np.all(np.isfinite(sigma_m) & (sigma_m >= 0)):
                raise InputError(f"sigma_m: expected {len(table)} finite radii >= 0", field="sigma_m")
        if not np.all(np.isfinite(table.positions)):
            raise InputError("fingerprint positions must be finite", field="positions")
        rd = table.readings
        bad = np.flatnonzero((rd.values < -120) | (rd.values > 0))
        if len(bad):
            row = int(rd.row_of_reading()[bad[0]])
            raise InputError(f"RSSI {float(rd.values[bad[0]])!r} in fingerprint row {row}: expected dBm in "
                             "[-120, 0]", field=table.bssids[int(rd.indices[bad[0]])])
        with self.transaction():
            ap_ids = np.asarray(self._ap_ids(table.bssids, table.ssids, freqs), dtype=np.int64)
            start = (self.conn.execute("SELECT COALESCE(MAX(id), 0) FROM fingerprints").fetchone()[0]) + 1
            ids = np.arange(start, start + len(table), dtype=np.int64)
            devices = table.devices or [""] * len(table)
            pe = pair_errors if pair_errors is not None else np.full(len(table), np.nan)
            self.conn.executemany(
                "INSERT INTO fingerprints(id, survey_id, t, x, y, z, floor, building, device, pair_error_s, sigma_m)"
                " VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                (
                    (
                        int(i), survey_id, _none(t), float(p[0]), float(p[1]), float(p[2]),
                        int(f), int(b), d, _none(e), _none(sg),
                    )
                    for i, t, p, f, b, d, e, sg in zip(
                        ids, table.times, table.positions, table.floors, table.buildings, devices, pe,
                        sigma_m if sigma_m is not None else np.full(len(table), np.nan),
                    )
                ),
            )
            self.conn.executemany(
                "INSERT INTO readings(fingerprint_id, ap_id, rssi) VALUES (?,?,?)",
                zip(ids[rd.row_of_reading()].tolist(), ap_ids[rd.indices].tolist(),
                    rd.values.astype(float).tolist()),
            )
        return ids

    def placement_sigma(self, ids: np.ndarray) -> np.ndarray:
        """Each fingerprint's estimated-position radius (m); NaN where surveyed (LiDAR, dataset)."""
        ids = np.asarray(ids, dtype=np.int64)
        rows = dict(self.conn.execute("SELECT id, sigma_m FROM fingerprints WHERE sigma_m IS NOT NULL").fetchall())
        return np.asarray([np.nan if rows.get(int(i)) is None else rows[int(i)] for i in ids], dtype=float)

    def retired_aps(self, version: int | None = None) -> dict[str, float]:
        """BSSID -> time before which ``version`` (default: current) ignores its readings."""
        v = self._resolve_version(version)
        return dict(self.conn.execute(
            "SELECT a.bssid, r.before_t FROM retired_aps r JOIN access_points a ON a.id = r.ap_id"
            " WHERE r.version_id = ?", (v if v is not None else -1,)).fetchall())

    def set_fingerprint_positions(self, ids: np.ndarray, positions: np.ndarray) -> None:
        """Move fingerprints (e.g. after alignment into the site frame)."""
        with self.transaction():
            self.conn.executemany(
                "UPDATE fingerprints SET x = ?, y = ?, z = ? WHERE id = ?",
                ((float(p[0]), float(p[1]), float(p[2]), int(i)) for i, p in zip(ids, positions)),
            )

    # -- versions ------------------------------------------------------------------------------
    def current_version(self) -> int | None:
        """The version served (None before the first publish)."""
        return self.get_meta("current_version")

    def publish(self, members: Sequence[int] | np.ndarray, note: str = "", meta: dict | None = None,
                retire: dict[str, float] | None = None) -> int:
        """Publish a new version holding exactly the fingerprints ``members``; it becomes current.

        It keeps the parent's retired APs, and ``retire`` (BSSID -> time) adds more: their readings
        in fingerprints older than that time are not served."""
        with self.transaction():
            parent = self.current_version()
            cur = self.conn.execute(
                "INSERT INTO versions(parent_id, created_at, note, meta) VALUES (?,?,?,?)",
                (parent, time.time(), note, json.dumps(meta or {})),
            )
            vid = int(cur.lastrowid)
            retired = self.retired_aps(parent) if parent is not None else {}
            retired.update(retire or {})
            if retired:
                ids = dict(self.conn.execute("SELECT bssid, id FROM access_points").fetchall())
                self.conn.executemany("INSERT INTO retired_aps(version_id, ap_id, before_t) VALUES (?,?,?)",
                                      [(vid, ids[b], float(t)) for b, t in retired.items() if b in ids])
            self.conn.executemany(
                "INSERT INTO version_members(version_id, fingerprint_id) VALUES (?, ?)",
                ((vid, int(i)) for i in np.asarray(members, dtype=np.int64)),
            )
            self.set_meta("current_version", vid)
        return vid

    def members(self, version: int | None = None) -> np.ndarray:
        """Fingerprint ids in ``version`` (default: current)."""
        v = self._resolve_version(version)
        if v is None:
            return np.zeros(0, dtype=np.int64)
        rows = self.conn.execute(
            "SELECT fingerprint_id FROM version_members WHERE version_id = ? ORDER BY fingerprint_id", (v,)
        ).fetchall()
        return np.asarray([r[0] for r in rows], dtype=np.int64)

    def versions(self) -> list[dict]:
        """Every version with its size; ``current`` marks the one served."""
        cur = self.current_version()
        out = []
        for r in self.conn.execute(
            "SELECT v.*, (SELECT COUNT(*) FROM version_members m WHERE m.version_id = v.id) AS fingerprints"
            " FROM versions v ORDER BY v.id"
        ):
            d = dict(r)
            d["meta"] = json.loads(d["meta"])
            d["current"] = d["id"] == cur
            out.append(d)
        return out

    def rollback(self, version: int) -> None:
        """Serve an earlier version again (nothing is deleted)."""
        self._resolve_version(version)
        self.set_meta("current_version", int(version))

    def _resolve_version(self, version: int | None) -> int | None:
        if version is None:
            return self.current_version()
        if not 0 < int(version) < 2**63:
            raise NotFoundError(f"no version {version} in site {self.site!r}", field="version")
        row = self.conn.execute("SELECT id FROM versions WHERE id = ?", (int(version),)).fetchone()
        if row is None:
            raise NotFoundError(f"no version {version} in site {self.site!r}", field="version")
        return int(version)

    # -- loading -------------------------------------------------------------------------------
    def load_table(
        self,
        version: int | None = None,
        *,
        survey_id: int | None = None,
        all_fingerprints: bool = False,
    ) -> FingerprintTable:
        """A version's fingerprints (default: current), or one survey's, or all, with sparse readings
        (read in the readings' primary-key order, which is already the CSR order: memory O(readings))."""
        if survey_id is not None:
            members = "SELECT id FROM fingerprints WHERE survey_id = ?"
            args: tuple = (survey_id,)
        elif all_fingerprints:
            members, args = "SELECT id FROM fingerprints", ()
        else:
            v = self._resolve_version(version)
            members, args = "SELECT fingerprint_id FROM version_members WHERE version_id = ?", (v if v is not None else -1,)
        fps = self.conn.execute(
            "SELECT f.id, f.survey_id, f.t, f.x, f.y, f.z, f.floor, f.building, f.device FROM fingerprints f"
            f" WHERE f.id IN ({members}) ORDER BY f.id",
            args,
        ).fetchall()
        ids = np.asarray([r[0] for r in fps], dtype=np.int64)
        fid, aid, val = _read_columns(self.conn.execute(
            f"SELECT fingerprint_id, ap_id, rssi FROM readings WHERE fingerprint_id IN ({members})"
            " ORDER BY fingerprint_id, ap_id", args))
        if survey_id is None and not all_fingerprints:
            fid, aid, val = self._drop_retired(v, ids, np.asarray([np.nan if r[2] is None else r[2] for r in fps]),
                                               fid, aid, val)
        ap_ids = np.unique(aid)
        aps = dict(((r[0], (r[1], r[2])) for r in self.conn.execute("SELECT id, bssid, ssid FROM access_points")))
        rows = np.searchsorted(ids, fid)
        indptr = np.zeros(len(ids) + 1, np.int64)
        np.cumsum(np.bincount(rows, minlength=len(ids)), out=indptr[1:])
        readings = RssiMatrix(indptr, np.searchsorted(ap_ids, aid), val, len(ap_ids))
        bssids = [aps[int(a)][0] for a in ap_ids]
        return FingerprintTable(
            bssids=bssids,
            readings=readings,
            positions=np.asarray([[r[3], r[4], r[5]] for r in fps], dtype=float).reshape(-1, 3),
            floors=np.asarray([r[6] for r in fps], dtype=np.int64),
            buildings=np.asarray([r[7] for r in fps], dtype=np.int64),
            times=np.asarray([np.nan if r[2] is None else r[2] for r in fps], dtype=float),
            ids=ids,
            survey_ids=np.asarray([r[1] for r in fps], dtype=np.int64),
            devices=[r[8] for r in fps],
            ssids={aps[int(a)][0]: aps[int(a)][1] for a in ap_ids},
            meta={"site": self.site, "version": None if survey_id or all_fingerprints else self._resolve_version(version)},
        )

    def _drop_retired(self, version: int | None, ids: np.ndarray, times: np.ndarray, fid: np.ndarray,
                      aid: np.ndarray, val: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The readings without those of APs ``version`` retired, in fingerprints older than the retirement."""
        rows = self.conn.execute("SELECT ap_id, before_t FROM retired_aps WHERE version_id = ?",
                                 (version if version is not None else -1,)).fetchall()
        if not rows or not len(fid):
            return fid, aid, val
        before = dict(rows)
        cut = np.asarray([before.get(int(a), -np.inf) for a in aid], dtype=float)
        t = times[np.searchsorted(ids, fid)]
        keep = ~(np.isfinite(cut) & ~(t >= cut))  # unknown times count as old
        return fid[keep], aid[keep], val[keep]

    # -- assets --------------------------------------------------------------------------------
    def put_asset(self, name: str, data: bytes, content_type: str, meta: dict | None = None) -> None:
        """Store a named blob (e.g. 'floorplan.png' with its transform in ``meta``)."""
        with self.transaction():
            self.conn.execute(
                "INSERT INTO assets(name, content_type, data, meta, updated_at) VALUES (?,?,?,?,?)"
                " ON CONFLICT(name) DO UPDATE SET content_type = excluded.content_type, data = excluded.data,"
                " meta = excluded.meta, updated_at = excluded.updated_at",
                (name, content_type, data, json.dumps(meta or {}), time.time()),
            )

    def get_asset(self, name: str) -> tuple[bytes, str, dict]:
        """(data, content type, meta) of a named blob, or NotFoundError."""
        row = self.conn.execute("SELECT data, content_type, meta FROM assets WHERE name = ?", (name,)).fetchone()
        if row is None:
            raise NotFoundError(f"site {self.site!r} has no {name}", field="asset")
        return bytes(row[0]), row[1], json.loads(row[2])

    # -- summaries -----------------------------------------------------------------------------
    def access_points(self) -> list[dict]:
        """Every AP with how many fingerprints of the current version heard it and its RSSI range."""
        v = self.current_version()
        return [
            dict(r)
            for r in self.conn.execute(
                "SELECT a.bssid, a.ssid, a.freq, COUNT(m.fingerprint_id) AS fingerprints,"
                " MIN(r.rssi) AS rssi_min, MAX(r.rssi) AS rssi_max, AVG(r.rssi) AS rssi_mean"
                " FROM access_points a LEFT JOIN readings r ON r.ap_id = a.id"
                " LEFT JOIN version_members m ON m.fingerprint_id = r.fingerprint_id AND m.version_id = ?"
                " GROUP BY a.id ORDER BY fingerprints DESC, a.bssid",
                (v if v is not None else -1,),
            )
        ]


def _read_columns(cursor: sqlite3.Cursor, chunk: int = 1 << 18) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(fingerprint ids int64, AP ids int64, dBm float32) of a readings query, read in chunks so the
    Python tuples never outnumber ``chunk`` rows."""
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    while True:
        rows = cursor.fetchmany(chunk)
        if not rows:
            break
        a = np.array(rows, dtype=np.float64).reshape(-1, 3)
        parts.append((a[:, 0].astype(np.int64), a[:, 1].astype(np.int64), a[:, 2].astype(np.float32)))
    if not parts:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)
    return tuple(np.concatenate(c) for c in zip(*parts))  # type: ignore[return-value]


def _none(v: Any) -> Any:
    if v is None:
        return None
    f = float(v)
    return None if np.isnan(f) else f


@contextlib.contextmanager
def open_site_for_write(data_dir: str | Path | None, site: str, *, create: bool = True) -> Iterator[SiteStore]:
    """Open a site for one write; if the site file did not exist and the block fails, remove it.

    Combined with :meth:`SiteStore.transaction`, a failed import leaves the data directory exactly
    as it was before.
    """
    path = site_path(data_dir, site)
    existed = path.exists()
    store = SiteStore.open(data_dir, site, create=create)
    try:
        yield store
    except BaseException:
        store.close()
        if not existed:
            for suffix in ("", "-wal", "-shm", "-journal"):
                with contextlib.suppress(FileNotFoundError):
                    os.remove(str(path) + suffix)
        raise
    else:
        store.close()
