"""The placement decision: which refined hypothesis puts a later survey where it really was.

ICP fitness measures how much of the survey lands on the site's surfaces. In a building whose
corridors repeat (a grid), a short later walk that sees parts of the building the site survey
did not can fit a wrong placement (turned 90 deg, shifted by a block) better than the right one.
The WiFi field is the other witness: the survey's fingerprints against the site's database.

- :func:`wifi_residual`: median distance between the placed survey positions and where the
  product's localizer puts their scans (:func:`wifi_estimates`); ageing inflates it for every
  placement alike, so only residuals *relative* to each other are compared;
- :func:`wifi_agreement`: the share of readings of access points heard on both sides that agree
  with the site's fingerprints near the placed scans; APs that moved or went away disagree under
  every placement, the still-stable ones only under a wrong one;
- more candidates: the placement that fits the survey's own positions to their WiFi estimates
  (:func:`wifi_seed`, a robust rigid fit; its height difference says the storey), and the
  correlative peaks the stable APs agree with best (:func:`pick_by_wifi`), so the right placement
  is refined even when its wall score ranks it low;
- :func:`choose`: geometry decides alone when it is unambiguous; WiFi breaks ties among
  placements that fit about equally; and a placement whose fit is plausible (not merely
  equal) replaces them only when *both* WiFi measures clearly prefer it to every one of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from dungeon.errors import AlignmentError
from dungeon.mapping.alignparams import AlignParams
from dungeon.mapping.rigid import apply, transform_error, yaw_transform
from dungeon.types import FingerprintTable

__all__ = ["Hypothesis", "WifiEvidence", "choose", "pick_by_wifi", "refusal", "rigid_2d", "wifi_agreement",
           "wifi_estimates", "wifi_residual", "wifi_seed"]


@dataclass(eq=False)
class Hypothesis:
    """One candidate alignment and its scores."""

    transform: np.ndarray
    source: str  # 'correlative' | 'fgr' | 'wifi-picked'
    coarse_score: float = 0.0
    fitness: float = 0.0
    rmse: float = float("inf")
    wifi_residual_m: float | None = None
    wifi_agreement: float | None = None  # share of the survey's readings that agree with the site's nearby

    @property
    def yaw_deg(self) -> float:
        """Rotation about z in degrees."""
        return math.degrees(math.atan2(self.transform[1, 0], self.transform[0, 0]))

    def as_dict(self) -> dict:
        """JSON-friendly summary."""
        return {
            "source": self.source, "yaw_deg": round(self.yaw_deg, 3),
            "translation": [round(float(v), 4) for v in self.transform[:3, 3]],
            "coarse_score": round(self.coarse_score, 4), "fitness": round(self.fitness, 4),
            "rmse": round(self.rmse, 4) if math.isfinite(self.rmse) else None,
            "wifi_residual_m": None if self.wifi_residual_m is None else round(self.wifi_residual_m, 3),
            "wifi_agreement": None if self.wifi_agreement is None else round(self.wifi_agreement, 4),
        }


def refusal(message: str, candidate: Hypothesis | None) -> AlignmentError:
    """The :class:`AlignmentError` refusing a survey; ``candidate`` (attribute) is the placement refused.

    Callers that know the truth (the demo, benchmarks) can report how far off the refused
    placement was; nothing is written either way.
    """
    err = AlignmentError(message, field="survey")
    err.candidate = candidate
    return err


def distinct(a: np.ndarray, b: np.ndarray, yaw_tol_deg: float, t_tol: float) -> bool:
    """Whether two transforms differ by more than ``yaw_tol_deg`` or ``t_tol`` (m)."""
    r, t = transform_error(a, b)
    return r > yaw_tol_deg or t > t_tol


# -- WiFi ------------------------------------------------------------------------------------------
def wifi_estimates(survey: FingerprintTable, site: FingerprintTable, k: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Site-frame positions of the survey's fingerprints by the product's localizer fitted on the site.

    Returns (positions (M, 3), rows of ``survey`` they belong to, APs in common).
    """
    from dungeon.localize.knn import KNNLocalizer

    common = len(set(survey.bssids) & set(site.bssids))
    if not common or len(site) == 0 or len(survey) == 0:
        return np.zeros((0, 3)), np.zeros(0, int), common
    est = KNNLocalizer(k=min(k, len(site))).fit(site).predict_arrays(survey)
    rows = np.flatnonzero(est["known"])
    return np.asarray(est["positions"])[rows], rows, common


def wifi_residual(t: np.ndarray, own_positions: np.ndarray, anchors: np.ndarray) -> float:
    """Median distance between the survey's positions under ``t`` and their WiFi estimates (3-D: a
    placement on the wrong storey is as far off as the storey is high)."""
    moved = apply(t, own_positions)
    return float(np.median(np.linalg.norm(moved - np.asarray(anchors, float), axis=1)))


def wifi_agreement(t: np.ndarray, survey: FingerprintTable, site: FingerprintTable,
                   p: "AlignParams") -> float | None:
    """Share of the survey's readings that agree (within ``agree_db``) with site fingerprints near where ``t`` puts them.

    Only access points heard on both sides count, so the APs still stable carry the decision: a
    moved or re-powered AP disagrees under every placement alike, while the right placement puts
    each scan where the stable APs read the same. None with too few pairs to tell.
    """
    from scipy.spatial import cKDTree

    common = sorted(set(survey.bssids) & set(site.bssids))
    if not common or len(site) == 0:
        return None
    si, ti = {b: j for j, b in enumerate(survey.bssids)}, {b: j for j, b in enumerate(site.bssids)}
    q = np.asarray(survey.rssi, float)[:, [si[b] for b in common]]
    d = np.asarray(site.rssi, float)[:, [ti[b] for b in common]]
    placed = apply(t, np.asarray(survey.positions, float))
    tree = cKDTree(np.asarray(site.positions, float)[:, :2])
    agree = total = 0
    for i, near in enumerate(tree.query_ball_point(placed[:, :2], p.agree_radius_m)):
        near = [j for j in near if abs(site.positions[j, 2] - placed[i, 2]) < 2.0]
        if not near:
            continue
        both = ~np.isnan(q[i])[None] & ~np.isnan(d[near])
        diff = np.abs(np.nan_to_num(q[i])[None] - np.nan_to_num(d[near]))
        agree += int((both & (diff <= p.agree_db)).sum())
        total += int(both.sum())
    return agree / total if total >= 50 else None


@dataclass(eq=False)
class WifiEvidence:
    """The survey's and the site's fingerprints, and where the localizer puts the survey's scans."""

    survey: FingerprintTable
    site: FingerprintTable
    own: np.ndarray  # (M, 3) the located scans' positions in the survey's own frame
    anchors: np.ndarray  # (M, 3) their WiFi estimates in the site frame
    _agreement: dict = field(default_factory=dict, repr=False)

    @classmethod
    def of(cls, survey: FingerprintTable | None, site: FingerprintTable | None, p: "AlignParams") -> "WifiEvidence | None":
        """The evidence, or None without enough shared access points or located scans."""
        if survey is None or site is None or not len(survey) or not len(site):
            return None
        anchors, rows, common = wifi_estimates(survey, site, p.wifi_k)
        if not len(anchors) or common < p.min_common_aps:
            return None
        return cls(survey, site, np.asarray(survey.positions, float)[rows], anchors)

    def residual(self, t: np.ndarray) -> float:
        """:func:`wifi_residual` of a placement."""
        return wifi_residual(t, self.own, self.anchors)

    def agreement(self, t: np.ndarray, p: "AlignParams") -> float | None:
        """:func:`wifi_agreement` of a placement (cached by transform)."""
        key = np.round(np.asarray(t, float), 6).tobytes()
        if key not in self._agreement:
            self._agreement[key] = wifi_agreement(t, self.survey, self.site, p)
        return self._agreement[key]

    def seed(self) -> np.ndarray | None:
        """:func:`wifi_seed` of the located scans (the placement only)."""
        got = wifi_seed(self.own, self.anchors)
        return None if got is None else got[0]


def rigid_2d(a: np.ndarray, b: np.ndarray, w: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """(yaw, shift) of the weighted least-squares rigid map of 2-D points ``a`` onto ``b``."""
    w = np.ones(len(a)) if w is None else np.asarray(w, float)
    w = w / w.sum()
    ca, cb = w @ a, w @ b
    h = ((a - ca) * w[:, None]).T @ (b - cb)
    yaw = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = math.cos(yaw), math.sin(yaw)
    return yaw, cb - np.array([[c, -s], [s, c]]) @ ca


def wifi_seed(own_positions: np.ndarray, anchors: np.ndarray, iterations: int = 10) -> tuple[np.ndarray, float] | None:
    """A placement (4x4; yaw, shift, and z the median height difference: the storey) fitting the
    survey's own positions to their WiFi estimates, robust to badly located scans (Cauchy weights
    at twice the median residual), and its median 2-D residual (m). None with fewer than 5
    estimates or a walk under 1 m across."""
    dz = float(np.median(np.asarray(anchors, float)[:, 2] - np.asarray(own_positions, float)[:, 2])) if len(anchors) else 0.0
    a = np.asarray(own_positions, float)[:, :2]
    b = np.asarray(anchors, float)[:, :2]
    if len(a) < 5 or np.ptp(a, axis=0).max() < 1.0:
        return None
    w = np.ones(len(a))
    for _ in range(max(1, iterations)):
        yaw, shift = rigid_2d(a, b, w)
        rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        r = np.linalg.norm(a @ rot.T + shift - b, axis=1)
        w = 1.0 / (1.0 + (r / max(2.0 * float(np.median(r)), 0.5)) ** 2)
    return yaw_transform(yaw, (shift[0], shift[1], dz)), float(np.median(r))


def pick_by_wifi(peaks: list[Hypothesis], best_score: float, wifi: WifiEvidence, p: "AlignParams") -> list[Hypothesis]:
    """The correlative peaks (beyond the refined ones) the WiFi field prefers: the ``wifi_picks``
    with the best stable-AP agreement among those scoring at least ``plausible_share`` of the best
    peak's ``best_score``, plus the one with the lowest residual. Labelled ``source='wifi-picked'``."""
    pool = [h for h in peaks if h.coarse_score >= p.plausible_share * best_score]
    if not pool:
        return []
    ranked = sorted(pool, key=lambda h: -(wifi.agreement(h.transform, p) or 0.0))[: p.wifi_picks]
    nearest = min(pool, key=lambda h: wifi.residual(h.transform), default=None)
    chosen: list[Hypothesis] = []
    for h in ranked + ([nearest] if nearest is not None else []):
        if all(h is not c for c in chosen):
            chosen.append(h)
    return [Hypothesis(h.transform, "wifi-picked", h.coarse_score) for h in chosen]


def choose(uniq: list[Hypothesis], wifi: WifiEvidence | None, p: "AlignParams",
           step: Callable[[str], Any] = lambda msg: None) -> tuple[Hypothesis, str]:
    """(chosen hypothesis, who decided) among refined hypotheses (best fitness first); raises :func:`refusal`.

    1. Geometry: the best fitness wins unless rivals (fitness >= ``ambiguity_ratio`` x best and
       really different: a mirror image, a corridor shift) compete.
    2. A plausible rival (fitness >= ``plausible_share`` x best and >= ``min_fitness``, not
       competing) replaces the competing placements only when both WiFi measures prefer it over
       every one of them: agreement higher by ``overrule_agreement`` and a lower residual (a field
       that merely disagrees everywhere overrules nothing).
    3. Competing rivals: the WiFi residual breaks the tie (winner below ``wifi_margin`` x the
       runner-up's; ``'wifi (clear)'`` below ``wifi_clear_margin`` x, which :func:`check
       <dungeon.mapping.align.check>` does not hold to ``max_wifi_residual_m``), else the
       stable-AP agreement (``agree_margin``), else refused (or, with ``refuse_ambiguous`` off,
       the best residual).
    """
    best = uniq[0]
    competing = [best]
    rivals = []
    for h in uniq[1:]:
        if not all(distinct(h.transform, c.transform, p.rival_yaw_deg, p.rival_shift_m) for c in competing):
            continue
        if h.fitness >= p.ambiguity_ratio * best.fitness:
            competing.append(h)
        else:
            rivals.append(h)
    if wifi is None:
        if len(competing) > 1 and p.refuse_ambiguous:
            raise refusal(
                f"ambiguous alignment: {len(competing)} distinct hypotheses fit the geometry about equally "
                f"(fitness {competing[0].fitness:.2f} vs {competing[1].fitness:.2f}; yaw {competing[0].yaw_deg:.0f} vs "
                f"{competing[1].yaw_deg:.0f} deg), a symmetric building, and no shared WiFi fingerprints to decide",
                best)
        return best, "geometry"
    step("WiFi check")
    for h in uniq:
        h.wifi_residual_m = wifi.residual(h.transform)
    plausible = [h for h in rivals if h.fitness >= max(p.min_fitness, p.plausible_share * best.fitness)
                 and all(h.wifi_residual_m < c.wifi_residual_m for c in competing)]
    if plausible:
        step("WiFi: stable access points")
        for h in competing + plausible:
            h.wifi_agreement = wifi.agreement(h.transform, p)
        if all(c.wifi_agreement is not None for c in competing):
            top = max(c.wifi_agreement for c in competing) + p.overrule_agreement
            clear = [h for h in plausible if h.wifi_agreement is not None and h.wifi_agreement >= top]
            if clear:
                return max(clear, key=lambda h: (h.wifi_agreement, h.fitness)), "wifi (stable APs)"
    if len(competing) == 1:
        return best, "geometry"
    competing.sort(key=lambda h: h.wifi_residual_m)  # the geometry cannot tell: the WiFi field breaks the tie
    first, second = competing[0], competing[1]
    if first.wifi_residual_m < p.wifi_clear_margin * second.wifi_residual_m:
        return first, "wifi (clear)"  # however aged the field, the others are several times farther off
    if first.wifi_residual_m < p.wifi_margin * second.wifi_residual_m:
        return first, "wifi"
    step("WiFi: stable access points")  # an aged field places everything badly
    for h in competing:
        h.wifi_agreement = wifi.agreement(h.transform, p)
    ranked = sorted(competing, key=lambda h: -(h.wifi_agreement or 0.0))
    a, b = ranked[0].wifi_agreement, ranked[1].wifi_agreement
    if a is not None and (b is None or a >= b + p.agree_margin):
        return ranked[0], "wifi (stable APs)"
    if p.refuse_ambiguous:
        raise refusal(
            f"ambiguous alignment: {len(competing)} hypotheses fit the geometry (fitness "
            f"{first.fitness:.2f} vs {second.fitness:.2f}) and the WiFi field does not separate them "
            f"({first.wifi_residual_m:.1f} m vs {second.wifi_residual_m:.1f} m; agreeing readings "
            f"{_share(a)} vs {_share(b)})", best)
    return first, "wifi"


def _share(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"
