"""Floor and building by a classifier: multinomial logistic regression on the sparse fingerprints.

Features: the powed representation of each scan (:mod:`dungeon.localize.features`), scaled to
unit length (a phone that reads every AP a few dB lower keeps its direction). Classes: the
(building, floor) pairs of the database. Fitted by L-BFGS (SciPy's public optimiser) on the L2-
penalised mean cross-entropy; NumPy only at prediction. The self-tuned localizer uses it
beside the neighbours' vote: the two are blended (:meth:`FloorModel.decide`) with the share the
site's grouped internal validation chose (:func:`out_of_fold`, :func:`choose_blend`).

A (building, floor) answer is only taken from a building the scan *fits*: the buildings whose
fingerprints heard at least :data:`FIT_SHARE` of the scan's signal mass (powed values; relative
to the best-fitting building). A scan hearing only building A's APs never gets a floor of B.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dungeon.localize.kernels import QueryRows

PENALTY = 1e-4
MAX_ITER = 300
#: the fit holds a few (rows, classes) arrays: above this many cells it fits on an even sample of rows
#: (a 1M-row campus with 650 floors would need ~5 GB per array; UJIIndoorLoc uses 0.3M cells)
MAX_CELLS = 1 << 24
#: a building fits a scan when its fingerprints heard this share of the scan's signal mass (relative to the best)
FIT_SHARE = 0.5
#: the classifier's shares tried against the vote's at tuning (0 = vote only, 1 = classifier only)
BLENDS = (0.0, 0.25, 0.5, 0.75, 1.0)
#: the groups are dealt into this many folds; the first SCORED_FOLDS are scored (each model misses
#: a tenth of the site: holding out a third of UJIIndoorLoc's users left whole floors unseen)
FOLDS = 10
SCORED_FOLDS = 4


def _unit(q: QueryRows) -> np.ndarray:
    """Values of each row divided by the row's Euclidean norm."""
    qi = np.repeat(np.arange(len(q)), q.lengths)
    norm = np.sqrt(np.bincount(qi, q.vals * q.vals, minlength=len(q)))
    norm[norm == 0] = 1.0
    return q.vals / norm[qi]


def _matrix(q: QueryRows, n_cols: int):  # noqa: ANN202 - scipy.sparse.csr_matrix
    import scipy.sparse as sp

    return sp.csr_matrix((_unit(q), q.cols, q.indptr), shape=(len(q), n_cols))


@dataclass(frozen=True, slots=True)
class FloorModel:
    """Softmax weights over the AP columns for the (building, floor) classes."""

    W: np.ndarray  # (n_cols, C)
    b: np.ndarray  # (C,)
    buildings: np.ndarray  # (C,) class -> building
    floors: np.ndarray  # (C,) class -> floor
    heard_in: np.ndarray | None = None  # (n_cols, C) bool: the class's building heard the AP
    blend: float = 0.5  # the classifier's share in :meth:`decide` (the vote has the rest)

    @staticmethod
    def fit(q: QueryRows, n_cols: int, buildings: np.ndarray, floors: np.ndarray,
            penalty: float = PENALTY) -> "FloorModel":
        """Fit on encoded rows ``q`` with labels (rows that heard nothing are skipped)."""
        from scipy.optimize import minimize

        keep = np.flatnonzero(q.lengths > 0)
        pairs = np.column_stack([np.asarray(buildings)[keep], np.asarray(floors)[keep]])
        classes, y = np.unique(pairs, axis=0, return_inverse=True)
        y = y.ravel()
        C = len(classes)
        if len(keep) * C > MAX_CELLS:  # every row's class is kept by the vote; the softmax needs a sample
            sample = np.linspace(0, len(keep) - 1, max(C, MAX_CELLS // C)).astype(np.int64)
            keep, y = keep[sample], y[sample]
        q = q.take(keep)
        X = _matrix(q, n_cols)
        n = X.shape[0]
        Y = np.zeros((n, C))
        Y[np.arange(n), y] = 1.0

        def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
            W, b = w[:n_cols * C].reshape(n_cols, C), w[n_cols * C:]
            Z = X @ W + b
            Z -= Z.max(axis=1, keepdims=True)
            P = np.exp(Z)
            P /= P.sum(axis=1, keepdims=True)
            f = -float(np.log(P[np.arange(n), y] + 1e-300).sum()) / n + penalty * float((W * W).sum())
            G = (P - Y) / n
            gW = np.asarray(X.T @ G) + 2.0 * penalty * W
            return f, np.concatenate([gW.ravel(), G.sum(axis=0)])

        heard = _heard_in(q, n_cols, classes[y, 0], classes[:, 0])
        if C == 1:
            return FloorModel(np.zeros((n_cols, 1)), np.zeros(1), classes[:, 0], classes[:, 1], heard)
        res = minimize(loss, np.zeros(n_cols * C + C), jac=True, method="L-BFGS-B",
                       options={"maxiter": MAX_ITER})
        return FloorModel(res.x[:n_cols * C].reshape(n_cols, C), res.x[n_cols * C:], classes[:, 0], classes[:, 1],
                          heard)

    def with_blend(self, blend: float) -> "FloorModel":
        """The same model deciding with the classifier's share ``blend``."""
        return FloorModel(self.W, self.b, self.buildings, self.floors, self.heard_in, float(blend))

    def fits(self, q: QueryRows) -> np.ndarray:
        """(n, C) whether each class's building fits each encoded scan (see the module docs)."""
        if self.heard_in is None:
            return np.ones((len(q), len(self.floors)), dtype=bool)
        qi = np.repeat(np.arange(len(q)), q.lengths)
        mass = np.zeros((len(q), len(self.floors)))
        np.add.at(mass, qi, q.vals[:, None] * self.heard_in[q.cols])
        return mass >= FIT_SHARE * mass.max(axis=1, keepdims=True)

    def fits_one(self, cols: np.ndarray, vals: np.ndarray) -> np.ndarray:
        """:meth:`fits` of one encoded scan, (1, C)."""
        if self.heard_in is None:
            return np.ones((1, len(self.floors)), dtype=bool)
        mass = np.zeros((1, len(self.floors)))
        np.add.at(mass, np.zeros(len(cols), np.int64), vals[:, None] * self.heard_in[cols])
        return mass >= FIT_SHARE * mass.max(axis=1, keepdims=True)

    def probabilities(self, q: QueryRows) -> np.ndarray:
        """(n, C) class probabilities of encoded queries."""
        Z = np.asarray(_matrix(q, self.W.shape[0]) @ self.W + self.b)
        Z -= Z.max(axis=1, keepdims=True)
        P = np.exp(Z)
        return P / P.sum(axis=1, keepdims=True)

    def probabilities_one(self, cols: np.ndarray, vals: np.ndarray) -> np.ndarray:
        """:meth:`probabilities` of one encoded scan (columns, powed values), without a sparse matrix
        (the same sums in the same order)."""
        s = 0.0
        for v in (vals * vals).tolist():
            s += v
        u = vals / (math.sqrt(s) if s != 0 else 1.0)
        z = (u[:, None] * self.W[cols]).sum(axis=0) + self.b
        z -= z.max()
        p = np.exp(z)
        return p / p.sum()

    def vote_shares_one(self, buildings: list[int], floors: list[int], w: list[float]) -> np.ndarray:
        """:meth:`vote_shares` of one scan's neighbours (plain lists)."""
        key = {(b, f): i for i, (b, f) in enumerate(zip(self.buildings.tolist(), self.floors.tolist()))}
        V = [0.0] * len(self.floors)
        for b, f, x in zip(buildings, floors, w):
            i = key.get((b, f))
            if i is not None:
                V[i] += x
        v = np.array(V)
        return v / max(v.sum(), 1e-300)

    def vote_shares(self, buildings: np.ndarray, floors: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(n, C) weighted share of each class among neighbours with labels (n, k) and weights (n, k)."""
        key = {(int(b), int(f)): i for i, (b, f) in enumerate(zip(self.buildings, self.floors))}
        ci = np.vectorize(lambda b, f: key.get((int(b), int(f)), -1), otypes=[np.int64])(buildings, floors)
        V = np.zeros((len(w), len(self.floors)))
        for j in range(w.shape[1]):
            ok = ci[:, j] >= 0
            np.add.at(V, (np.flatnonzero(ok), ci[ok, j]), w[ok, j])
        return V / np.maximum(V.sum(axis=1, keepdims=True), 1e-300)

    def decide(self, probabilities: np.ndarray, shares: np.ndarray,
               fits: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(buildings, floors) from the classifier's probabilities and the neighbours' vote shares,
        blended (:attr:`blend`), among the classes whose building fits the scan (``fits``)."""
        score = self.blend * probabilities + (1.0 - self.blend) * shares
        if fits is not None:
            score = np.where(fits, score, -1.0)
        c = np.argmax(score, axis=1)
        return self.buildings[c], self.floors[c]

    def predict(self, q: QueryRows) -> tuple[np.ndarray, np.ndarray]:
        """(buildings, floors) of encoded queries (-1 for a query that heard nothing)."""
        X = _matrix(q, self.W.shape[0])
        c = np.asarray(np.argmax(X @ self.W + self.b, axis=1)).ravel()
        none = q.lengths == 0
        return np.where(none, -1, self.buildings[c]), np.where(none, -1, self.floors[c])


def _heard_in(q: QueryRows, n_cols: int, row_building: np.ndarray, class_building: np.ndarray) -> np.ndarray:
    """(n_cols, C) bool: some fingerprint of the class's building heard the AP."""
    bs, bi = np.unique(class_building, return_inverse=True)
    rb = np.searchsorted(bs, row_building)
    H = np.zeros((n_cols, len(bs)), dtype=bool)
    H[q.cols, np.repeat(rb, q.lengths)] = True
    return H[:, bi.ravel()]


def out_of_fold(q: QueryRows, n_cols: int, buildings: np.ndarray, floors: np.ndarray, groups: np.ndarray,
                queries: np.ndarray, folds: int = FOLDS, scored: int = SCORED_FOLDS,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grouped out-of-fold class probabilities of the rows ``queries``: the groups (surveys or places)
    dealt into ``folds`` folds; the queries of the first ``scored`` folds scored by a model fitted on
    the other folds. Returns (classes (C, 2) as (building, floor), the scored queries' positions in
    ``queries``, their probabilities (n_scored, C))."""
    keep = q.lengths > 0
    pairs = np.column_stack([np.asarray(buildings), np.asarray(floors)])
    classes = np.unique(pairs[keep], axis=0)
    _, g = np.unique(np.asarray(groups), return_inverse=True)
    fold = g.ravel() % folds
    P = np.zeros((len(queries), len(classes)))
    done = np.zeros(len(queries), dtype=bool)
    for f in range(min(folds, scored)):
        tr = np.flatnonzero(fold != f)
        at = np.flatnonzero(fold[queries] == f)
        if not len(at) or not keep[tr].any():
            continue
        m = FloorModel.fit(q.take(tr), n_cols, pairs[tr, 0], pairs[tr, 1])
        cols = [int(np.flatnonzero((classes[:, 0] == b) & (classes[:, 1] == fl))[0])
                for b, fl in zip(m.buildings, m.floors)]
        P[np.ix_(at, cols)] = m.probabilities(q.take(queries[at])) if len(m.floors) > 1 else 1.0
        done[at] = True
    return classes, np.flatnonzero(done), P[done]


def choose_blend(P: np.ndarray, classes: np.ndarray, shares_by_k: list[np.ndarray], truth_b: np.ndarray,
                 truth_f: np.ndarray) -> tuple[float, int, float, np.ndarray]:
    """The classifier's share and the vote's k with the best out-of-fold hit rate (ties: the first
    k, then the blend nearest 0.5). ``shares_by_k[k-1]``: (n, C) vote shares of the first k neighbours.
    Returns (blend, vote k, hit rate, hit rate per blend at the chosen k)."""
    best = (-1.0, 0.0, 1)
    per_k = []
    for k, S in enumerate(shares_by_k, start=1):
        rates = []
        for a in BLENDS:
            c = np.argmax(a * P + (1.0 - a) * S, axis=1)
            rates.append(float(np.mean((classes[c, 0] == truth_b) & (classes[c, 1] == truth_f))))
        per_k.append(rates)
        for a, h in sorted(zip(BLENDS, rates), key=lambda t: abs(t[0] - 0.5)):
            if h > best[0] + 1e-12:
                best = (h, a, k)
    h, a, k = best
    return a, k, h, np.array(per_k[k - 1])
