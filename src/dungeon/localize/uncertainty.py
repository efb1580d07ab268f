"""Calibrated uncertainty radius for k-NN estimates.

``Estimate.uncertainty_m`` is a horizontal (x, y) radius meant to contain the true position with
probability ``coverage`` (default 0.68). How it is calibrated, at ``fit`` time, on the database
itself (no test data is used):

1. Up to 800 database rows (fixed seed) act as held-out queries. For each, the database rows that
   could be the *same* measurement are left out: rows of the same survey within
   ``leave_out_s`` seconds (default 30 s: cached WiFi scans repeat for seconds), and rows at the
   identical position (repeated captures at one reference point, as in UJIIndoorLoc).
2. Each query is localized against the rest; its error and a *spread score* are recorded. The score
   is the median horizontal distance from the estimate to the positions of the
   ``SPREAD_NEIGHBOURS`` signal-nearest fingerprints: when they disagree on where they are, the
   estimate is less certain. With a ``cluster_radius`` (the estimate sits on one spatial cluster
   of the neighbours) the *mean* distance is used instead, so neighbours left outside the
   cluster still widen the radius. Excluded rows (infinite signal distance) do not count.
3. The scores are cut into quantile bins; in each bin the ``coverage``-quantile of the errors is
   taken, made non-decreasing in the score, and interpolated linearly between bin centres.

The radius is only as honest as the held-out proxy: the evaluation reports the measured fraction
of test errors inside it (``coverage_measured``) on each benchmark.
"""

from __future__ import annotations

import math
import warnings
from bisect import bisect_right
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    from dungeon.localize.knn import KNNLocalizer, Neighbours

SPREAD_NEIGHBOURS = 5  # keep equal to knn.SPREAD_M
MAX_QUERIES = 800
MIN_QUERIES = 20
SEED = 20231206


def _interp(x: float, xp: list[float], fp: list[float]) -> float:
    """``np.interp`` for one point, with numpy's arithmetic (so results are identical)."""
    n = len(xp)
    if x != x:
        return x
    if x < xp[0]:
        return fp[0]
    if x > xp[-1]:
        return fp[-1]
    j = bisect_right(xp, x) - 1
    if j >= n - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    r = slope * (x - xp[j]) + fp[j]
    if r != r:
        r = slope * (x - xp[j + 1]) + fp[j + 1]
        if r != r and fp[j] == fp[j + 1]:
            r = fp[j]
    return r


def spread_score(loc: "KNNLocalizer", nb: "Neighbours", positions: np.ndarray) -> np.ndarray:
    """Median horizontal distance from each estimate to its signal-nearest fingerprints."""
    n = len(nb.rows)
    out = np.full(n, np.nan)
    ok = nb.rows[:, 0] >= 0
    if ok.any():
        m = min(SPREAD_NEIGHBOURS, nb.rows.shape[1])
        p = loc.positions_[nb.rows[ok, :m], :2]
        dist = np.linalg.norm(p - positions[ok, None, :2], axis=2)
        use_mean = getattr(loc, "cluster_radius", None) is not None
        fin = np.isfinite(nb.distances[ok, :m])
        if fin.all():
            out[ok] = dist.mean(axis=1) if use_mean else np.median(dist, axis=1)
        else:  # leave-out protocols: excluded neighbours do not count
            dist[~fin] = np.nan
            with warnings.catch_warnings():  # all-NaN rows (every neighbour excluded) stay NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                out[ok] = np.nanmean(dist, axis=1) if use_mean else np.nanmedian(dist, axis=1)
    return out


@dataclass(slots=True)
class UncertaintyModel:
    """Piecewise-linear map: spread score -> error radius at the stated coverage."""

    coverage: float
    centres: np.ndarray  # bin centres (score)
    radii: np.ndarray  # radius per bin, non-decreasing
    n_calibration: int

    def predict(self, loc: "KNNLocalizer", nb: "Neighbours", positions: np.ndarray) -> np.ndarray:
        """Radius (m) for each estimate; NaN where unknown."""
        s = spread_score(loc, nb, positions)
        out = np.full(len(s), np.nan)
        ok = np.isfinite(s)
        out[ok] = np.interp(s[ok], self.centres, self.radii)
        return out

    _lists: tuple | None = field(default=None, repr=False, compare=False)

    def radius_one(self, neighbour_positions: np.ndarray, position: np.ndarray, mean: bool = False) -> float:
        """Radius for one estimate from its (up to SPREAD_NEIGHBOURS) nearest fingerprints."""
        dx = neighbour_positions[:, :2] - position[:2]
        dd = np.sqrt((dx * dx).sum(axis=1))
        s = float(dd.mean() if mean else np.median(dd))
        return float(np.interp(s, self.centres, self.radii))

    def radius_lists(self, neighbour_positions: Sequence[Sequence[float]], position: Sequence[float],
                     mean: bool = False) -> float:
        """:meth:`radius_one` in plain Python (same arithmetic, same result; for one query)."""
        x, y = position[0], position[1]
        ds = [math.sqrt((p[0] - x) * (p[0] - x) + (p[1] - y) * (p[1] - y)) for p in neighbour_positions]
        n = len(ds)
        if mean:
            s = sum(ds) / n
        else:
            ds.sort()
            s = ds[n // 2] if n % 2 else (ds[n // 2 - 1] + ds[n // 2]) / 2.0
        if self._lists is None:
            self._lists = (self.centres.tolist(), self.radii.tolist())
        return _interp(s, *self._lists)

    @staticmethod
    def from_errors(scores: np.ndarray, errors: np.ndarray, coverage: float) -> "UncertaintyModel":
        """Fit the binned quantile map from (score, error) pairs."""
        ok = np.isfinite(scores) & np.isfinite(errors)
        s, e = scores[ok], errors[ok]
        n = len(s)
        nbins = int(np.clip(n // 60, 1, 8))
        edges = np.quantile(s, np.linspace(0, 1, nbins + 1))
        which = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, nbins - 1)
        centres, radii = [], []
        for b in range(nbins):
            sel = which == b
            if sel.sum() < 5:
                continue
            centres.append(float(np.median(s[sel])))
            radii.append(float(np.quantile(e[sel], coverage)))
        if not centres:
            centres, radii = [float(np.median(s))], [float(np.quantile(e, coverage))]
        c = np.array(centres)
        r = np.maximum.accumulate(np.array(radii))
        c, idx = np.unique(c, return_index=True)
        return UncertaintyModel(coverage, c, r[idx], n)

    @staticmethod
    def fit_internal(loc: "KNNLocalizer", coverage: float, leave_out_s: float) -> "UncertaintyModel | None":
        """Calibrate on held-out rows of the fitted database (see the module docs)."""
        X = loc.X_
        n_rows = loc.n_fingerprints_
        heard = np.flatnonzero(loc.rowpow_ > 0)
        if len(heard) < MIN_QUERIES or n_rows < SPREAD_NEIGHBOURS + 2:
            return None
        rng = np.random.default_rng(SEED)
        q = np.sort(rng.choice(heard, size=min(MAX_QUERIES, len(heard)), replace=False))
        enc = []
        for i in q:
            c = np.flatnonzero(X[i])
            enc.append((c, X[i, c]))
        times, surveys, pos = loc.times_, loc.survey_ids_, loc.positions_

        def exclude(j: int) -> np.ndarray:
            i = q[j]
            ex = np.all(pos == pos[i], axis=1)
            if np.isfinite(times[i]):
                near = np.abs(times - times[i]) <= leave_out_s
                if surveys is not None:
                    near &= surveys == surveys[i]
                ex |= near
            ex[i] = True
            return ex

        m = min(max(loc.k, SPREAD_NEIGHBOURS), n_rows - 1)
        nb = loc._kneighbors_encoded(enc, m, "sparse" if loc.p != 2 else loc._pick_backend(len(enc)),
                                     exclude)
        est = loc._estimate_arrays(nb, loc.k)
        err = np.linalg.norm(est["positions"][:, :2] - pos[q, :2], axis=1)
        scores = spread_score(loc, nb, est["positions"])
        bad = ~np.isfinite(nb.distances[:, 0])  # every row excluded
        scores[bad] = np.nan
        if np.isfinite(scores).sum() < MIN_QUERIES:
            return None
        return UncertaintyModel.from_errors(scores, err, coverage)
