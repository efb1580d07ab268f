"""The product's default localizer: tuned per site at ``fit`` (estimator style).

``fit`` runs :func:`dungeon.localize.tuning.tune` on the database (grouped internal validation, no
test data), fits one :class:`~dungeon.localize.knn.KNNLocalizer` per chosen member and averages
their positions with the shares the validation learnt (:func:`~dungeon.localize.tuning.member_shares`);
floor and building come from the first member's vote and a softmax classifier,
blended as the validation chose (:mod:`dungeon.localize.floors`), among the buildings the scan fits;
a member whose neighbours lie in several buildings averages only those in the decided building.
The uncertainty radius is calibrated on the validation's own held-out errors, per answer from its
neighbours' spread, its nearest signal distance and the members' disagreement
(:class:`~dungeon.localize.uncertainty.RadiusModel`). A scan whose nearest
fingerprint is farther (in signal distance) than anything the validation saw is answered
"unknown" (far from everything the site knows).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from dungeon.errors import ConfigError
from dungeon.localize.aggregate import weight_list, weights
from dungeon.localize.base import Estimate
from dungeon.localize.features import SignalTransform, encode_table, shifted_lists, value_table
from dungeon.localize.floors import FloorModel
from dungeon.localize.knn import KNNLocalizer, Neighbours
from dungeon.localize.tuning import K_MAX, TuneResult, tune
from dungeon.localize.uncertainty import SPREAD_NEIGHBOURS, RadiusModel, UncertaintyModel, answer_features, spread_score
from dungeon.types import FingerprintTable

FAR_REASON = "the scan is far (in signal space) from every fingerprint of the site"


class TunedLocalizer:
    """Self-tuning k-NN ensemble. ``__init__`` only stores parameters."""

    def __init__(self, members: int = 2, k_max: int = K_MAX, coverage: float = 0.68,
                 unknown_far: bool = True) -> None:
        self.members = members
        self.k_max = k_max
        self.coverage = coverage
        self.unknown_far = unknown_far

    def get_params(self) -> dict[str, Any]:
        """The constructor parameters."""
        return {"members": self.members, "k_max": self.k_max, "coverage": self.coverage,
                "unknown_far": self.unknown_far}

    def set_params(self, **params: Any) -> "TunedLocalizer":
        """Change parameters (refit afterwards)."""
        for n, v in params.items():
            if n not in self.get_params():
                raise ConfigError(f"unknown parameter {n!r} of the self-tuned localizer", field=n)
            setattr(self, n, v)
        return self

    def __repr__(self) -> str:
        return "TunedLocalizer(" + ", ".join(f"{n}={v!r}" for n, v in self.get_params().items()) + ")"

    def describe(self) -> str:
        """'self-tuned: <members>' (or the parameters before fit)."""
        if not hasattr(self, "tuning_"):
            return "self-tuned (not fitted)"
        return "self-tuned: " + " + ".join(m.label() for m in self.tuning_.members)

    # ------------------------------------------------------------------ fit
    def fit(self, table: FingerprintTable) -> "TunedLocalizer":
        """Tune on ``table``, then fit the chosen members."""
        if not (isinstance(self.members, int) and self.members >= 1):
            raise ConfigError(f"members={self.members!r}: expected an integer >= 1", field="members")
        if not 0 < self.coverage < 1:
            raise ConfigError(f"coverage={self.coverage!r}: expected a probability in (0, 1)", field="coverage")
        from dungeon.errors import EmptyDatabaseError

        if len(table) == 0:
            raise EmptyDatabaseError("the fingerprint database is empty: nothing to localize against")
        res = None
        if len(table) >= 3 and len(table.readings.values):
            res = tune(table, k_max=self.k_max, members=self.members)
        if res is None:
            # too small or too uniform to validate anything: the paper's 1-NN
            self.tuning_ = None
            self.members_ = [KNNLocalizer(k=1, fill=-100.0, calibrate=False).fit(table)]
            self.floor_member_ = 0
            self.floor_model_ = None
            self.radius_model_ = None
            return self
        self.tuning_ = res
        pos = np.asarray(table.positions, float)
        err = np.linalg.norm(res.estimates[:, :2] - res.truth[:, :2], axis=1)
        F = answer_features(spread_score(pos, res.rows, res.distances, res.estimates), res.distances[:, 0],
                            res.member_estimates)
        extent = float(np.linalg.norm(np.ptp(pos[:, :2], axis=0))) if len(pos) else 1.0
        self.radius_model_ = RadiusModel.fit(F, err, self.coverage, extent)
        unc = UncertaintyModel.from_neighbours(np.asarray(table.positions, float), res.rows, res.distances,
                                               res.estimates, np.linalg.norm(res.estimates[:, :2] - res.truth[:, :2], axis=1),
                                               self.coverage)
        self.members_ = [KNNLocalizer(calibrate=False, **m.localizer_params(res.fill)).fit(
            table, uncertainty=unc if i == 0 else None) for i, m in enumerate(res.members)]
        self.floor_member_ = 0
        self.floor_model_ = None
        for m in self.members_[1:]:  # one table: one vocabulary (the single-query path looks a scan up once)
            if m.vocabulary_.bssids == self.members_[0].vocabulary_.bssids:
                m.vocabulary_ = self.members_[0].vocabulary_
        if res.floor_classifier == "vote+softmax":
            self.floor_transform_ = SignalTransform("powed", res.fill)
            self.floor_values_ = value_table(self.floor_transform_)
            enc = encode_table(table, self.members_[0].vocabulary_.columns_of(table.bssids), self.floor_transform_)
            self.floor_model_ = FloorModel.fit(enc, len(self.members_[0].vocabulary_), table.buildings,
                                               table.floors).with_blend(res.floor_blend)
        return self

    def _fitted(self) -> None:
        if not hasattr(self, "members_"):
            raise ConfigError("the localizer is not fitted: call fit(table) first")

    # ------------------------------------------------------------------ what consumers read
    @property
    def primary_(self) -> KNNLocalizer:
        """The first member (its neighbours are the ones reported)."""
        self._fitted()
        return self.members_[0]

    def __getattr__(self, name: str) -> Any:
        # fitted attributes shared by every member (database rows, positions, vocabulary, ...)
        if name.endswith("_") and not name.startswith("_") and "members_" in self.__dict__:
            return getattr(self.__dict__["members_"][0], name)
        raise AttributeError(name)

    def report(self) -> dict:
        """What was chosen and its internal error (JSON-ready)."""
        self._fitted()
        if self.tuning_ is None:
            return {"chosen": [self.members_[0].describe()], "scheme": "none (database too small)"}
        out = self.tuning_.summary()
        if self.radius_model_ is not None:
            out["uncertainty"] = self.radius_model_.describe()
        return out

    # ------------------------------------------------------------------ predict
    def kneighbors(self, scans: Any, k: int | None = None, backend: str | None = None,
                   exclude: Any = None) -> Neighbours:
        """The primary member's neighbours."""
        return self.primary_.kneighbors(scans, k, backend, exclude)

    def predict_arrays(self, scans: Any, backend: str | None = None, exclude: Any = None) -> dict[str, np.ndarray]:
        """Batch estimates as arrays (as :meth:`KNNLocalizer.predict_arrays`), members averaged."""
        self._fitted()
        parts = [m.predict_arrays(scans, backend, exclude) for m in self.members_]
        a = self._merge(parts)
        if self.floor_model_ is not None:
            first = self.members_[0]
            if isinstance(scans, FingerprintTable):
                enc = encode_table(scans, first.vocabulary_.columns_of(scans.bssids), self.floor_transform_)
            else:
                enc = first.encoded(scans, self.floor_transform_)
            b, f = self._floors(self.floor_model_.probabilities(enc), self.floor_model_.fits(enc),
                                parts[0]["neighbours"])
            a["buildings"] = np.where(a["known"], b, -1)
            a["floors"] = np.where(a["known"], f, -1)
            moved = False
            for m, p in zip(self.members_, parts):
                hit, pos = in_building(m, p["neighbours"], b)
                if len(hit):
                    p["positions"] = p["positions"].copy()
                    p["positions"][hit] = pos
                    moved = True
            if moved:
                a["positions"] = self._weighted([p["positions"] for p in parts])
                a["positions"] = np.where(a["far"][:, None], np.nan, a["positions"])
        if self.radius_model_ is not None:
            a["uncertainty_m"] = self._radius(a["positions"], a["neighbours"], [p["positions"] for p in parts])
        return a

    def _radius(self, positions: np.ndarray, nb: Neighbours, members: list[np.ndarray]) -> np.ndarray:
        """The calibrated radius of each answer (NaN where unknown)."""
        first = self.members_[0]
        F = answer_features(spread_score(first.positions_, nb.rows, nb.distances, positions), nb.distances[:, 0],
                            np.stack(members))
        return self.radius_model_.radius(F)

    def _floors(self, probabilities: np.ndarray, fits: np.ndarray, nb: Neighbours) -> tuple[np.ndarray, np.ndarray]:
        """Floor model probabilities and the first member's vote (the validation's vote k), blended."""
        first = self.members_[0]
        kv = min(self.tuning_.floor_vote_k, nb.rows.shape[1])
        r = np.where(nb.rows[:, :kv] >= 0, nb.rows[:, :kv], 0)
        w = weights(np.where(nb.rows[:, :kv] >= 0, nb.distances[:, :kv], np.inf), first.weights)
        shares = self.floor_model_.vote_shares(first.buildings_[r], first.floors_[r], w)
        return self.floor_model_.decide(probabilities, shares, fits)

    def _merge(self, parts: list[dict]) -> dict[str, np.ndarray]:
        a = dict(parts[0])
        if len(parts) > 1:
            a["positions"] = self._weighted([p["positions"] for p in parts])
            fm = parts[self.floor_member_]
            a["floors"], a["buildings"] = fm["floors"], fm["buildings"]
        far = self._far(a["neighbours"])
        if far.any():
            a["known"] = a["known"] & ~far
            a["positions"] = np.where(far[:, None], np.nan, a["positions"])
            a["uncertainty_m"] = np.where(far, np.nan, a["uncertainty_m"])
        a["far"] = far
        return a

    def _weighted(self, positions: list[np.ndarray]) -> np.ndarray:
        """The members' positions (n, 3) each, weighted by their learnt shares."""
        if len(positions) == 1:
            return positions[0]
        out = self.tuning_.member_shares[0] * positions[0]
        for w, p in zip(self.tuning_.member_shares[1:], positions[1:]):
            out = out + w * p
        return out

    def _far(self, nb: Neighbours) -> np.ndarray:
        thr = None if self.tuning_ is None or not self.unknown_far else self.tuning_.unknown_distance
        if thr is None:
            return np.zeros(len(nb.rows), dtype=bool)
        with np.errstate(invalid="ignore"):
            return np.nan_to_num(nb.distances[:, 0], nan=-1.0) > thr

    def predict(self, scans: Sequence[Mapping[str, float]] | FingerprintTable,
                backend: str | None = None) -> list[Estimate]:
        """One :class:`Estimate` per scan (an explicit unknown when no AP is known or it is far)."""
        a = self.predict_arrays(scans, backend)
        return [self._estimate(a, i) for i in range(len(a["known"]))]

    def _estimate(self, a: dict, i: int) -> Estimate:
        if a["far"][i]:
            return Estimate.unknown(FAR_REASON, int(a["aps_used"][i]))
        return self.primary_._estimate(a, i)

    def predict_one(self, scan: Any) -> Estimate:
        """One scan, through each member's single-query path (the batch path's answers): the scan is
        validated and looked up in the (shared) vocabulary once."""
        self._fitted()
        first = self.members_[0]
        cols, dbm = first.encode_dbm(scan)
        c, v = first.values_of(cols, dbm)
        if not c:
            return Estimate.unknown("no access point of the scan is in the database", 0)
        nb = first.neighbours_one(c, v, first._search_k())
        thr = None if self.tuning_ is None or not self.unknown_far else self.tuning_.unknown_distance
        if thr is not None and nb.distances[0, 0] > thr:
            return Estimate.unknown(FAR_REASON, len(c))
        model = self.floor_model_
        est = first.estimate_one(nb, labels=model is None)
        found = [(first, nb, est.position)]
        for m in self.members_[1:]:
            if m.vocabulary_ is not first.vocabulary_:  # pragma: no cover - members share it (fit)
                cols, dbm = m.encode_dbm(scan)
            mc, mv = m.values_of(cols, dbm)
            mnb = m.neighbours_one(mc, mv, m._search_k())
            found.append((m, mnb, m.estimate_one(mnb, labels=False).position))
        floor, building = est.floor, est.building
        if model is not None:
            fc, fv = shifted_lists(cols, dbm, self.floor_values_, self.floor_transform_)
            kv = min(self.tuning_.floor_vote_k, nb.rows.shape[1])
            r = nb.rows[0, :kv].tolist()
            w = weight_list(nb.distances[0, :kv].tolist(), first.weights)
            shares = model.vote_shares_one([first.buildings_list_[i] for i in r],
                                           [first.floors_list_[i] for i in r], w)
            fcol, fval = np.array(fc, dtype=np.int64), np.array(fv)
            b, f = model.decide(model.probabilities_one(fcol, fval)[None, :], shares[None, :],
                                model.fits_one(fcol, fval))
            floor, building = int(f[0]), int(b[0])
            for j, (m, mnb, p) in enumerate(found):
                hit, moved = in_building(m, mnb, b)
                if len(hit):
                    found[j] = (m, mnb, moved[0])
        pos = found[0][2] if len(found) == 1 else self._weighted([p[None, :] for _, _, p in found])[0]
        unc = est.uncertainty_m
        if self.radius_model_ is not None:
            unc = self.radius_model_.radius_one(first.positions_[nb.rows[0, :SPREAD_NEIGHBOURS]].tolist(), pos.tolist(),
                                                float(nb.distances[0, 0]), [p.tolist() for _, _, p in found])
        return Estimate(True, pos, floor, building, unc, est.neighbours, est.aps_used)


def in_building(m: KNNLocalizer, nb: Neighbours, building: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(queries, positions): member ``m``'s estimate again, on its neighbours in the decided
    ``building`` only, for the queries whose first k neighbours mix buildings while some searched
    neighbour lies in the decided one (the others unchanged)."""
    r = nb.rows
    ok = r >= 0
    other = ok & (m.buildings_[np.maximum(r, 0)] != np.asarray(building)[:, None])
    hit = np.flatnonzero(other[:, :m.k].any(axis=1) & (ok & ~other).any(axis=1))
    if not len(hit):
        return hit, np.zeros((0, 3))
    d = np.where(other[hit], np.inf, nb.distances[hit])
    o = np.argsort(np.where(ok[hit], d, np.inf), axis=1, kind="stable")
    sub = Neighbours(np.take_along_axis(r[hit], o, axis=1), np.take_along_axis(d, o, axis=1), nb.aps_used[hit])
    return hit, m._combine(sub).positions


def default_localizer(**overrides: Any) -> TunedLocalizer:
    """The product's default: the self-tuned localizer (see the module docs)."""
    return TunedLocalizer(**overrides)
