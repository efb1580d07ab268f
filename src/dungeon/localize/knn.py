"""The k-NN fingerprint localizer (estimator style: ``fit`` on a table, ``predict`` on scans).

Distance: Minkowski ``p`` between filled signal vectors (missing AP = ``fill`` dBm), computed on the
shifted sparse representation of :mod:`dungeon.localize.features` (not heard = 0)::

    D(q, x) = sum_a |q_a - x_a|^p
            = sum_{a heard by q} |q_a|^p + sum_a |x_a|^p
              + sum_{a heard by both} (|q_a - x_a|^p - |q_a|^p - |x_a|^p)

so one query reads only the database columns of the APs it heard. Backends (same neighbours,
asserted by a test): ``sparse`` (that formula; single queries and any p), ``blas`` (p = 2 only,
batches as one matrix product), ``brute`` (plain sum over all columns; the reference), ``auto``.
Ties in distance go to the first database row in table order (the original code's rule).
In dBm with integer readings every backend is exact in float64, so ties are exact too.

Estimate: (weighted) mean of the k neighbours' positions; floor and building by (weighted) vote,
ties to the label of the nearer neighbour; with ``restrict_to_vote`` only the neighbours on the
voted building/floor are averaged; with ``cluster_radius`` R (metres) only the heaviest spatial
cluster of them is: each neighbour scores the weight of the neighbours within R (3-D) of it, the
top scorer (ties to the signal-nearest) anchors, and the neighbours within R of it are averaged.
Uncertainty: see :mod:`dungeon.localize.uncertainty`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from dungeon.errors import ConfigError, EmptyDatabaseError, InputError
from dungeon.localize.base import Estimate, Neighbour
from dungeon.localize.features import (RSSI_MAX, RSSI_MIN, ApVocabulary, SignalTransform,
                                       check_table_rssi, encode_dict_lists)
from dungeon.types import FingerprintTable

try:  # scipy's compiled sparse kernels: one C call instead of several numpy passes
    from scipy.sparse import _sparsetools as _st
except ImportError:  # pragma: no cover - other scipy layouts use the numpy paths
    _st = None

BACKENDS = ("auto", "sparse", "blas", "brute")
_CHUNK = 256  # queries per dense block in the 'blas' backend
_BLOCK_BYTES = 1 << 20  # sparse backend: distance block per chunk of queries (stays in cache)
_DENSE_CELLS_MAX = 8_000_000  # keep a dense copy of X^T (batch kernel) up to this many cells
_EXACT32 = float(1 << 24)  # integers below this are exact in float32
SPREAD_M = 5  # neighbours whose spread feeds the uncertainty (== uncertainty.SPREAD_NEIGHBOURS)


@dataclass(slots=True)
class Neighbours:
    """k-NN result for a batch: row indices into the fitted table and Minkowski distances."""

    rows: np.ndarray  # (n, k) int64, -1 where the query was unknown
    distances: np.ndarray  # (n, k) float64, NaN where unknown
    aps_used: np.ndarray  # (n,) int64 known APs heard by each query


class QueryBatch:
    """Encoded queries in CSR form (vocabulary columns, shifted values); a sequence of (cols, vals)."""

    __slots__ = ("indptr", "cols", "vals", "lengths")

    def __init__(self, indptr: np.ndarray, cols: np.ndarray, vals: np.ndarray) -> None:
        self.indptr, self.cols, self.vals = indptr, cols, vals
        self.lengths = np.diff(indptr)

    @staticmethod
    def from_pairs(pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> "QueryBatch":
        """From a list of (cols, vals)."""
        n = np.fromiter((len(c) for c, _ in pairs), dtype=np.int64, count=len(pairs))
        if not len(pairs):
            return QueryBatch(np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0))
        return QueryBatch(np.concatenate([[0], np.cumsum(n)]), np.concatenate([c for c, _ in pairs]),
                          np.concatenate([v for _, v in pairs]).astype(np.float64))

    def __len__(self) -> int:
        return len(self.lengths)

    def __getitem__(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.indptr[i], self.indptr[i + 1]
        return self.cols[a:b], self.vals[a:b]

    def __iter__(self):  # noqa: ANN204
        return (self[i] for i in range(len(self)))

    def take(self, rows: np.ndarray) -> "QueryBatch":
        """The queries ``rows`` as a new batch."""
        L = self.lengths[rows]
        total = int(L.sum())
        offs = np.repeat(self.indptr[rows] - (np.cumsum(L) - L), L) + np.arange(total)
        return QueryBatch(np.concatenate([[0], np.cumsum(L)]), self.cols[offs], self.vals[offs])


class KNNLocalizer:
    """k-NN over WiFi fingerprints. ``__init__`` only stores parameters (see module docs)."""

    def __init__(
        self,
        k: int = 1,
        p: float = 2.0,
        weights: str = "uniform",
        fill: float = -100.0,
        transform: str = "dbm",
        alpha: float = 24.0,
        beta: float = math.e,
        drop_empty_rows: bool = False,
        restrict_to_vote: bool = False,
        cluster_radius: float | None = None,
        backend: str = "auto",
        calibrate: bool = True,
        coverage: float = 0.68,
        calibration_leave_out_s: float = 30.0,
    ) -> None:
        self.k = k
        self.p = p
        self.weights = weights
        self.fill = fill
        self.transform = transform
        self.alpha = alpha
        self.beta = beta
        self.drop_empty_rows = drop_empty_rows
        self.restrict_to_vote = restrict_to_vote
        self.cluster_radius = cluster_radius
        self.backend = backend
        self.calibrate = calibrate
        self.coverage = coverage
        self.calibration_leave_out_s = calibration_leave_out_s

    # ------------------------------------------------------------------ parameters
    def get_params(self) -> dict[str, Any]:
        """The constructor parameters."""
        return {n: getattr(self, n) for n in (
            "k", "p", "weights", "fill", "transform", "alpha", "beta", "drop_empty_rows",
            "restrict_to_vote", "cluster_radius", "backend", "calibrate", "coverage", "calibration_leave_out_s")}

    def set_params(self, **params: Any) -> "KNNLocalizer":
        """Change parameters (refit afterwards)."""
        for n, v in params.items():
            if n not in self.get_params():
                raise ConfigError(f"unknown parameter {n!r}", field=n)
            setattr(self, n, v)
        return self

    def __repr__(self) -> str:
        return "KNNLocalizer(" + ", ".join(f"{n}={v!r}" for n, v in self.get_params().items()) + ")"

    def describe(self) -> str:
        """A short human-readable summary of the configuration."""
        parts = [f"k={self.k}", f"p={self.p:g}", self.weights, f"fill={self.fill:g}", self.transform]
        if self.drop_empty_rows:
            parts.append("drop-empty")
        if self.restrict_to_vote:
            parts.append("vote-restricted")
        if self.cluster_radius is not None:
            parts.append(f"cluster {self.cluster_radius:g} m")
        return " ".join(parts)

    def _check_params(self) -> None:
        if not isinstance(self.k, (int, np.integer)) or self.k < 1:
            raise ConfigError(f"k={self.k!r}: expected an integer >= 1", field="k")
        if not (isinstance(self.p, (int, float)) and math.isfinite(self.p) and self.p >= 1):
            raise ConfigError(f"p={self.p!r}: expected a Minkowski exponent >= 1", field="p")
        if self.weights not in ("uniform", "distance"):
            raise ConfigError(f"weights={self.weights!r}: expected 'uniform' or 'distance'",
                              field="weights")
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend={self.backend!r}: expected one of {', '.join(BACKENDS)}",
                              field="backend")
        if self.backend == "blas" and self.p != 2:
            raise ConfigError("backend 'blas' needs p = 2", field="backend")
        r = self.cluster_radius
        if r is not None and not (isinstance(r, (int, float)) and math.isfinite(r) and r > 0):
            raise ConfigError(f"cluster_radius={r!r}: expected a radius > 0 in metres, or None",
                              field="cluster_radius")
        if not 0 < self.coverage < 1:
            raise ConfigError(f"coverage={self.coverage!r}: expected a probability in (0, 1)",
                              field="coverage")

    # ------------------------------------------------------------------ fit
    def fit(self, table: FingerprintTable) -> "KNNLocalizer":
        """Learn the AP vocabulary and vectors of ``table``; calibrate the uncertainty."""
        self._check_params()
        self.transform_ = SignalTransform(self.transform, float(self.fill), self.alpha, self.beta)
        if len(table) == 0:
            raise EmptyDatabaseError("the fingerprint database is empty: nothing to localize against")
        check_table_rssi(table, "database")
        heard = ~np.isnan(table.rssi)
        keep_cols = heard.any(axis=0)  # vocabulary = APs the database heard
        rows = np.arange(len(table))
        if self.drop_empty_rows:
            rows = rows[heard.any(axis=1)]
        if len(rows) == 0 or not keep_cols.any():
            raise EmptyDatabaseError("no fingerprint of the database heard any access point")
        if self.k > len(rows):
            raise ConfigError(f"k={self.k} is larger than the database ({len(rows)} fingerprints)",
                              field="k")
        rssi = table.rssi[np.ix_(rows, np.flatnonzero(keep_cols))]
        self.vocabulary_ = ApVocabulary(np.asarray(table.bssids)[keep_cols])
        self.colmap_cache_ = None
        X = self.transform_.apply(rssi)  # (N, A) float64, 0 = not heard
        self.X_ = X
        self.rowpow_ = _pow(X, self.p).sum(axis=1)
        # column-compressed copy: for each AP the rows that heard it and their values
        nz_rows, nz_cols = np.nonzero(X.T)
        self.col_ptr_ = np.concatenate([[0], np.cumsum(np.bincount(nz_rows, minlength=X.shape[1]))])
        self.col_rows_ = nz_cols.astype(np.intp)
        self.col_vals_ = X.T[nz_rows, nz_cols]
        self.col_pow_ = _pow(self.col_vals_, self.p)
        self.col_len_ = np.diff(self.col_ptr_)
        # float32 is exact for integer-valued vectors (dBm with integer readings and fill) whose
        # partial sums stay below 2**24: then the batch kernel runs in float32 (half the memory
        # traffic) and returns exactly the float64 distances
        self.rowpow_sqrt_max_ = float(np.sqrt(self.rowpow_.max()))
        self.exact32_ = bool(np.array_equal(X, np.round(X)) and self.rowpow_sqrt_max_ ** 2 < _EXACT32 / 4)
        dense_ok = len(X) <= 8192 and X.size <= _DENSE_CELLS_MAX
        self.XT_ = (np.ascontiguousarray(X.T, dtype=np.float32 if self.exact32_ else np.float64)
                    if dense_ok else None)
        import scipy.sparse as sp

        # the same column-compressed arrays, seen as X^T in CSR form (A x N) for batch products
        self.XTs_ = sp.csr_matrix((self.col_vals_, self.col_rows_.astype(np.int32),
                                   self.col_ptr_.astype(np.int32)), shape=(X.shape[1], X.shape[0]))
        self.arange_ = np.arange(len(self.col_rows_) + 1, dtype=np.intp)
        self.positions_ = np.asarray(table.positions, dtype=np.float64)[rows]
        self.floors_ = np.asarray(table.floors, dtype=np.int64)[rows]
        self.buildings_ = np.asarray(table.buildings, dtype=np.int64)[rows]
        self.ids_ = np.asarray(table.ids, dtype=np.int64)[rows]
        self.times_ = np.asarray(table.times, dtype=np.float64)[rows]
        self.survey_ids_ = None if table.survey_ids is None else np.asarray(table.survey_ids)[rows]
        self.table_rows_ = rows
        self.n_fingerprints_ = len(rows)
        self.multi_floor_ = len(np.unique(self.floors_)) > 1
        self.multi_building_ = len(np.unique(self.buildings_)) > 1
        self._prepare_fast()
        self.uncertainty_ = None
        if self.calibrate:
            from dungeon.localize.uncertainty import UncertaintyModel

            self.uncertainty_ = UncertaintyModel.fit_internal(self, self.coverage,
                                                             self.calibration_leave_out_s)
        return self

    def _prepare_fast(self) -> None:
        """Plain-Python and int32 copies for the single-query path (no numpy on tiny arrays)."""
        self.col_rows32_ = self.col_rows_.astype(np.int32)
        self.col_ptr32_ = self.col_ptr_.astype(np.int32)
        ptr = self.col_ptr_.tolist()
        self.col_span_ = [(ptr[c], ptr[c + 1]) for c in range(len(ptr) - 1)]
        self.positions_list_ = self.positions_.tolist()
        self.floors_list_ = self.floors_.tolist()
        self.buildings_list_ = self.buildings_.tolist()
        self.ids_list_ = self.ids_.tolist()
        # the transform of every integer dBm, computed by the same numpy code as the database
        ints = np.arange(int(RSSI_MIN), int(RSSI_MAX) + 1, dtype=np.float64)
        self.lut_ = dict(zip(ints.tolist(), self.transform_.apply_heard(ints).tolist()))
        self.lut_get_ = self.lut_.get
        # p = 2 single queries through scipy's compiled CSR kernels (else the numpy formula)
        self.sparse_one_ = _st is not None and self.p == 2 and len(self.col_rows_) < 2**31 - 1

    def _fitted(self) -> None:
        if not hasattr(self, "X_"):
            raise ConfigError("the localizer is not fitted: call fit(table) first")

    # ------------------------------------------------------------------ encoding
    def _encode_scan(self, scan: Any) -> tuple[np.ndarray, np.ndarray]:
        """(columns, shifted values) of the known APs a scan heard (validated)."""
        cols, dbm, _ = self.vocabulary_.encode(scan)
        vals = self.transform_.apply_heard(dbm)
        if self.transform != "dbm" or (vals == 0).any():
            keep = vals != 0
            if not keep.all():
                cols, vals = cols[keep], vals[keep]
        return cols, vals

    def _encode_table(self, table: FingerprintTable) -> QueryBatch:
        """Each row of a table as (columns, shifted values) in this vocabulary.

        One pass finds the heard cells; validation and the transform run on those values only.
        """
        R = table.rssi
        r_idx, c_idx = np.nonzero(~np.isnan(R))
        x = R[r_idx, c_idx].astype(np.float64)
        if len(x) and not (x.min() >= RSSI_MIN and x.max() <= RSSI_MAX):
            check_table_rssi(table, "query table")  # raises, naming the first bad cell
        cache = getattr(self, "colmap_cache_", None)  # the same header again (batches of one file)
        if cache is not None and cache[0] == table.bssids:
            cols = cache[1]
        else:
            cols = self.vocabulary_.columns_of(table.bssids)
            self.colmap_cache_ = (list(table.bssids), cols)
        cmap = cols[c_idx]
        keep = cmap >= 0
        v = self.transform_.apply_heard(x[keep])
        r_idx, cmap = r_idx[keep], cmap[keep]
        nz = v != 0
        if not nz.all():
            v, r_idx, cmap = v[nz], r_idx[nz], cmap[nz]
        counts = np.bincount(r_idx, minlength=len(R))
        indptr = np.zeros(len(R) + 1, dtype=np.int64)
        np.cumsum(counts, out=indptr[1:])
        return QueryBatch(indptr, cmap, v)

    def _encode_many(self, scans: Any) -> QueryBatch:
        if isinstance(scans, FingerprintTable):
            return self._encode_table(scans)
        out = []
        for i, s in enumerate(scans):
            try:
                out.append(self._encode_scan(s))
            except InputError as exc:
                raise InputError(f"scan {i}: {exc.message}", field=exc.field) from None
        return QueryBatch.from_pairs(out)

    # ------------------------------------------------------------------ distances
    def _sparse_dist(self, cols: np.ndarray, vals: np.ndarray, const: bool = True) -> np.ndarray:
        """p-th power distances of one encoded query to every row (reads only its columns).

        With ``const`` False the query's own term sum|q|^p (equal for every row) is left out.
        """
        starts = self.col_ptr_[cols]
        lengths = self.col_len_[cols]
        total = int(lengths.sum())
        if total:
            offs = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths)
            offs += self._arange(total)
            rows = self.col_rows_[offs]
            if self.p == 2:
                corr = np.repeat(vals * -2.0, lengths)
                corr *= self.col_vals_[offs]
            else:
                sv = np.repeat(vals, lengths)
                corr = _pow(sv - self.col_vals_[offs], self.p) - _pow(sv, self.p) - self.col_pow_[offs]
            d = np.bincount(rows, corr, minlength=self.n_fingerprints_)
            d += self.rowpow_
        else:
            d = self.rowpow_.copy()
        if const:
            d += _pow(vals, self.p).sum()
        return d

    def _arange(self, n: int) -> np.ndarray:
        if len(self.arange_) < n:
            self.arange_ = np.arange(max(n, 2 * len(self.arange_)), dtype=np.intp)
        return self.arange_[:n]

    def _sparse_block(self, enc: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """(n, N) p-th power distances of a block of queries (sparse x sparse product for p = 2)."""
        n, N = len(enc), self.n_fingerprints_
        if self.p == 2:
            import scipy.sparse as sp

            if not isinstance(enc, QueryBatch):
                enc = QueryBatch.from_pairs(enc)
            nq, V = enc.lengths, enc.vals
            S = sp.csr_matrix((V.copy(), enc.cols, enc.indptr), shape=(n, self.X_.shape[1]))
            D = np.add(self.rowpow_[None, :],
                       np.bincount(np.repeat(np.arange(n), nq), V * V, minlength=n)[:, None])
            S.data *= -2.0
            if not _product_into(S, self.XTs_, D):
                D += (S @ self.XTs_).toarray()
            return D
        if not isinstance(enc, QueryBatch):
            enc = QueryBatch.from_pairs(enc)
        nq, C, V = enc.lengths, enc.cols, enc.vals
        qi = np.repeat(np.arange(n, dtype=np.int64), nq)
        starts = self.col_ptr_[C]
        L = self.col_len_[C]
        total = int(L.sum())
        offs = np.repeat(starts - (np.cumsum(L) - L), L)
        offs += self._arange(total)
        flat = np.repeat(qi * N, L)
        flat += self.col_rows_[offs]
        if self.p == 2:
            w = np.repeat(V * -2.0, L)
            w *= self.col_vals_[offs]
        else:
            sv = np.repeat(V, L)
            w = _pow(sv - self.col_vals_[offs], self.p) - _pow(sv, self.p) - self.col_pow_[offs]
        D = np.bincount(flat, w, minlength=n * N).reshape(n, N)
        D += self.rowpow_[None, :]
        D += np.bincount(qi, _pow(V, self.p), minlength=n)[:, None]
        return D

    def _dense_queries(self, enc: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        Q = np.zeros((len(enc), self.X_.shape[1]))
        for i, (c, v) in enumerate(enc):
            Q[i, c] = v
        return Q

    def _block_dist(self, enc: Sequence[tuple[np.ndarray, np.ndarray]], backend: str) -> np.ndarray:
        """(n, N) p-th power distances for a block of encoded queries."""
        if backend == "sparse":
            return self._sparse_block(enc)
        Q = self._dense_queries(enc)
        if backend == "blas":
            qn = np.einsum("ij,ij->i", Q, Q)
            d = Q @ self.X_.T
            d *= -2.0
            d += qn[:, None]
            d += self.rowpow_[None, :]
            return d
        # brute: the plain definition over every column
        return np.stack([_pow(q[None, :] - self.X_, self.p).sum(axis=1) for q in Q])

    def _pick_backend(self, n: int) -> str:
        if self.backend != "auto":
            return self.backend
        if self.p != 2 or n < 8:
            return "sparse"
        # dense GEMM pays when scans are dense relative to the vocabulary
        density = len(self.col_rows_) / max(1, self.X_.size)
        return "blas" if density > 0.25 else "sparse"

    def kneighbors(self, scans: Any, k: int | None = None, backend: str | None = None,
                   exclude: Any = None) -> Neighbours:
        """The k nearest rows of each scan (rows into the fitted table, distances)."""
        self._fitted()
        k = self.k if k is None else int(k)
        if k < 1 or k > self.n_fingerprints_:
            raise ConfigError(f"k={k} must be in [1, {self.n_fingerprints_}] (database size)", field="k")
        enc = self._encode_many(scans)
        return self._kneighbors_encoded(enc, k, backend or self._pick_backend(len(enc)), exclude)

    def _kneighbors_encoded(self, enc: Any, k: int, backend: str, exclude: Any = None) -> Neighbours:
        if not isinstance(enc, QueryBatch):
            enc = QueryBatch.from_pairs(enc)
        n = len(enc)
        rows = np.full((n, k), -1, dtype=np.int64)
        dist = np.full((n, k), np.nan)
        aps = enc.lengths.astype(np.int64)
        known = np.flatnonzero(aps > 0)
        if not len(known):
            return Neighbours(rows, dist, aps)
        if backend == "sparse" and self.p == 2 and _st is not None:
            blocks = self._p2_blocks(enc if len(known) == n else enc.take(known))
        else:
            blocks = self._generic_blocks(enc, known, backend)
        for s, e, D in blocks:
            blk = known[s:e]
            if exclude is not None:
                for j, i in enumerate(blk.tolist()):
                    ex = exclude(i)
                    if ex is not None:
                        D[j, ex] = np.inf
            r, dv = _topk_values(D, k)
            rows[blk] = r
            dist[blk] = _root(dv.astype(np.float64, copy=False), self.p)
        return Neighbours(rows, dist, aps)

    def _generic_blocks(self, enc: QueryBatch, known: np.ndarray, backend: str):  # noqa: ANN202
        """(start, end, distances) over chunks of the known queries (any backend, any p)."""
        if backend == "sparse":
            chunk = int(np.clip((_BLOCK_BYTES * 4) // (8 * self.n_fingerprints_), 8, 4096))
        else:
            chunk = _CHUNK
        for s in range(0, len(known), chunk):
            blk = known[s:s + chunk]
            yield s, s + len(blk), self._block_dist(enc.take(blk), backend)

    def _p2_blocks(self, enc: QueryBatch):  # noqa: ANN202
        """p = 2 'sparse' backend: (start, end, distances) over cache-sized chunks of queries.

        ``D = |x|^2 + |q|^2 - 2 Q X^T`` with the sparse queries Q (CSR) times either the dense
        X^T (``csr_matvecs``: small databases) or the sparse X^T (``csr_matmat`` then
        ``csr_todense``: large ones), both scipy's compiled kernels. In float32 when every value
        is an integer and every partial sum stays below 2**24, where float32 is exact (so the
        neighbours and distances are exactly those of float64), else float64.
        """
        n, N = len(enc), self.n_fingerprints_
        V = enc.vals
        qn = np.bincount(np.repeat(np.arange(n), enc.lengths), V * V, minlength=n)
        dense = self.XT_
        dt = np.float64
        if dense is not None and dense.dtype == np.float32:
            exact = (np.array_equal(V, np.round(V))
                     and (self.rowpow_sqrt_max_ + math.sqrt(float(qn.max()))) ** 2 < _EXACT32)
            if exact:
                dt = np.float32
            else:
                dense = None
        itemsize = np.dtype(dt).itemsize
        chunk = int(np.clip(_BLOCK_BYTES // (itemsize * N), 8, 4096))
        if N * chunk >= 2**31 - 1:
            chunk = max(1, (2**31 - 2) // N)
        ip = enc.indptr
        cols32 = enc.cols.astype(np.int32)
        w = (V * -2.0).astype(dt, copy=False)
        rp = self.rowpow_.astype(dt, copy=False)
        qd = qn.astype(dt, copy=False)
        A = self.X_.shape[1]
        xt_flat = dense.ravel() if dense is not None else None
        if dense is None:
            bp, bj, bx = self.col_ptr32_, self.col_rows32_, self.col_vals_
            Cp = np.empty(chunk + 1, dtype=np.int32)
            Cj = np.empty(chunk * N, dtype=np.int32)
            Cx = np.empty(chunk * N, dtype=np.float64)
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            M = e - s
            a, b = int(ip[s]), int(ip[e])
            sp_ = (ip[s:e + 1] - a).astype(np.int32)
            D = np.empty((M, N), dtype=dt)
            np.add(rp[None, :], qd[s:e, None], out=D)
            if dense is not None:
                _st.csr_matvecs(M, A, N, sp_, cols32[a:b], w[a:b], xt_flat, D.ravel())
            else:
                _st.csr_matmat(M, N, sp_, cols32[a:b], w[a:b], bp, bj, bx, Cp, Cj, Cx)
                _st.csr_todense(M, N, Cp, Cj, Cx, D)
            yield s, e, D

    # ------------------------------------------------------------------ estimates
    def _weights(self, d: np.ndarray) -> np.ndarray:
        if self.weights == "uniform":
            return np.ones_like(d)
        return 1.0 / np.maximum(d, 1e-9)

    def _estimate_arrays(self, nb: Neighbours, k: int) -> dict[str, np.ndarray]:
        """Positions, floors, buildings from neighbours (first k columns)."""
        n = len(nb.rows)
        pos = np.full((n, 3), np.nan)
        floors = np.full(n, -1, dtype=np.int64)
        blds = np.full(n, -1, dtype=np.int64)
        # a row is usable when found and not excluded (leave-out protocols give excluded rows
        # an infinite distance: they get no weight; a query whose every neighbour is excluded
        # is unknown)
        ok = (nb.rows[:, 0] >= 0) & np.isfinite(nb.distances[:, 0])
        r = nb.rows[ok, :k]
        dk = nb.distances[ok, :k]
        w = self._weights(dk)
        fin = np.isfinite(dk)
        if not fin.all():
            w = w * fin
        f = self.floors_[r]
        b = self.buildings_[r]
        bv = _vote(b, w)
        fv = _vote(f, w * (b == bv[:, None]))  # floor among the voted building's neighbours
        mask = np.ones_like(w, dtype=bool)
        if self.restrict_to_vote:
            mask = (b == bv[:, None]) & (f == fv[:, None])
        ww = w * mask
        P = self.positions_[r]
        if self.cluster_radius is not None and k > 1:
            ww = ww * _cluster_mask(P, ww, float(self.cluster_radius))
        pos[ok] = np.einsum("nk,nkd->nd", ww, P) / ww.sum(axis=1, keepdims=True)
        floors[ok] = fv
        blds[ok] = bv
        return {"positions": pos, "floors": floors, "buildings": blds, "known": ok}

    def predict_arrays(self, scans: Any, backend: str | None = None,
                       exclude: Callable[[int], np.ndarray | None] | None = None) -> dict[str, np.ndarray]:
        """Batch estimates as arrays: positions (n,3), floors, buildings, known, uncertainty_m.

        ``exclude(i)`` may return a boolean mask over the fitted rows that query i must not use
        (leave-out protocols).
        """
        self._fitted()
        enc = self._encode_many(scans)
        m = self._search_k()
        nb = self._kneighbors_encoded(enc, m, backend or self._pick_backend(len(enc)), exclude)
        est = self._estimate_arrays(nb, self.k)
        est["neighbours"] = nb
        est["uncertainty_m"] = (self.uncertainty_.predict(self, nb, est["positions"])
                                if self.uncertainty_ is not None else np.full(len(enc), np.nan))
        est["aps_used"] = nb.aps_used
        return est

    def _search_k(self) -> int:
        m = self.k
        if self.uncertainty_ is not None:
            m = max(m, SPREAD_M)
        return min(m, self.n_fingerprints_)

    def predict(self, scans: Sequence[Mapping[str, float]] | FingerprintTable,
                backend: str | None = None) -> list[Estimate]:
        """One :class:`Estimate` per scan (an explicit unknown when no AP is known)."""
        a = self.predict_arrays(scans, backend)
        return [self._make_estimate(a, i) for i in range(len(a["known"]))]

    def _make_estimate(self, a: dict, i: int) -> Estimate:
        nb: Neighbours = a["neighbours"]
        if not a["known"][i]:
            return Estimate.unknown("no access point of the scan is in the database",
                                    int(nb.aps_used[i]))
        k = self.k
        d = nb.distances[i, :k]
        w = self._weights(d)
        w = w / w.sum()
        neigh = tuple(Neighbour(int(self.ids_[r]), float(dd), float(ww))
                      for r, dd, ww in zip(nb.rows[i, :k], d, w))
        return Estimate(True, a["positions"][i].copy(), int(a["floors"][i]), int(a["buildings"][i]),
                        float(a["uncertainty_m"][i]), neigh, int(nb.aps_used[i]))

    def predict_one(self, scan: Any) -> Estimate:
        """One scan: sparse fast path (reads only the columns of the APs it heard)."""
        try:
            lut_get = self.lut_get_
        except AttributeError:
            self._fitted()
            self._prepare_fast()  # fitted by an older version of this class
            lut_get = self.lut_get_
        fast = encode_dict_lists(self.vocabulary_.index, scan) if type(scan) is dict else None
        vals: Any = None
        if fast is not None:
            cols, dbm = fast
            vals = list(map(lut_get, dbm))  # the database's own transform of integer dBm
            if None in vals:
                vals = None
            elif 0.0 in vals:  # at or below the fill: not heard
                keep = [i for i, v in enumerate(vals) if v != 0.0]
                cols, vals = [cols[i] for i in keep], [vals[i] for i in keep]
        if vals is None:
            ca, va = self._encode_scan(scan)
            cols, vals = ca.tolist(), va.tolist()
        h = len(cols)
        if h == 0:
            return Estimate.unknown("no access point of the scan is in the database", 0)
        p = self.p
        if p == 2:
            const = sum([v * v for v in vals])
        else:
            const = float(_pow(np.asarray(vals), p).sum())
        if self.sparse_one_:
            d = self._sparse_dist_one(cols, vals)
        else:
            d = self._sparse_dist(np.asarray(cols, dtype=np.intp), np.asarray(vals, dtype=np.float64),
                                  const=False)
        m = self._search_k()
        k = self.k
        if m == 1:
            i = d.argmin().item()
            r, dd = [i], [d.item(i)]
        elif m <= 16:
            r, dd = _argmin_k(d, m)
        else:
            r = _topk1(d, m)
            dd = d[r].tolist()
        if p == 2:
            dist = [math.sqrt(x + const) if x + const > 0.0 else 0.0 for x in dd]
        else:
            dist = _root(np.asarray(dd) + const, p).tolist()
        P = self.positions_list_
        ids = self.ids_list_
        if k == 1:
            i = r[0]
            pos_l = P[i]
            floor, bld = self.floors_list_[i], self.buildings_list_[i]
            neigh = (Neighbour(ids[i], dist[0], 1.0),)
        else:
            rk, dk = r[:k], dist[:k]
            w = [1.0] * k if self.weights == "uniform" else [1.0 / (x if x > 1e-9 else 1e-9) for x in dk]
            B, F = self.buildings_list_, self.floors_list_
            ww = w
            if self.multi_building_ or self.multi_floor_:
                blds = [B[i] for i in rk]
                floors = [F[i] for i in rk]
                bld = _vote1(blds, w)
                floor = _vote1(floors, [wi if b == bld else 0.0 for wi, b in zip(w, blds)])
                if self.restrict_to_vote:
                    ww = [wi if (b == bld and f == floor) else 0.0 for wi, b, f in zip(w, blds, floors)]
            else:  # one building, one floor: every vote is unanimous
                bld, floor = B[rk[0]], F[rk[0]]
            if self.cluster_radius is not None:
                ww = _cluster_lists([P[i] for i in rk], ww, float(self.cluster_radius))
            px = py = pz = 0.0
            for wi, i in zip(ww, rk):
                x, y, z = P[i]
                px += wi * x
                py += wi * y
                pz += wi * z
            tw = sum(ww)
            pos_l = [px / tw, py / tw, pz / tw]
            sw = sum(w)
            neigh = tuple([Neighbour(ids[i], di, wi / sw) for i, di, wi in zip(rk, dk, w)])
        unc = float("nan")
        if self.uncertainty_ is not None:
            unc = self.uncertainty_.radius_lists([P[i] for i in r[:SPREAD_M]], pos_l,
                                                 self.cluster_radius is not None)
        return Estimate(True, np.array(pos_l), floor, bld, unc, neigh, h)

    def _sparse_dist_one(self, cols: list[int], vals: list[float]) -> np.ndarray:
        """p = 2 distances minus the query's own term, with one compiled call (scipy's ``csc_matvec``).

        ``d = |x|^2 - 2 q.x`` accumulates ``-2 q_a x_a`` over the stored entries of the heard
        APs' columns only. The kernel walks columns ``j`` over ``ptr[j]..ptr[j+1]``; it is handed
        the pairs ``(start, end)`` of the heard columns in descending column order, so that the
        ranges between two pairs are empty (their weight is 0 anyway): no gather, no copy.
        """
        se = self.col_span_
        ap: list[int] = []
        xs: list[float] = []
        for c, v in sorted(zip(cols, vals), reverse=True):
            ap += se[c]
            xs.append(-2.0 * v)
            xs.append(0.0)
        d = self.rowpow_.copy()
        _st.csc_matvec(self.n_fingerprints_, len(xs) - 1, np.array(ap, dtype=np.int32), self.col_rows32_,
                       self.col_vals_, np.array(xs), d)
        return d


# ---------------------------------------------------------------------- helpers

def _pow(x: np.ndarray, p: float) -> np.ndarray:
    if p == 2:
        return x * x
    if p == 1:
        return np.abs(x)
    return np.abs(x) ** p


def _root(d: np.ndarray, p: float) -> np.ndarray:
    d = np.maximum(d, 0.0)
    if p == 2:
        return np.sqrt(d)
    if p == 1:
        return d
    return d ** (1.0 / p)


def _argmin_k(d: np.ndarray, k: int) -> tuple[list[int], list[float]]:
    """The k smallest of one row by repeated argmin (ties to the first row); overwrites ``d``."""
    rows, vals = [], []
    inf = math.inf
    for _ in range(min(k, len(d))):
        i = d.argmin().item()
        rows.append(i)
        vals.append(d.item(i))
        d[i] = inf
    return rows, vals


def _topk1(d: np.ndarray, k: int) -> list[int]:
    """:func:`_topk` for one row, with fewer array passes."""
    if k >= len(d):
        return np.argsort(d, kind="stable")[:k].tolist()
    kth = np.partition(d, k - 1)[k - 1]
    cand = np.flatnonzero(d <= kth)  # ascending row order, so a stable sort keeps ties first
    return cand[np.argsort(d[cand], kind="stable")[:k]].tolist()


def _topk(D: np.ndarray, k: int) -> np.ndarray:
    """Column indices of the k smallest per row, ordered by (value, index): ties to the first row."""
    n, N = D.shape
    if k == 1:
        return np.argmin(D, axis=1)[:, None]
    if k >= N:
        return np.argsort(D, axis=1, kind="stable")[:, :k]
    # k candidates per row; exact unless another entry ties with the k-th value (then redo the row)
    part = np.argpartition(D, k - 1, axis=1)[:, :k]
    pv = np.take_along_axis(D, part, axis=1)
    kth = pv.max(axis=1)
    ties = np.flatnonzero(np.count_nonzero(D <= kth[:, None], axis=1) > k)
    out = np.take_along_axis(part, np.lexsort((part, pv), axis=1), axis=1).astype(np.int64)
    if len(ties):
        out[ties] = _topk_exact(D[ties], k, kth[ties])
    return out


def _topk_values(D: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_topk` and the values; small k by repeated argmin (first index wins ties, so the
    order is exactly (value, index)); overwrites the selected entries of ``D`` with inf."""
    n, N = D.shape
    if k > 8 or k >= N:
        r = _topk(D, k)
        return r, np.take_along_axis(D, r, axis=1)
    rows = np.empty((n, k), dtype=np.int64)
    vals = np.empty((n, k), dtype=D.dtype)
    ar = np.arange(n)
    for j in range(k):
        i = D.argmin(axis=1)
        rows[:, j] = i
        vals[:, j] = D[ar, i]
        if j + 1 < k:
            D[ar, i] = np.inf
    return rows, vals


def _topk_exact(D: np.ndarray, k: int, kth: np.ndarray) -> np.ndarray:
    """:func:`_topk` for rows whose k-th value ``kth`` is known, via every entry up to it."""
    n = len(D)
    rr, cc = np.nonzero(D <= kth[:, None])  # row-major: columns ascending within a row
    order = np.lexsort((cc, D[rr, cc], rr))  # by row, then distance, then column (ties first)
    rr, cc = rr[order], cc[order]
    rank = np.arange(len(rr)) - np.searchsorted(rr, np.arange(n))[rr]
    sel = rank < k
    out = np.empty((n, k), dtype=np.int64)
    out[rr[sel], rank[sel]] = cc[sel]
    return out


def _product_into(S: Any, B: Any, D: np.ndarray) -> bool:
    """D += S @ B for CSR S, B, without the symbolic pass (scipy's kernels); False if unavailable."""
    try:
        from scipy.sparse import _sparsetools as st
    except ImportError:  # pragma: no cover - other scipy layouts use the public path
        return False
    M, N = D.shape
    if M * N >= 2**31 - 1:
        return False
    i32 = np.int32
    Cp = np.empty(M + 1, dtype=i32)
    Cj = np.empty(M * N, dtype=i32)
    Cx = np.empty(M * N, dtype=np.float64)
    try:
        st.csr_matmat(M, N, S.indptr.astype(i32), S.indices.astype(i32), S.data,
                      B.indptr.astype(i32, copy=False), B.indices.astype(i32, copy=False), B.data,
                      Cp, Cj, Cx)
        st.csr_todense(M, N, Cp, Cj, Cx, D)
    except (TypeError, ValueError, AttributeError):  # pragma: no cover
        return False
    return True


def _cluster_mask(P: np.ndarray, w: np.ndarray, radius: float) -> np.ndarray:
    """(n, k) which neighbours form each query's heaviest spatial cluster.

    Each neighbour j with weight > 0 scores the total weight of the neighbours within ``radius``
    metres (3-D) of it; the best-scoring one (ties to the earliest, i.e. signal-nearest) is the
    anchor, and the neighbours within ``radius`` of the anchor are kept.
    """
    d = P[:, :, None, :] - P[:, None, :, :]
    near = (d * d).sum(axis=3) <= radius * radius  # (n, k, k)
    score = np.einsum("nij,nj->ni", near, w)
    score[w <= 0] = -1.0
    best = score.max(axis=1, keepdims=True)
    anchor = np.argmax(score >= best * (1 - 1e-12), axis=1)
    return near[np.arange(len(P)), anchor]


def _cluster_lists(P: list, w: list[float], radius: float) -> list[float]:
    """:func:`_cluster_mask` for one query in plain Python: the weights outside the cluster zeroed."""
    r2 = radius * radius
    k = len(P)
    near = [[True] * k for _ in range(k)]
    for i in range(k):  # symmetric: each pair once
        a, ni = P[i], near[i]
        for j in range(i + 1, k):
            ni[j] = near[j][i] = _sq3(a, P[j]) <= r2
    score = [sum([wj for wj, nj in zip(w, near[i]) if nj]) if w[i] > 0 else -1.0 for i in range(k)]
    best = max(score)
    anchor = next(i for i in range(k) if score[i] >= best * (1 - 1e-12))
    return [wj if nj else 0.0 for wj, nj in zip(w, near[anchor])]


def _sq3(a: Sequence[float], b: Sequence[float]) -> float:
    """Squared 3-D distance with numpy's order of operations."""
    x, y, z = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    return x * x + y * y + z * z


def _vote1(labels: list[int], w: list[float]) -> int:
    """Weighted majority of one neighbour list; ties to the earliest (nearest) neighbour."""
    score: dict[int, float] = {}
    for lab, wi in zip(labels, w):
        score[lab] = score.get(lab, 0.0) + wi
    best = max(score.values())
    for lab in labels:
        if score[lab] >= best * (1 - 1e-12):
            return lab
    return labels[0]


def _vote(labels: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted majority label per row; ties go to the label of the earliest (nearest) neighbour."""
    n, k = labels.shape
    if k == 1:
        return labels[:, 0].copy()
    same = labels[:, :, None] == labels[:, None, :]  # (n, k, k)
    score = np.einsum("nij,nj->ni", same, w)
    best = score.max(axis=1, keepdims=True)
    first = np.argmax(score >= best * (1 - 1e-12), axis=1)  # earliest neighbour with top score
    return labels[np.arange(n), first]


# ---------------------------------------------------------------------- presets

def paper_localizer(**overrides: Any) -> KNNLocalizer:
    """The paper's configuration: 1-NN, Euclidean on dBm, missing = -100 (report 3-D error)."""
    params: dict[str, Any] = dict(k=1, p=2.0, weights="uniform", fill=-100.0, transform="dbm")
    params.update(overrides)
    return KNNLocalizer(**params)


def best_localizer(**overrides: Any) -> KNNLocalizer:
    """The recommended configuration: better than the paper's 1-NN on the main split of all four
    benchmark protocols (``dungeon benchmark``).

    Exponential signal representation (alpha = 30 dB), 5 neighbours weighted by inverse signal
    distance, missing = -100 dBm, database rows that heard nothing dropped, position averaged over
    the neighbours on the voted building and floor. Chosen from a grid of about 20 settings
    evaluated on those same protocols (so its margin is optimistic by the selection).
    """
    params: dict[str, Any] = dict(k=5, p=2.0, weights="distance", fill=-100.0, transform="exponential",
                                  alpha=30.0, drop_empty_rows=True, restrict_to_vote=True)
    params.update(overrides)
    return KNNLocalizer(**params)
