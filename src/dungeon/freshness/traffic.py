"""Per-AP health learned from unlabelled scans (a site's traffic), and the map it leads to.

Used by the ageing study (``fixed_traffic``: the first map + what the unlabelled scans taught; the
refreshed map is served through it too) and available to a service that keeps its traffic.

No positions are read. Each traffic scan is localized against the map (k-NN, the protocol's
configuration); its neighbours say which APs *should* be heard there and at what level:

- **vanished**: AP a's expected count is the sum over scans of the fraction of the scan's
  neighbours that heard a, its observed count how many scans did. An AP the map relies on but
  the traffic almost never hears (observed / expected below ``vanished_ratio`` with at least
  ``min_expected`` expected) is removed from the map (every reading of it), so a query that no
  longer hears it is not pulled towards the places where it used to be loud. With ``recent``
  traffic given (e.g. this month's scans), the verdict is the recent traffic's alone (an AP that
  died this month is gone even though last month's traffic heard it).
- **offset** (``shifted``): with the vanished APs removed, the per-scan difference between an AP's
  reading and its neighbours' mean reading; its median over at least ``min_pairs`` scans, when at
  least ``shift_db`` in size, is added to every map reading of that AP (a transmit-power or device
  change acts on the whole field).
- **moved**: heard often, small median difference but a median *absolute* difference of at least
  ``moved_db`` (louder in some places, quieter in others): reported, and with ``drop_moved`` its
  stale readings are removed from the map.
- **appeared**: heard in at least ``min_new`` traffic scans but never by the map. Reported; a map
  learns their field only from labelled fingerprints that cover it (the refresh), since a new AP
  heard in a few map rows only pulls every query that hears it towards those rows.

:func:`densify` adds the traffic scans themselves as fingerprints at the positions the cleaned
map gives them (pseudo-labels; only the APs the map uses), so the map holds this month's signal
levels and variety everywhere the traffic walked.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dungeon.config import Config, setting
from dungeon.types import FingerprintTable, RssiMatrix


@dataclass(frozen=True)
class ApHealthConfig(Config):
    """How traffic decides that an AP vanished, shifted, moved or appeared, and what is applied.

    Defaults chosen on UJI long-term months 12-15 (after the AP loss), learning from the
    previous month's test scans and the month's training scans, both without their positions.
    """

    k: int = setting(9, help="neighbours that say what a traffic scan should hear", ge=1)
    fill: float = setting(-105.0, help="dBm for an AP not heard (neighbour search)", le=0)
    vanished_ratio: float = setting(0.2, help="observed / expected hearings below this: vanished", gt=0, lt=1)
    min_expected: float = setting(10.0, help="expected hearings needed before judging an AP", gt=0)
    correct_shifts: bool = setting(True, help="move the map readings of APs heard at a shifted level by the "
                                             "traffic's median offset (UJI long-term months 12-15, with "
                                             "densify: p75 median 3.31 -> 3.26 m)")
    shift_db: float = setting(3.0, help="median level offset (dB) that is applied as a shift (2 dB: months "
                                        "12-15 3.25 m but month 11 refreshed 1.054x the fixed map)", gt=0)
    min_pairs: int = setting(20, help="traffic scans hearing an AP needed to estimate its offset", ge=1)
    moved_db: float = setting(10.0, help="median absolute difference (dB) with a small median offset: moved",
                              gt=0)
    drop_moved: bool = setting(False, help="remove the readings of APs found moved from the map")
    min_new: int = setting(30, help="traffic scans hearing an AP the map never heard: appeared", ge=1)
    densify: bool = setting(True, help="add the traffic scans as fingerprints at the positions the cleaned map "
                                       "gives them (UJI long-term months 12-15: p75 median 3.34 -> 3.25 m)")


@dataclass
class ApHealth:
    """What the traffic taught, per AP (BSSID)."""

    vanished: list[str] = field(default_factory=list)
    shifted: dict[str, float] = field(default_factory=dict)  # bssid -> dB to add to the map
    moved: list[str] = field(default_factory=list)
    appeared: dict[str, int] = field(default_factory=dict)  # bssid -> traffic scans hearing it
    dropped_moved: bool = False  # whether apply() removes the moved APs
    expected: dict[str, float] = field(default_factory=dict)
    observed: dict[str, int] = field(default_factory=dict)
    scans: int = 0

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {"scans": self.scans, "vanished": list(self.vanished),
                "shifted_db": {b: round(v, 2) for b, v in self.shifted.items()},
                "moved": list(self.moved), "appeared": dict(self.appeared)}


def _neighbour_levels(db: FingerprintTable, traffic: FingerprintTable, cfg: ApHealthConfig) -> tuple[np.ndarray, ...]:
    """Per traffic scan (localized against ``db``) and map AP: (share of neighbours hearing it,
    their mean level or NaN, the scan's own reading or NaN); only scans that hear a map AP."""
    from dungeon.freshness.locate import columns_as, knn_locate  # noqa: PLC0415 - same package

    located = knn_locate(db, traffic, k=cfg.k, fill=cfg.fill)
    ok = located.neighbours[:, 0] >= 0
    nb = located.neighbours[ok]
    X = db.rssi
    heard_db = ~np.isnan(X)
    X0 = np.where(heard_db, X, 0.0)
    valid = nb >= 0
    count = np.zeros((len(nb), len(db.bssids)))
    level = np.zeros((len(nb), len(db.bssids)))
    for j in range(nb.shape[1]):
        r = np.where(valid[:, j], nb[:, j], 0)
        v = valid[:, j, None]
        count += heard_db[r] * v
        level += X0[r] * v
    frac = count / np.maximum(valid.sum(axis=1, keepdims=True), 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        ref = np.where(count > 0, level / count, np.nan)
    T = columns_as(traffic.subset(np.flatnonzero(ok)), list(db.bssids), np.nan)
    return frac, ref, T


def _vanished(db: FingerprintTable, traffic: FingerprintTable, cfg: ApHealthConfig, out: ApHealth) -> list[str]:
    frac, _, T = _neighbour_levels(db, traffic, cfg)
    expected, observed = frac.sum(axis=0), (~np.isnan(T)).sum(axis=0)
    gone = []
    for a, b in enumerate(db.bssids):
        if expected[a] < cfg.min_expected:
            continue
        out.expected[b], out.observed[b] = float(expected[a]), int(observed[a])
        if observed[a] < cfg.vanished_ratio * expected[a]:
            gone.append(b)
    return gone


def learn(db: FingerprintTable, traffic: FingerprintTable, config: ApHealthConfig | None = None,
          recent: FingerprintTable | None = None) -> ApHealth:
    """Per-AP health of ``db``'s APs from the unlabelled ``traffic`` scans (same AP columns or not).

    ``recent``: the newest part of the traffic; when given, it alone decides which APs vanished.
    """
    cfg = config or ApHealthConfig()
    if len(traffic) == 0 or len(db) == 0:
        return ApHealth()
    out = ApHealth(dropped_moved=cfg.drop_moved)
    judge = recent if recent is not None and len(recent) else traffic
    out.vanished = _vanished(db, judge, cfg, out)
    out.appeared = appeared(db, traffic, cfg.min_new)
    cleaned = apply(db, ApHealth(vanished=out.vanished))
    if cleaned.readings.nnz == 0:
        return out
    _, ref, T = _neighbour_levels(cleaned, traffic, cfg)
    out.scans = int(len(T))
    gone = set(out.vanished)
    diff = T - ref
    both = np.isfinite(diff)
    for a, b in enumerate(db.bssids):
        if b in gone or both[:, a].sum() < cfg.min_pairs:
            continue
        d = diff[both[:, a], a]
        shift, spread = float(np.median(d)), float(np.median(np.abs(d)))
        if abs(shift) >= cfg.shift_db:
            if cfg.correct_shifts:
                out.shifted[b] = shift
        elif spread >= cfg.moved_db:
            out.moved.append(b)
    return out


def appeared(db: FingerprintTable, traffic: FingerprintTable, min_scans: int) -> dict[str, int]:
    """APs heard by at least ``min_scans`` traffic scans that no fingerprint of ``db`` heard."""
    known = {b for b, h in zip(db.bssids, db.heard_columns()) if h}
    counts = traffic.readings.column_counts()
    return {b: int(c) for b, c in zip(traffic.bssids, counts) if c >= min_scans and b not in known}


def apply(db: FingerprintTable, health: ApHealth, rssi_min: float = -120.0) -> FingerprintTable:
    """``db`` without the vanished (and, when so configured, moved) APs' readings, the shifted ones moved."""
    drop_names = list(health.vanished) + (list(health.moved) if health.dropped_moved else [])
    if not drop_names and not health.shifted:
        return db
    R = db.readings
    col = {b: j for j, b in enumerate(db.bssids)}
    drop = np.zeros(len(db.bssids), dtype=bool)
    drop[[col[b] for b in drop_names if b in col]] = True
    add = np.zeros(len(db.bssids), dtype=np.float32)
    for b, s in health.shifted.items():
        if b in col:
            add[col[b]] = s
    keep = ~drop[R.indices]
    vals = np.clip(R.values + add[R.indices], rssi_min, 0.0)
    rows = np.repeat(np.arange(len(db)), np.diff(R.indptr))
    out = db.subset(np.arange(len(db)))
    out.readings = RssiMatrix.from_coo(rows[keep], R.indices[keep], vals[keep], (len(db), len(db.bssids)))
    return out


def only_columns(table: FingerprintTable, heard: np.ndarray) -> FingerprintTable:
    """``table`` (same AP columns as ``heard``) keeping only the readings of the APs where ``heard``."""
    R = table.readings
    keep = np.asarray(heard, bool)[R.indices]
    rows = np.repeat(np.arange(len(table)), np.diff(R.indptr))
    out = table.subset(np.arange(len(table)))
    out.readings = RssiMatrix.from_coo(rows[keep], R.indices[keep], R.values[keep], R.shape)
    return out


def densify(db: FingerprintTable, traffic: FingerprintTable, config: ApHealthConfig | None = None) -> FingerprintTable:
    """``db`` plus each traffic scan as a fingerprint at the position ``db`` gives it (pseudo-labelled).

    Only the APs ``db`` hears are kept in the added rows (an AP the map does not cover would pull
    queries towards the traffic rows alone). Added rows have negative ids and survey id -1; the
    traffic's own positions are never read.
    """
    from dungeon.fingerprints.merge import stack_tables  # noqa: PLC0415
    from dungeon.freshness.locate import columns_as, knn_locate  # noqa: PLC0415

    cfg = config or ApHealthConfig()
    if len(traffic) == 0 or len(db) == 0:
        return db
    heard = db.heard_columns()
    rssi = columns_as(traffic, list(db.bssids), np.nan)
    rssi[:, ~heard] = np.nan
    rows = np.flatnonzero((~np.isnan(rssi)).any(axis=1))
    if not len(rows):
        return db
    n = len(rows)
    pseudo = FingerprintTable(
        bssids=list(db.bssids), rssi=rssi[rows], positions=np.zeros((n, 3)), floors=np.full(n, -1, np.int64),
        buildings=np.full(n, -1, np.int64), times=np.asarray(traffic.times, float)[rows],
        ids=-(1 + np.arange(n, dtype=np.int64)), survey_ids=np.full(n, -1, np.int64), ssids=db.ssids)
    located = knn_locate(db, pseudo, k=cfg.k, fill=cfg.fill)
    first = np.maximum(located.neighbours[:, 0], 0)
    pseudo.positions = located.positions
    pseudo.floors = located.floors.astype(np.int64)
    pseudo.buildings = np.asarray(db.buildings)[first].astype(np.int64)
    if db.survey_ids is None:
        db = db.subset(np.arange(len(db)))
        db.survey_ids = np.zeros(len(db), np.int64)
    out = stack_tables([db, pseudo])
    out.ssids, out.meta = dict(db.ssids), dict(db.meta)
    return out
