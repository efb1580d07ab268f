"""Per-site model selection: choose the localizer's configuration from the site's own database.

Grouped internal validation, no test data. A sample of database rows (fixed seed; bounded by the
work it costs, :data:`PAIR_BUDGET`) act as queries against the rest, with every row that could be
the *same place or moment* left out of a query's database (:func:`exclusion_groups`): the query's
whole survey when the site has several surveys; else rows at the same reference position and
rows of the same survey within ``window_s`` seconds (cached scans repeat for seconds; a dataset
without times is grouped by position only).

The candidate family (Torres-Sospedra et al. 2015, "Comprehensive analysis of distance and
similarity measures for Wi-Fi fingerprinting indoor positioning systems"): signal representation
dBm / powed / exponential x distance Euclidean / Manhattan / Sorensen x k = 1..15 x uniform /
inverse-distance weights (1/d, 1/d^2, 1/d^4: the higher powers let the nearest dominate while
keeping the others as a tie-break) x plain or floor-restricted averaging. One top-K search per
(representation, distance) gives every k, weighting and averaging at once.

Selection (chosen on a development collection of 22 train/test pairs that never used the shared
test files: UJIIndoorLoc training data split by user, by phone and by reference point; UJI
long-term months; MS floors by walk; Equad-01 by time blocks; simulated sites): the two best
candidates of different (representation, distance) by internal mean error, averaged (an ensemble
of two beat plain 1-NN on 22 of 22 pairs, geometric-mean error ratio 0.76, where the single best
candidate won 21 of 22 at 0.77; with the 1/d^2 and 1/d^4 weights added: 22 of 22 at 0.735). Tried on the same
collection and not kept: k up to 30 (no gain), greedy forward ensemble selection (overfits the
small sites), readings below -95/-90/-85 dBm treated as unheard (worse on UJI), APs heard by fewer
than 3 fingerprints dropped (no gain). The floor vote uses, per member, the k with the best internal
floor hit rate; the members' shares in the position are learnt on the same queries (the first
member's weight 1/2 ... 1: :func:`member_shares`). Development panel of the 2026-12-25 changes (14
pairs: UJIIndoorLoc training -> validation and its users held out per building, UJI long-term months
01/03/06/09/12/15 trn -> tst, MS site1 F1/F2 by walk and with every 4th training walk only): the shares
moved the geometric-mean error ratio to 1-NN from 0.716 to 0.712 (MS F1 sparse 10.37 -> 10.03 m).
Tried there and not kept: per-AP weights by how much of an AP's variance its place explains
(worse on every pair), virtual fingerprints between consecutive scans of a walk or on a grid
between walks by a shared-kernel Gaussian-process map (no gain / worse, also on the sparse floors),
per-place mean fingerprints added (no gain), averaging only the decided floor's neighbours (worse),
three members (better on UJIIndoorLoc validation, much worse on building 0's held-out users).
The floor itself is decided by a vote and a softmax classifier together
(:mod:`dungeon.localize.floors`): the classifier's share (0, 1/4, ..., 1) and the vote's k are chosen
on the validation queries of 4 of 10 folds of the groups, the classifier scored out of fold
(:func:`dungeon.localize.floors.out_of_fold`). Measured as results (not chosen on them): on
UJIIndoorLoc's validation file 93.4 -> 95.5 %; on its users held out per building about the same
as the fixed half-and-half blend (0.976 / 0.826 / 0.893 -> 0.966 / 0.822 / 0.892).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from dungeon.localize import aggregate
from dungeon.localize.features import SignalTransform
from dungeon.localize.floors import BLENDS, FloorModel, choose_blend, out_of_fold
from dungeon.localize.kernels import QueryRows, SparseDatabase, to_distances
from dungeon.localize.search import nearest_excluding
from dungeon.localize.topk import topk_values
from dungeon.types import FingerprintTable

TRANSFORMS = ("dbm", "powed", "exponential")
METRICS = ("sqeuclidean", "manhattan", "sorensen")
K_MAX = 15
MAX_QUERIES = 2000
MIN_QUERIES = 300

PAIR_BUDGET = 30e6  # (query AP, database row) pairs per representation: bounds the tuning time
WINDOW_S = 10.0
SEED = 20261216
#: the first member's weight in the position, tried on the validation (:func:`member_shares`)
SHARES = (0.5, 0.625, 0.75, 0.875, 1.0)


@dataclass(frozen=True, slots=True)
class Candidate:
    """One configuration of the family."""

    transform: str
    metric: str
    k: int
    weights: str
    restrict: bool = False
    vote_k: int | None = None

    def label(self) -> str:
        """e.g. 'powed sorensen k=5 distance floor-restricted'."""
        s = f"{self.transform} {self.metric} k={self.k} {self.weights}"
        if self.restrict:
            s += " floor-restricted"
        if self.vote_k is not None and self.vote_k != self.k:
            s += f" floor vote k={self.vote_k}"
        return s

    def localizer_params(self, fill: float) -> dict:
        """Constructor parameters of :class:`dungeon.localize.knn.KNNLocalizer` for this candidate."""
        metric = "sorensen" if self.metric == "sorensen" else "minkowski"
        p = 1.0 if self.metric == "manhattan" else 2.0
        return dict(k=self.k, p=p, metric=metric, weights=self.weights, fill=fill, transform=self.transform,
                    restrict_to_vote=self.restrict, vote_k=self.vote_k)


@dataclass(slots=True)
class TuneResult:
    """What the validation chose and how it scored (errors in metres, 2-D)."""

    members: list[Candidate]
    fill: float
    scheme: str  # how queries were grouped: 'survey', 'position+time' or 'position'
    n_queries: int
    cv_mean_m: float
    cv_median_m: float
    cv_p75_m: float
    cv_floor_hit_rate: float
    baseline_cv_mean_m: float  # plain 1-NN (dBm, Euclidean) under the same validation
    member_cv_mean_m: list[float]
    candidates: int
    cpu_s: float
    unknown_distance: float | None  # signal distance beyond which a scan is 'far from everything'
    floor_classifier: str = "vote"  # 'vote' (one floor: nothing to decide) or 'vote+softmax' (dungeon.localize.floors)
    vote_floor_hit_rate: float = float("nan")
    floor_blend: float = 0.5  # the classifier's share beside the vote (chosen out of fold)
    floor_vote_k: int = 1  # neighbours of member 0 that vote on the floor
    floor_blend_rates: list[float] = field(default_factory=list)  # out-of-fold hit rate per blend
    # per validation query (for the uncertainty calibration): estimate, truth, neighbours of member 0
    estimates: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    truth: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    rows: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0), np.int64))
    distances: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))
    member_estimates: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0, 3)))  # (m, n, 3)
    member_shares: list[float] = field(default_factory=lambda: [1.0])  # the members' weights in the position

    def summary(self) -> dict:
        """JSON-ready description (no per-query arrays)."""
        return {"chosen": [m.label() for m in self.members], "fill": self.fill, "scheme": self.scheme,
                "n_queries": self.n_queries, "internal_mean_m": round(self.cv_mean_m, 3),
                "internal_median_m": round(self.cv_median_m, 3), "internal_p75_m": round(self.cv_p75_m, 3),
                "internal_floor_hit_rate": round(self.cv_floor_hit_rate, 4),
                "internal_1nn_mean_m": round(self.baseline_cv_mean_m, 3),
                "member_internal_mean_m": [round(x, 3) for x in self.member_cv_mean_m],
                "member_shares": [round(x, 4) for x in self.member_shares],
                "floor_classifier": self.floor_classifier,
                "internal_floor_hit_rate_vote": _r4(self.vote_floor_hit_rate),
                "floor_classifier_share": self.floor_blend, "floor_vote_k": self.floor_vote_k,
                "internal_floor_hit_rate_by_share": dict(zip((str(b) for b in BLENDS),
                                                             (round(x, 4) for x in self.floor_blend_rates))),
                "candidates": self.candidates, "cpu_s": round(self.cpu_s, 2),
                "unknown_distance": self.unknown_distance}


def member_shares(estimates: Sequence[np.ndarray], truth: np.ndarray) -> list[float]:
    """The members' weights in the position, learnt on the validation queries: the first (best)
    member's share from SHARES with the least internal mean error (ties: the most even), the
    rest shared equally by the others (a share of 1 drops them)."""
    m = len(estimates)
    if m == 1:
        return [1.0]
    best, out = math.inf, [1.0 / m] * m
    for a in sorted(s for s in SHARES if s >= 1.0 / m):
        w = [a] + [(1.0 - a) / (m - 1)] * (m - 1)
        est = np.tensordot(np.array(w), np.array(estimates), 1)
        e = _mean_error(np.linalg.norm(est[:, :2] - truth[:, :2], axis=1))
        if e < best - 1e-9:
            best, out = e, w
    return out


def _floor_blend(table: FingerprintTable, fill: float, groups: np.ndarray, qrows: np.ndarray, first: Candidate,
                 r: np.ndarray, d: np.ndarray, K: int) -> tuple[float, int, float, list[float]]:
    """Blend of classifier and vote, and the vote's k, chosen out of fold on the validation queries."""
    flo, bld = np.asarray(table.floors, np.int64), np.asarray(table.buildings, np.int64)
    enc = encode_rows(table, SignalTransform("powed", fill))
    classes, at, P = out_of_fold(enc, len(table.bssids), bld, flo, groups, qrows)
    if not len(at):
        return 0.5, 1, math.nan, []
    r, d, q = r[at], d[at], qrows[at]
    labels = FloorModel(np.zeros((0, len(classes))), np.zeros(len(classes)), classes[:, 0], classes[:, 1])
    shares = [labels.vote_shares(bld[r[:, :k]], flo[r[:, :k]], aggregate.weights(d[:, :k], first.weights))
              for k in range(1, K + 1)]
    blend, kv, hit, rates = choose_blend(P, classes, shares, bld[q], flo[q])
    return blend, kv, hit, rates.tolist()


def _r4(x: float) -> float | None:
    return None if not math.isfinite(x) else round(x, 4)


def data_fill(table: FingerprintTable) -> float:
    """The 'not heard' value: 1 dB below the weakest reading, at most -100 dBm (UJI: -105)."""
    v = table.readings.values
    lo = float(v.min()) if len(v) else -100.0
    return float(min(-100.0, math.floor(lo) - 1.0))


def encode_rows(table: FingerprintTable, transform: SignalTransform) -> QueryRows:
    """Every row of ``table`` (its own AP columns) as shifted CSR vectors (from the sparse readings)."""
    from dungeon.localize.features import encode_table

    return encode_table(table, np.arange(len(table.bssids)), transform)


def exclusion_groups(table: FingerprintTable, window_s: float = WINDOW_S,
                     ) -> tuple[str, Callable[[int], np.ndarray], np.ndarray]:
    """(scheme, exclude(i) -> mask of the rows query i must not use, group label per row for folds)."""
    n = len(table)
    key = np.column_stack([np.round(np.asarray(table.positions, float), 2), np.asarray(table.floors, float),
                           np.asarray(table.buildings, float)])
    _, place = np.unique(key, axis=0, return_inverse=True)
    place = place.ravel()
    times = np.asarray(table.times, float)
    surveys = None if table.survey_ids is None else np.asarray(table.survey_ids)
    fin_t = times[np.isfinite(times)]
    # times only group when they vary (a table whose scans share one time stamp groups by place alone)
    timed = bool(len(fin_t) and fin_t.max() - fin_t.min() > window_s)
    by_survey = False
    if surveys is not None:
        _, cnt = np.unique(surveys, return_counts=True)
        by_survey = len(cnt) >= 3 and cnt.max() <= 0.5 * n
    scheme = "survey" if by_survey else ("position+time" if timed else "position")

    def exclude(i: int) -> np.ndarray:
        ex = place == place[i]
        if by_survey:
            ex |= surveys == surveys[i]
        elif timed and np.isfinite(times[i]):
            near = np.abs(times - times[i]) <= window_s
            if surveys is not None:
                near &= surveys == surveys[i]
            ex |= near
        ex[i] = True
        return ex

    return scheme, exclude, (surveys if by_survey else place)


def neighbours_for(db: SparseDatabase, q: QueryRows, metrics: Sequence[str], K: int,
                   exclude: Callable[[int], np.ndarray], qrows: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per metric, the top-K rows and distances of the queries (with their exclusions), in blocks."""
    n = len(q)
    out = {m: (np.empty((n, K), dtype=np.int64), np.empty((n, K))) for m in metrics}
    # a large database: per query on the single-query path (the same answers); the rest all rows at once
    left = nearest_excluding(db, q, metrics, K, lambda j: exclude(int(qrows[j])), out)
    block = max(8, min(512, (1 << 22) // max(1, db.n_rows)))
    for s in range(0, len(left), block):
        idx = left[s:s + block]
        Ds = db.keys_many(q.take(idx), tuple(metrics))
        masks = [exclude(int(qrows[i])) for i in idx]
        for m, (D, c) in Ds.items():
            for j, ex in enumerate(masks):
                D[j, ex] = np.inf
            r, d = topk_values(D, K)
            out[m][0][idx], out[m][1][idx] = r, to_distances(m, d, c[:, None])
    return out


def _mean_error(e: np.ndarray) -> float:
    return float(np.nanmean(e)) if np.isfinite(e).any() else math.inf


def tune(table: FingerprintTable, transforms: Sequence[str] = TRANSFORMS, metrics: Sequence[str] = METRICS,
         k_max: int = K_MAX, max_queries: int = MAX_QUERIES, window_s: float = WINDOW_S,
         members: int = 2) -> TuneResult | None:
    """Validate the candidate family on ``table`` and choose (see the module docs); None when no query
    keeps a neighbour outside its own place and moment."""
    t0 = time.process_time()
    fill = data_fill(table)
    scheme, exclude, groups = exclusion_groups(table, window_s)
    heard = np.flatnonzero(np.diff(table.readings.indptr) > 0)
    rng = np.random.default_rng(SEED)
    order = rng.permutation(heard)[:max_queries]
    probe = encode_rows(table, SignalTransform("dbm", fill))
    cost = np.cumsum(SparseDatabase.from_rows(probe, len(table.bssids)).pair_count(probe.take(order)))
    n_q = max(min(MIN_QUERIES, len(order)), int(np.searchsorted(cost, PAIR_BUDGET, side="right")))
    qrows = np.sort(order[:n_q])
    K = int(max(1, min(k_max, len(table) - 1)))
    pos = np.asarray(table.positions, float)
    flo, bld = np.asarray(table.floors, np.int64), np.asarray(table.buildings, np.int64)
    truth = pos[qrows]
    multi = len(np.unique(flo)) > 1 or len(np.unique(bld)) > 1
    scored: list[tuple[float, Candidate, np.ndarray]] = []  # (cv mean, candidate, estimates)
    floor_hit: dict[tuple[str, str, str], np.ndarray] = {}  # (transform, metric, weights) -> (K,) hit rate
    found: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    for tname in transforms:
        enc = encode_rows(table, SignalTransform(tname, fill))
        db = SparseDatabase.from_rows(enc, len(table.bssids))
        for metric, (r, d) in neighbours_for(db, enc.take(qrows), metrics, K, exclude, qrows).items():
            found[(tname, metric)] = (r, d)
            for wname in aggregate.WEIGHTS:
                hits = np.zeros(K)
                for k in range(1, K + 1):
                    for restrict in ((False, True) if multi and k > 1 else (False,)):
                        c = aggregate.combine(pos[r], d, flo[r], bld[r], wname, restrict, k=k, vote_k=k)
                        e = np.linalg.norm(c.positions[:, :2] - truth[:, :2], axis=1)
                        scored.append((_mean_error(e), Candidate(tname, metric, k, wname, restrict), c.positions))
                        if not restrict:
                            hits[k - 1] = np.mean((c.floors == flo[qrows]) & (c.buildings == bld[qrows]))
                floor_hit[(tname, metric, wname)] = hits
    scored.sort(key=lambda s: s[0])
    chosen: list[tuple[float, Candidate, np.ndarray]] = []
    for s in scored:
        if all((s[1].transform, s[1].metric) != (c[1].transform, c[1].metric) for c in chosen):
            chosen.append(s)
        if len(chosen) == members:
            break
    final: list[Candidate] = []
    best_hit = -1.0
    for _, c, _ in chosen:
        hits = floor_hit[(c.transform, c.metric, c.weights)]
        kv = int(np.argmax(hits)) + 1  # first (smallest) k with the best hit rate
        best_hit = max(best_hit, float(hits[kv - 1]))
        final.append(Candidate(c.transform, c.metric, c.k, c.weights, c.restrict, kv if multi else None))
    shares = member_shares([c[2] for c in chosen], truth)
    chosen = [c for c, w in zip(chosen, shares) if w > 0]
    final = [c for c, w in zip(final, shares) if w > 0]
    shares = [w for w in shares if w > 0]
    est = np.tensordot(np.array(shares), np.array([c[2] for c in chosen]), 1)
    err = np.linalg.norm(est[:, :2] - truth[:, :2], axis=1)
    base = next(s[0] for s in scored if s[1] == Candidate("dbm", "sqeuclidean", 1, "uniform")) \
        if ("dbm", "sqeuclidean") in found else math.nan
    r0, d0 = found[(final[0].transform, final[0].metric)]
    d1 = d0[:, 0][np.isfinite(d0[:, 0])]
    unknown = None
    if len(d1) >= 50:  # beyond anything the validation saw: half way to Sorensen's maximum of 1,
        q999, q50 = np.quantile(d1, [0.999, 0.5])  # else as far again as the median is below it
        unknown = float(q999 + 0.5 * (1.0 - q999) if final[0].metric == "sorensen" else q999 + (q999 - q50))
    fin = err[np.isfinite(err)]
    if not len(fin):
        return None  # no query kept a neighbour outside its own place and moment: nothing to validate
    # floors: the vote of the first member's neighbours and the softmax classifier's probabilities,
    # averaged (on the development collection this beat either alone on 5 of 6 multi-floor pairs)
    classifier = "vote+softmax" if multi else "vote"
    blend, fvk, fhit, rates = (_floor_blend(table, fill, groups, qrows, final[0], r0, d0, K) if multi
                               else (0.5, 1, math.nan, []))
    return TuneResult(
        members=final, fill=fill, scheme=scheme, n_queries=int(len(qrows)), cv_mean_m=float(fin.mean()),
        cv_median_m=float(np.median(fin)), cv_p75_m=float(np.percentile(fin, 75)),
        cv_floor_hit_rate=fhit if multi else 1.0, baseline_cv_mean_m=float(base),
        floor_blend=blend, floor_vote_k=fvk, floor_blend_rates=rates,
        floor_classifier=classifier, vote_floor_hit_rate=best_hit if multi else math.nan,
        member_cv_mean_m=[float(c[0]) for c in chosen], candidates=len(scored),
        cpu_s=time.process_time() - t0, unknown_distance=unknown, estimates=est, truth=truth,
        rows=r0, distances=d0, member_estimates=np.stack([c[2] for c in chosen]), member_shares=shares)
