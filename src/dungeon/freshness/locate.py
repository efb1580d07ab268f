"""Batch k-NN localization of whole tables, for studies over thousands of scans.

This module answers "where does every row of table B land in table A" with the UJI protocol's
choices: missing readings filled with ``fill`` dBm, Euclidean distance (neighbours found by
:class:`dungeon.localize.knn.KNNLocalizer`'s batch backends), position = mean of the k nearest
rows, floor = most common floor among them (ties: the floor of the nearer neighbour).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dungeon.errors import EmptyDatabaseError
from dungeon.types import FingerprintTable


def columns_as(table: FingerprintTable, bssids: list[str], fill: float) -> np.ndarray:
    """``table``'s RSSI in the column order ``bssids`` (APs it lacks, and NaN, become ``fill``)."""
    out = np.full((len(table), len(bssids)), fill, dtype=np.float32)
    index = {b: j for j, b in enumerate(bssids)}
    src = [i for i, b in enumerate(table.bssids) if b in index]
    dst = [index[table.bssids[i]] for i in src]
    if src:
        block = table.rssi[:, src]
        out[:, dst] = np.where(np.isnan(block), fill, block)
    return out


@dataclass
class Located:
    """Where each query row landed."""

    positions: np.ndarray  # (M, 3) mean of the neighbours
    floors: np.ndarray  # (M,) majority floor of the neighbours
    neighbours: np.ndarray  # (M, k) row indices into the database table
    distances: np.ndarray  # (M, k) signal distances (dB)


def knn_locate(
    db: FingerprintTable,
    queries: FingerprintTable,
    *,
    k: int = 9,
    fill: float = -105.0,
    exclude_within_s: float | None = None,
) -> Located:
    """Locate every row of ``queries`` against ``db`` (k-NN, Euclidean on dBm; rows NaN when unknown).

    Neighbours come from :class:`dungeon.localize.knn.KNNLocalizer` (ties to the first database
    row). ``exclude_within_s``: leave-one-out; a query may not use database rows with the same id
    or taken within that many seconds of it (the same walk past the same spot).
    """
    from dungeon.localize.knn import KNNLocalizer

    if len(db) == 0:
        raise EmptyDatabaseError("the database has no fingerprints to localize against")
    loc = KNNLocalizer(k=int(min(k, len(db))), fill=float(fill), calibrate=False).fit(db)
    kk = int(min(k, loc.n_fingerprints_ - (1 if exclude_within_s is not None else 0)))
    if kk < 1:
        raise EmptyDatabaseError("the database is too small for a leave-one-out check")
    exclude = None
    if exclude_within_s is not None:
        ids, times = loc.ids_, loc.times_
        qids, qt = np.asarray(queries.ids), np.asarray(queries.times, float)

        def exclude(i: int) -> np.ndarray:
            with np.errstate(invalid="ignore"):
                return np.flatnonzero((ids == qids[i]) | (np.abs(times - qt[i]) <= exclude_within_s))

    nb = loc.kneighbors(queries, k=kk, exclude=exclude)
    rows = nb.rows
    ok = (rows >= 0) & np.isfinite(nb.distances)
    safe = np.where(rows >= 0, rows, 0)
    w = ok / np.maximum(ok.sum(axis=1, keepdims=True), 1)
    pos = (loc.positions_[safe] * w[:, :, None]).sum(axis=1)
    floors = _majority(np.where(ok, loc.floors_[safe], loc.floors_[safe[:, :1]]))
    none = ~ok[:, 0]
    pos[none] = np.nan
    floors[none] = -1
    return Located(pos, floors, np.where(ok, loc.table_rows_[safe], -1), np.where(ok, nb.distances, np.nan))


def _majority(f: np.ndarray) -> np.ndarray:
    """Most common value per row; ties go to the value seen first (the nearest neighbour)."""
    vals = np.unique(f)
    hit = f[:, :, None] == vals[None, None, :]  # (M, k, V)
    counts = hit.sum(axis=1)
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), f.shape[1])
    best = counts == counts.max(axis=1, keepdims=True)
    return vals[np.where(best, first, f.shape[1] + 1).argmin(axis=1)]


def errors_2d(located: Located, truth: FingerprintTable) -> np.ndarray:
    """2-D error (m) of each located row against the true positions."""
    return np.linalg.norm(located.positions[:, :2] - truth.positions[:, :2], axis=1)
