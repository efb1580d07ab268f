"""Merging a re-survey into a site: newer fingerprints supersede older ones nearby.

The policy (:class:`MergePolicy`), in words:

- An older fingerprint is **superseded** (left out of the new version) when a newer one lies within
  ``radius_m`` of it (2-D distance, on the same floor unless ``same_floor`` is off) and is newer by
  at least ``min_age_gap_s`` (so fingerprints of one walk, or of two walks on the same day, never
  supersede each other). With ``radius_per_day_m`` > 0 the reach grows with the age gap:
  ``r = min(radius_m + radius_per_day_m * gap_days, max_radius_m)`` (a month-old map is replaced
  over a wider area than yesterday's).
- This is symmetric in time: merging an *older* archive survey adds its fingerprints only where the
  site has nothing newer nearby.
- Older fingerprints elsewhere **stay**, marked with their age: the version's ``meta["ages"]``
  gives, per survey, the count kept, the median age in days relative to the newest fingerprint,
  and the time weight ``0.5 ** (age_days / half_life_days)`` (:func:`age_weights` computes it per
  fingerprint for a localizer that wants to down-weight old evidence).
- ``max_age_days`` (off by default) drops kept fingerprints older than that even where nothing
  newer replaces them (coverage is lost there: use with care).
- A survey must be in the site frame (``frame='site'``, i.e. aligned) and overlap the site: at
  least ``min_overlap`` of its fingerprints (or all, when it has fewer) within ``overlap_radius_m``
  of the site's current fingerprints. Otherwise :class:`ConflictError` and the site is untouched.

Every merge publishes a new version (:meth:`SiteStore.publish`); earlier versions stay readable and
:func:`rollback` serves one again.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from dungeon.config import Config, setting
from dungeon.errors import ConfigError, ConflictError, InputError
from dungeon.fingerprints.store import SiteStore
from dungeon.types import FingerprintTable

DAY_S = 86400.0
#: Floors are kept apart in the KD-tree by this offset on a third axis (metres).
_FLOOR_SEPARATION = 1.0e6


@dataclass(frozen=True)
class MergePolicy(Config):
    """How a new survey supersedes older fingerprints (see the module docstring)."""

    radius_m: float = setting(2.0, help="a newer fingerprint supersedes older ones within this (m)", ge=0)
    same_floor: bool = setting(True, help="supersede only on the same floor")
    min_age_gap_s: float = setting(3600.0, help="only supersede when newer by at least this (s)", ge=0)
    radius_per_day_m: float = setting(0.0, help="reach grows by this per day of age gap (m)", ge=0)
    max_radius_m: float = setting(10.0, help="largest superseding reach (m)", ge=0)
    half_life_days: float = setting(90.0, help="time-weight half-life recorded for kept fingerprints", gt=0)
    max_age_days: float | None = setting(None, help="drop kept fingerprints older than this (off: None)",
                                         gt=0, optional=True)
    overlap_radius_m: float = setting(5.0, help="a survey overlaps the site within this (m)", gt=0)
    min_overlap: int = setting(3, help="fingerprints that must overlap the site", ge=1)
    validate_on_holdout: bool = setting(True, help="refuse a merge that raises the error on held-back scans")
    max_worsening: float = setting(1.05, help="refuse when the held-back p75 grows beyond this factor (and "
                                              "the per-scan errors grow by over three standard errors)", ge=1)

    def validate(self) -> "MergePolicy":
        """Field bounds, and ``max_radius_m >= radius_m``; returns self."""
        super().validate()
        if self.max_radius_m < self.radius_m:
            raise ConfigError(f"merge policy max_radius_m={self.max_radius_m!r} is below radius_m="
                              f"{self.radius_m!r}", field="max_radius_m")
        return self

    def reach(self, gap_s: np.ndarray) -> np.ndarray:
        """Superseding radius (m) for age gaps ``gap_s`` (seconds)."""
        r = self.radius_m + self.radius_per_day_m * np.maximum(gap_s, 0.0) / DAY_S
        return np.minimum(r, self.max_radius_m)


def _keyed_points(positions: np.ndarray, floors: np.ndarray, same_floor: bool) -> np.ndarray:
    """(x, y, floor offset): 2-D distance within a floor, far apart across floors."""
    xy = np.asarray(positions, dtype=float)[:, :2]
    f = np.asarray(floors, dtype=float) * _FLOOR_SEPARATION if same_floor else np.zeros(len(xy))
    return np.column_stack([xy, f])


def supersede(
    old: FingerprintTable, new: FingerprintTable, policy: MergePolicy | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Masks (old superseded, new superseded) by the policy's radius and age-gap rule."""
    policy = (policy or MergePolicy()).validate()
    old_sup = np.zeros(len(old), dtype=bool)
    new_sup = np.zeros(len(new), dtype=bool)
    if len(old) == 0 or len(new) == 0:
        return old_sup, new_sup
    po = _keyed_points(old.positions, old.floors, policy.same_floor)
    pn = _keyed_points(new.positions, new.floors, policy.same_floor)
    from scipy.spatial import cKDTree  # imported on use: the CLI's start-up needs only the configs

    tree = cKDTree(pn)
    pairs = tree.query_ball_point(po, r=policy.max_radius_m if policy.radius_per_day_m > 0 else policy.radius_m)
    oi = np.repeat(np.arange(len(old)), [len(p) for p in pairs])
    if oi.size == 0:
        return old_sup, new_sup
    ni = np.concatenate([np.asarray(p, dtype=np.int64) for p in pairs])
    dist = np.linalg.norm(po[oi, :2] - pn[ni, :2], axis=1)
    gap = new.times[ni] - old.times[oi]  # > 0: the new one is newer
    within = dist <= policy.reach(np.abs(gap)) + 1e-9
    newer = within & (gap >= policy.min_age_gap_s)
    older = within & (-gap >= policy.min_age_gap_s)
    old_sup[oi[newer]] = True
    new_sup[ni[older]] = True
    return old_sup, new_sup


def overlap_count(site: FingerprintTable, new: FingerprintTable, radius_m: float, same_floor: bool = True) -> int:
    """How many of ``new``'s fingerprints lie within ``radius_m`` of one of ``site``'s."""
    if len(site) == 0 or len(new) == 0:
        return 0
    from scipy.spatial import cKDTree

    tree = cKDTree(_keyed_points(site.positions, site.floors, same_floor))
    d, _ = tree.query(_keyed_points(new.positions, new.floors, same_floor), k=1, distance_upper_bound=radius_m)
    return int(np.isfinite(d).sum())


def fingerprint_ages_days(table: FingerprintTable, reference_time: float | None = None) -> np.ndarray:
    """Age of each fingerprint in days before ``reference_time`` (default: the newest one); NaN unknown."""
    t = np.asarray(table.times, dtype=float)
    if reference_time is None:
        reference_time = float(np.nanmax(t)) if np.isfinite(t).any() else float("nan")
    return (reference_time - t) / DAY_S


def age_weights(
    table: FingerprintTable, policy: MergePolicy | None = None, reference_time: float | None = None
) -> np.ndarray:
    """Time weight of each fingerprint, ``0.5 ** (age / half_life)``; 1 where the age is unknown."""
    policy = policy or MergePolicy()
    age = np.maximum(fingerprint_ages_days(table, reference_time), 0.0)
    w = np.power(0.5, age / policy.half_life_days)
    return np.where(np.isfinite(w), w, 1.0)


def _fill_times(table: FingerprintTable, survey_times: dict[int, float]) -> FingerprintTable:
    """Unknown fingerprint times fall back to their survey's start (or creation) time."""
    t = np.asarray(table.times, dtype=float).copy()
    missing = ~np.isfinite(t)
    if missing.any() and table.survey_ids is not None:
        t[missing] = [survey_times.get(int(s), np.nan) for s in table.survey_ids[missing]]
    table.times = t
    return table


def _survey_time(s: dict) -> float:
    for key in ("start_utc", "end_utc", "created_at"):
        if s.get(key) is not None:
            return float(s[key])
    return float("nan")


def plan_merge(
    site: FingerprintTable, new: FingerprintTable, policy: MergePolicy | None = None
) -> dict:
    """What a merge would do, without writing: kept/superseded ids, ages per survey."""
    policy = (policy or MergePolicy()).validate()
    old_sup, new_sup = supersede(site, new, policy)
    kept_old = site.subset(~old_sup)
    kept_new = new.subset(~new_sup)
    all_t = np.concatenate([site.times, new.times])
    ref = float(np.nanmax(all_t)) if np.isfinite(all_t).any() else float("nan")
    dropped_aged = np.zeros(len(kept_old), dtype=bool)
    if policy.max_age_days is not None and len(kept_old):
        dropped_aged = fingerprint_ages_days(kept_old, ref) > policy.max_age_days
    members = np.union1d(kept_old.ids[~dropped_aged], kept_new.ids).astype(np.int64)
    ages: dict[str, dict] = {}
    pool = [kept_old.subset(~dropped_aged), kept_new]
    for part in pool:
        if part.survey_ids is None or len(part) == 0:
            continue
        a = fingerprint_ages_days(part, ref)
        for sid in np.unique(part.survey_ids):
            m = part.survey_ids == sid
            med = float(np.nanmedian(a[m])) if np.isfinite(a[m]).any() else float("nan")
            entry = ages.setdefault(str(int(sid)), {"count": 0})
            entry["count"] += int(m.sum())
            entry["median_age_days"] = None if math.isnan(med) else round(med, 4)
            entry["weight"] = None if math.isnan(med) else round(0.5 ** (max(med, 0.0) / policy.half_life_days), 6)
    return {
        "members": members,
        "superseded_ids": np.sort(site.ids[old_sup]).astype(np.int64),
        "rejected_new_ids": np.sort(new.ids[new_sup]).astype(np.int64),
        "aged_out_ids": np.sort(kept_old.ids[dropped_aged]).astype(np.int64),
        "reference_time": ref,
        "ages": ages,
    }


HOLDOUT_CELL_M = 4.0


def stack_tables(parts: list[FingerprintTable]) -> FingerprintTable:
    """The rows of every table in order, over the union of their AP columns (sparse); survey ids kept
    when every part has them."""
    from dungeon.types import RssiMatrix

    bssids = list(dict.fromkeys(b for t in parts for b in t.bssids))
    index = {b: j for j, b in enumerate(bssids)}
    readings = RssiMatrix.vstack([t.readings.remap_columns(np.array([index[b] for b in t.bssids], dtype=np.int64),
                                                           len(bssids)) for t in parts])
    cat = lambda name: np.concatenate([np.asarray(getattr(t, name)) for t in parts])  # noqa: E731
    return FingerprintTable(bssids=bssids, readings=readings, positions=cat("positions"), floors=cat("floors"),
                            buildings=cat("buildings"), times=cat("times"), ids=cat("ids"),
                            survey_ids=cat("survey_ids") if all(t.survey_ids is not None for t in parts) else None)


def holdout_check(site: FingerprintTable, new: FingerprintTable, policy: MergePolicy,
                  k: int = 3, fill: float = -100.0, planner=None, trusted: np.ndarray | None = None,
                  today_overrides: bool = True) -> dict | None:
    """Would merging ``new`` raise the error? Held-back scans localized against both maps.

    Both surveys are split by area (alternate grid cells, at least four superseding radii wide so
    a cell's interior keeps its fingerprints). Two checks, each of the candidate (the merge of the
    rest) against the current map (the rest of the site), k-NN on dBm: the new survey's held-back
    scans (does the merge serve today's scans worse?), and the site's own held-back fingerprints,
    whose positions do not depend on the new survey (does the new survey corrupt what was right?).
    The new survey's scans speak for today's radio: when they are clearly served better, the site's
    older fingerprints localizing worse against the fresher map is the change itself, not damage,
    so that check then does not refuse. The deciding check is returned (``refuse`` says whether
    it refuses); None when a side has fewer than 10 scans. ``planner(base, add)`` gives a merge's
    member ids (default: :func:`plan_merge` by ``policy``; a phone refresh passes its own);
    ``trusted`` (a mask over ``site``) limits the site's held-back fingerprints to those whose
    positions and radio may judge the new survey (a phone refresh: the fresh surveyed ones);
    ``today_overrides`` off: the new survey's scans being served better never excuses the site's
    check (a phone walk's positions are estimated: its scans agree with themselves by construction).
    """
    from dungeon.localize.knn import KNNLocalizer

    reach = policy.max_radius_m if policy.radius_per_day_m > 0 else policy.radius_m
    size = max(HOLDOUT_CELL_M, 4.0 * reach)

    def held(t: FingerprintTable) -> np.ndarray:
        cell = np.floor(np.asarray(t.positions, float)[:, :2] / size).astype(np.int64)
        return (((cell[:, 0] + cell[:, 1]) % 2) == 1) & (np.diff(t.readings.indptr) > 0)

    def errors(db: FingerprintTable, test: FingerprintTable) -> np.ndarray:
        loc = KNNLocalizer(k=int(min(k, len(db))), fill=fill, calibrate=False).fit(db)
        a = loc.predict_arrays(test)
        return np.linalg.norm(a["positions"][:, :2] - test.positions[:, :2], axis=1)

    def compare(base: FingerprintTable, add: FingerprintTable, test: FingerprintTable, what: str) -> dict | None:
        if len(test) < 10 or len(base) < k or len(add) == 0:
            return None
        members = planner(base, add) if planner is not None else plan_merge(base, add, policy)["members"]
        cand = stack_tables([base.subset(np.isin(base.ids, members)), add.subset(np.isin(add.ids, members))])
        e_cur, e_new = errors(base, test), errors(cand, test)
        ok = np.isfinite(e_cur) & np.isfinite(e_new)
        if ok.sum() < 10:
            return None
        diff = e_new[ok] - e_cur[ok]
        return {"validated_on": what, "held_back": int(ok.sum()),
                "current_p75": round(float(np.percentile(e_cur[ok], 75)), 4),
                "candidate_p75": round(float(np.percentile(e_new[ok], 75)), 4),
                "mean_change_m": round(float(diff.mean()), 4),
                "change_se_m": round(float(diff.std(ddof=1) / np.sqrt(len(diff))), 4)}

    hn, ho = held(new), held(site) & (True if trusted is None else np.asarray(trusted, bool))
    today = compare(site, new.subset(~hn), new.subset(hn), "held-back scans of the new survey")
    older = compare(site.subset(~ho), new, site.subset(ho), "held-back fingerprints of the site")
    for c in (today, older):
        if c is not None:
            c["refuse"] = merge_is_worse(c, policy)
    if today_overrides and older is not None and older["refuse"] and today is not None and clearly_better(today):
        older["refuse"] = False  # today's scans are served clearly better: the radio changed
    checks = [c for c in (today, older) if c is not None]
    if not checks:
        return None
    return max(checks, key=lambda c: (c["refuse"], c["mean_change_m"] / max(c["change_se_m"], 1e-9)))


def merge_is_worse(check: dict, policy: MergePolicy) -> bool:
    """The held-back p75 grows beyond ``max_worsening`` and the per-scan errors grow by more than
    three standard errors (a clear change, not the sampling noise of a small re-survey)."""
    return (check["candidate_p75"] > policy.max_worsening * check["current_p75"]
            and check["mean_change_m"] > 3.0 * check["change_se_m"])


def clearly_better(check: dict) -> bool:
    """The per-scan errors fall by more than three standard errors."""
    return check["mean_change_m"] < -3.0 * check["change_se_m"]


def merge_survey(store: SiteStore, survey_id: int, policy: MergePolicy | None = None) -> int:
    """Publish a new version where ``survey_id``'s fingerprints supersede older ones nearby; its id.

    Refuses (``ConflictError``, nothing written) a survey not yet in the site frame, one already in
    the current version, or one that does not overlap the site's current fingerprints.
    """
    policy = (policy or MergePolicy()).validate()
    survey = store.survey(int(survey_id))
    if survey.get("kind") == "phone":
        raise ConflictError(f"survey {survey_id} is a phone-only walk (estimated positions): refresh from it with "
                            "`dungeon merge` (dungeon.freshness.phone_refresh.merge_phone_survey)", field="survey")
    if survey["frame"] != "site":
        raise ConflictError(
            f"survey {survey_id} is in its own frame (frame={survey['frame']!r}): align it into the "
            "site frame first (dungeon align)",
            field="frame",
        )
    new = store.load_table(survey_id=int(survey_id))
    if len(new) == 0:
        raise InputError(f"survey {survey_id} has no fingerprints to merge", field="survey")
    survey_times = {int(s["id"]): _survey_time(s) for s in store.surveys()}
    current = store.current_version()
    members = store.members()
    if np.isin(new.ids, members).all() and len(members):
        raise ConflictError(f"survey {survey_id} is already in the current version {current}", field="survey")
    site = store.load_table() if current is not None else None
    if site is not None:
        keep = ~np.isin(site.ids, new.ids)
        site = site.subset(keep)
    new = _fill_times(new, survey_times)
    if site is None or len(site) == 0:
        plan = plan_merge(new.subset(np.zeros(0, dtype=np.int64)), new, policy)
        overlap = len(new)
    else:
        site = _fill_times(site, survey_times)
        overlap = overlap_count(site, new, policy.overlap_radius_m, policy.same_floor)
        needed = min(policy.min_overlap, len(new))
        if overlap < needed:
            raise ConflictError(
                f"survey {survey_id} does not overlap site {store.site!r}: {overlap} of its {len(new)} "
                f"fingerprints lie within {policy.overlap_radius_m:g} m of the site's (expected at least "
                f"{needed}); is it aligned into the site frame?",
                field="survey",
            )
        plan = plan_merge(site, new, policy)
    check = holdout_check(site, new, policy) if site is not None and len(site) and policy.validate_on_holdout else None
    if check is not None and check["refuse"]:
        raise ConflictError(
            f"merging survey {survey_id} would raise the error: {check['held_back']} {check['validated_on']} "
            f"localize with p75 {check['candidate_p75']:.2f} m against the merged map vs "
            f"{check['current_p75']:.2f} m against the current version (limit x{policy.max_worsening:g}; mean "
            f"change +{check['mean_change_m']:.2f} m, standard error {check['change_se_m']:.2f}); nothing was "
            "published", field="survey")
    meta = {
        "kind": "merge",
        "merged_survey": int(survey_id),
        "base_version": current,
        "policy": asdict(policy),
        "merged_at": time.time(),
        "reference_time": plan["reference_time"],
        "added": int(len(new) - len(plan["rejected_new_ids"])),
        "superseded": int(len(plan["superseded_ids"])),
        "rejected_older": int(len(plan["rejected_new_ids"])),
        "aged_out": int(len(plan["aged_out_ids"])),
        "overlap": int(overlap),
        "ages": plan["ages"],
        "superseded_ids": plan["superseded_ids"].tolist() if len(plan["superseded_ids"]) <= 100000 else None,
        "holdout": check,
    }
    note = (
        f"merge survey {survey_id}: +{meta['added']} new, {meta['superseded']} superseded within "
        f"{policy.radius_m:g} m"
    )
    return store.publish(plan["members"], note, meta)


def merged_version_of(store: SiteStore, survey_id: int) -> dict | None:
    """The version that merged ``survey_id`` (latest if several), or None."""
    found = None
    for v in store.versions():
        if v["meta"].get("merged_survey") == int(survey_id):
            found = v
    return found


def rollback(store: SiteStore, version: int) -> int:
    """Serve ``version`` again (nothing is deleted); returns it."""
    store.rollback(int(version))
    return int(version)
