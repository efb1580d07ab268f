"""Calibrated uncertainty radius for k-NN estimates (plain arrays in, radii out).

``Estimate.uncertainty_m`` is a horizontal (x, y) radius meant to contain the true position with
probability ``coverage`` (default 0.68). It maps a *spread score* — the median horizontal distance
from the estimate to the positions of the ``SPREAD_NEIGHBOURS`` signal-nearest fingerprints (when
they disagree on where they are, the estimate is less certain; excluded neighbours do not count) —
to the ``coverage``-quantile of held-out errors with that score: scores cut into quantile bins, the
quantile per bin made non-decreasing, interpolated linearly between bin centres.

The held-out errors come from the database alone: the self-tuned localizer hands in those of its
grouped internal validation (other surveys / places / moments, so shifts between surveys are in
them); a plain localizer holds out up to 800 rows itself (:func:`calibration_queries`: same survey
within ``leave_out_s`` seconds and identical positions left out). This module depends on no
estimator; the estimator calls it.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np

SPREAD_NEIGHBOURS = 5
MAX_QUERIES = 800
MIN_QUERIES = 20
SEED = 20231206


def spread_score(db_positions: np.ndarray, rows: np.ndarray, distances: np.ndarray,
                 estimates: np.ndarray) -> np.ndarray:
    """Median horizontal distance from each estimate to its signal-nearest fingerprints (NaN unknown)."""
    n = len(rows)
    out = np.full(n, np.nan)
    ok = (rows[:, 0] >= 0) & np.isfinite(estimates).all(axis=1)
    if not ok.any():
        return out
    m = min(SPREAD_NEIGHBOURS, rows.shape[1])
    p = db_positions[np.maximum(rows[ok, :m], 0), :2]
    dist = np.linalg.norm(p - estimates[ok, None, :2], axis=2)
    fin = np.isfinite(distances[ok, :m]) & (rows[ok, :m] >= 0)
    if fin.all():
        out[ok] = np.median(dist, axis=1)
    else:
        dist[~fin] = np.nan
        with warnings.catch_warnings():  # all-NaN rows (every neighbour excluded) stay NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            out[ok] = np.nanmedian(dist, axis=1)
    return out


@dataclass(frozen=True, slots=True)
class UncertaintyModel:
    """Piecewise-linear map: spread score -> error radius at the stated coverage."""

    coverage: float
    centres: np.ndarray  # bin centres (score)
    radii: np.ndarray  # radius per bin, non-decreasing
    n_calibration: int

    def radius_of_scores(self, scores: np.ndarray) -> np.ndarray:
        """Radius (m) per spread score; NaN where the score is NaN."""
        out = np.full(len(scores), np.nan)
        ok = np.isfinite(scores)
        out[ok] = np.interp(scores[ok], self.centres, self.radii)
        return out

    def radius(self, db_positions: np.ndarray, rows: np.ndarray, distances: np.ndarray,
               estimates: np.ndarray) -> np.ndarray:
        """Radius (m) for each estimate from its neighbours; NaN where unknown."""
        return self.radius_of_scores(spread_score(db_positions, rows, distances, estimates))

    def radius_one(self, points: list, estimate: np.ndarray) -> float:
        """:meth:`radius` of one scan whose neighbours are all found (the single-query path): ``points``
        the [x, y, ...] positions of its signal-nearest neighbours, nearest first (the same arithmetic)."""
        e = estimate.tolist()
        if not all(map(math.isfinite, e)):
            return math.nan
        ex, ey = e[0], e[1]
        d = []
        for p in points[:SPREAD_NEIGHBOURS]:
            dx, dy = p[0] - ex, p[1] - ey
            d.append(math.sqrt(dx * dx + dy * dy))
        d.sort()
        m = len(d) // 2
        score = d[m] if len(d) % 2 else (d[m - 1] + d[m]) / 2
        return float(np.interp(score, self.centres, self.radii))

    @staticmethod
    def from_errors(scores: np.ndarray, errors: np.ndarray, coverage: float) -> "UncertaintyModel":
        """Fit the binned quantile map from (score, error) pairs."""
        ok = np.isfinite(scores) & np.isfinite(errors)
        s, e = scores[ok], errors[ok]
        nbins = int(np.clip(len(s) // 60, 1, 8))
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
        return UncertaintyModel(coverage, c, r[idx], int(len(s)))

    @staticmethod
    def from_neighbours(db_positions: np.ndarray, rows: np.ndarray, distances: np.ndarray,
                        estimates: np.ndarray, errors: np.ndarray, coverage: float) -> "UncertaintyModel | None":
        """Fit from held-out queries' neighbours, estimates and true errors (None if too few)."""
        scores = spread_score(db_positions, rows, distances, estimates)
        scores[~np.isfinite(distances[:, 0])] = np.nan
        if (np.isfinite(scores) & np.isfinite(errors)).sum() < MIN_QUERIES:
            return None
        return UncertaintyModel.from_errors(scores, errors, coverage)


def calibration_queries(row_sum: np.ndarray, positions: np.ndarray, times: np.ndarray,
                        surveys: np.ndarray | None, leave_out_s: float,
                        ) -> tuple[np.ndarray, Callable[[int], np.ndarray]] | None:
    """Held-out rows (fixed seed) and ``exclude(j)`` for the j-th: same position, same survey within
    ``leave_out_s`` s. None when the database is too small to calibrate."""
    heard = np.flatnonzero(row_sum > 0)
    if len(heard) < MIN_QUERIES or len(positions) < SPREAD_NEIGHBOURS + 2:
        return None
    rng = np.random.default_rng(SEED)
    q = np.sort(rng.choice(heard, size=min(MAX_QUERIES, len(heard)), replace=False))

    def exclude(j: int) -> np.ndarray:
        i = q[j]
        ex = np.all(positions == positions[i], axis=1)
        if np.isfinite(times[i]):
            near = np.abs(times - times[i]) <= leave_out_s
            if surveys is not None:
                near &= surveys == surveys[i]
            ex |= near
        ex[i] = True
        return ex

    return q, exclude


#: the 68 % radius of the self-tuned localizer: features of an answer (see :class:`RadiusModel`)
RADIUS_FEATURES = ("spread", "nearest signal distance", "member disagreement")


def answer_features(spread: np.ndarray, nearest: np.ndarray, members: np.ndarray) -> np.ndarray:
    """(n, 3) raw features of answers: spread score (m), nearest signal distance, and how far the
    ensemble members' estimates lie from their mean (m; the largest; ``members`` (m, n, >=2))."""
    mean = members[:, :, :2].mean(axis=0)
    dis = np.linalg.norm(members[:, :, :2] - mean[None], axis=2).max(axis=0)
    return np.column_stack([spread, nearest, dis])


@dataclass(frozen=True, slots=True)
class RadiusModel:
    """The radius at ``coverage`` as a quantile regression of log(1 + error) on the answer's features
    (:func:`answer_features`: log(1 + spread), the nearest signal distance in units of the validation's
    spread of it, log(1 + member disagreement)), fitted on the grouped validation's own held-out
    errors; no feature's coefficient is negative. The spread and the disagreement are held to the range the validation saw; the signal
    distance may grow past it by that range again (a scan unlike the validation's gets the radius
    of the trend, not of the last bin), the radius at most the site's extent."""

    coverage: float
    beta: np.ndarray  # (4,) intercept + one per feature
    lo: np.ndarray  # (3,) feature floor (transformed)
    hi: np.ndarray  # (3,) feature ceiling (transformed)
    centre: float  # nearest-distance median (validation)
    scale: float  # nearest-distance interquartile range (validation)
    max_radius: float
    n_calibration: int
    in_sample_coverage: float

    def _design(self, F: np.ndarray) -> np.ndarray:
        Z = np.column_stack([np.log1p(np.maximum(F[:, 0], 0.0)), (F[:, 1] - self.centre) / self.scale,
                             np.log1p(np.maximum(F[:, 2], 0.0))])
        return np.clip(Z, self.lo, self.hi)

    def radius(self, F: np.ndarray) -> np.ndarray:
        """Radius (m) per answer from its raw features (NaN where a feature is NaN)."""
        out = np.full(len(F), np.nan)
        ok = np.isfinite(F).all(axis=1)
        if ok.any():
            Z = self._design(F[ok])
            r = np.expm1(self.beta[0] + Z @ self.beta[1:])
            out[ok] = np.clip(r, 0.5, self.max_radius)
        return out

    def radius_one(self, points: list, estimate: list[float], nearest: float, members: list[list[float]]) -> float:
        """:meth:`radius` of one answer in plain Python (the single-query path): ``points`` the [x, y, ...]
        positions of its signal-nearest neighbours (nearest first), ``members`` the members' [x, y, ...]."""
        ex, ey = estimate[0], estimate[1]
        if not (math.isfinite(ex) and math.isfinite(ey) and math.isfinite(nearest)):
            return math.nan
        d = sorted(math.hypot(p[0] - ex, p[1] - ey) for p in points[:SPREAD_NEIGHBOURS])
        m = len(d) // 2
        spread = d[m] if len(d) % 2 else (d[m - 1] + d[m]) / 2
        mx = sum(p[0] for p in members) / len(members)
        my = sum(p[1] for p in members) / len(members)
        dis = max(math.hypot(p[0] - mx, p[1] - my) for p in members)
        z = (math.log1p(max(spread, 0.0)), (nearest - self.centre) / self.scale, math.log1p(max(dis, 0.0)))
        b = self.beta.tolist()
        lo, hi = self.lo.tolist(), self.hi.tolist()
        v = b[0] + sum(bj * min(max(zj, l), h) for bj, zj, l, h in zip(b[1:], z, lo, hi))
        return min(max(math.expm1(v), 0.5), self.max_radius)

    def describe(self) -> dict:
        """JSON-ready coefficients and the calibration's size and in-sample coverage."""
        return {"coverage": self.coverage, "features": list(RADIUS_FEATURES),
                "coefficients": [round(float(b), 4) for b in self.beta], "n_calibration": self.n_calibration,
                "in_sample_coverage": round(self.in_sample_coverage, 4)}

    @staticmethod
    def fit(F: np.ndarray, errors: np.ndarray, coverage: float, extent: float) -> "RadiusModel | None":
        """Fit on held-out answers' raw features and errors (None when fewer than MIN_QUERIES)."""
        from scipy.optimize import linprog

        ok = np.isfinite(F).all(axis=1) & np.isfinite(errors)
        if ok.sum() < MIN_QUERIES:
            return None
        F, e = F[ok], errors[ok]
        q1, centre, q3 = np.quantile(F[:, 1], [0.25, 0.5, 0.75])
        scale = float(q3 - q1) if q3 > q1 else max(abs(float(centre)), 1e-6)
        Z = np.column_stack([np.log1p(np.maximum(F[:, 0], 0.0)), (F[:, 1] - centre) / scale,
                             np.log1p(np.maximum(F[:, 2], 0.0))])
        lo, hi = Z.min(axis=0), Z.max(axis=0)
        hi[1] += hi[1] - lo[1]
        y = np.log1p(e)
        n, p = len(y), Z.shape[1] + 1
        X = np.column_stack([np.ones(n), Z])
        keep = np.ptp(X, axis=0) > 0  # a feature constant on the validation (one member) has no say
        keep[0] = True
        Xk = X[:, keep]
        pk = int(keep.sum())
        # pinball loss: min tau*u+ + (1-tau)*u-  s.t.  X b + u+ - u- = y, u >= 0; the intercept free,
        # the features' coefficients >= 0 (a wider spread, a farther scan, members further apart
        # never make the answer surer: the trend may be extrapolated honestly)
        import scipy.sparse as sp

        c = np.concatenate([np.zeros(pk + 1), np.full(n, coverage), np.full(n, 1.0 - coverage)])
        I = sp.identity(n, format="csr")
        A = sp.hstack([sp.csr_matrix(np.column_stack([Xk, -Xk[:, 0]])), I, -I], format="csr")
        res = linprog(c, A_eq=A, b_eq=y, bounds=(0, None), method="highs")
        beta = np.zeros(p)
        if res.status == 0:
            b = res.x[:pk].copy()
            b[0] -= res.x[pk]
            beta[keep] = b
        else:  # pragma: no cover - the LP is always feasible; keep the plain quantile
            beta[0] = float(np.quantile(y, coverage))
        m = RadiusModel(float(coverage), beta, lo, hi, float(centre), scale, float(max(extent, 1.0)), int(n), 0.0)
        cov = float(np.mean(e <= m.radius(F)))
        return RadiusModel(m.coverage, beta, lo, hi, m.centre, scale, m.max_radius, int(n), cov)
