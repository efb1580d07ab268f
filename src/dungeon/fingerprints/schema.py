"""The site database's schema: :data:`MIGRATIONS` in order (``PRAGMA user_version`` counts those applied).

:mod:`dungeon.fingerprints.store` applies them when it opens an older file; never edit a migration
that has shipped, add one.
"""

from __future__ import annotations

MIGRATIONS: list[str] = [
    # 1: initial schema
    """
    CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
    CREATE TABLE surveys (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        format TEXT NOT NULL,
        device TEXT NOT NULL DEFAULT '',
        start_utc REAL,
        end_utc REAL,
        timezone TEXT,
        clock_offset_s REAL,
        frame TEXT NOT NULL DEFAULT 'site' CHECK (frame IN ('site', 'own')),
        transform TEXT,
        created_at REAL NOT NULL,
        meta TEXT NOT NULL DEFAULT '{}'
    );
    CREATE TABLE survey_sources (
        survey_id INTEGER NOT NULL REFERENCES surveys(id) ON DELETE CASCADE,
        path TEXT NOT NULL,
        sha256 TEXT NOT NULL,
        bytes INTEGER NOT NULL
    );
    CREATE INDEX survey_sources_sha ON survey_sources(sha256);
    CREATE TABLE access_points (
        id INTEGER PRIMARY KEY,
        bssid TEXT NOT NULL UNIQUE,
        ssid TEXT NOT NULL DEFAULT '',
        freq INTEGER
    );
    CREATE TABLE fingerprints (
        id INTEGER PRIMARY KEY,
        survey_id INTEGER NOT NULL REFERENCES surveys(id) ON DELETE CASCADE,
        t REAL,
        x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
        floor INTEGER NOT NULL DEFAULT -1,
        building INTEGER NOT NULL DEFAULT -1,
        device TEXT NOT NULL DEFAULT '',
        pair_error_s REAL
    );
    CREATE INDEX fingerprints_survey ON fingerprints(survey_id);
    CREATE TABLE readings (
        fingerprint_id INTEGER NOT NULL REFERENCES fingerprints(id) ON DELETE CASCADE,
        ap_id INTEGER NOT NULL REFERENCES access_points(id),
        rssi REAL NOT NULL,
        PRIMARY KEY (fingerprint_id, ap_id)
    ) WITHOUT ROWID;
    CREATE TABLE versions (
        id INTEGER PRIMARY KEY,
        parent_id INTEGER REFERENCES versions(id),
        created_at REAL NOT NULL,
        note TEXT NOT NULL DEFAULT '',
        meta TEXT NOT NULL DEFAULT '{}'
    );
    CREATE TABLE version_members (
        version_id INTEGER NOT NULL REFERENCES versions(id) ON DELETE CASCADE,
        fingerprint_id INTEGER NOT NULL REFERENCES fingerprints(id) ON DELETE CASCADE,
        PRIMARY KEY (version_id, fingerprint_id)
    ) WITHOUT ROWID;
    CREATE TABLE assets (
        name TEXT PRIMARY KEY,
        content_type TEXT NOT NULL,
        data BLOB NOT NULL,
        meta TEXT NOT NULL DEFAULT '{}',
        updated_at REAL NOT NULL
    );
    """,
    # 2: phone-only surveys (positions estimated, each with its uncertainty) and APs a version retires
    """
    ALTER TABLE surveys ADD COLUMN kind TEXT NOT NULL DEFAULT 'survey' CHECK (kind IN ('survey', 'phone'));
    ALTER TABLE fingerprints ADD COLUMN sigma_m REAL;
    CREATE TABLE retired_aps (
        version_id INTEGER NOT NULL REFERENCES versions(id) ON DELETE CASCADE,
        ap_id INTEGER NOT NULL REFERENCES access_points(id),
        before_t REAL NOT NULL,
        PRIMARY KEY (version_id, ap_id)
    ) WITHOUT ROWID;
    """,
]

#: survey kinds: ``survey`` (positions from the survey's own reference: LiDAR, a dataset's
#: coordinates) and ``phone`` (a phone-only walk placed by the smoother: estimated positions,
#: ``fingerprints.sigma_m`` their 68 % radius)
SURVEY_KINDS = ("survey", "phone")

SCHEMA_VERSION = len(MIGRATIONS)
