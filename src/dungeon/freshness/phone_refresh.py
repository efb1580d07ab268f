"""Refreshing a site from phone-only walks: estimated fingerprints merged for what they are.

A ``phone`` survey (:mod:`dungeon.workflows.phonewalks`) holds fingerprints whose positions the
smoother estimated, each with its 68 % radius ``sigma``. :func:`merge_phone_survey` publishes a
version by :class:`PhoneMergePolicy`:

- **weighted by their uncertainty**: an estimated fingerprint joins by the one rule of
  :func:`dungeon.fingerprints.estimated.estimated_keep` (``estimated``: its radius at most 4 m) and
  weighs ``w = min(1, (sigma_ref / sigma) ** 2)``. An older fingerprint is
  superseded only where the newer estimated ones within ``radius_m`` (same floor) weigh at least
  ``min_weight`` together, and are newer by the site policy's ``min_age_gap_s``;
- **never replacing fresh surveyed ones**: a surveyed (LiDAR-placed) fingerprint less than
  ``lidar_fresh_days`` older than the walk is kept whatever the weight (the estimated ones join it);
- **adopting new APs** (the estimated fingerprints carry them) and **dropping dead ones**: an AP the
  site heard in at least ``min_pairs`` fingerprints co-located with the walk (within
  ``pair_radius_m``) that the walk heard in at most ``gone_fraction`` of them
  (:func:`dungeon.freshness.changes.ap_changes`) is retired: the version ignores its readings in
  fingerprints older than the walk (:meth:`SiteStore.publish` ``retire``);
- **guarded**: the held-back check of :func:`dungeon.fingerprints.merge.holdout_check` with this
  policy's plan refuses a refresh that raises the error (ConflictError, nothing published): on the
  walk's own held-back scans (at their estimated positions), and on the site's held-back *fresh
  surveyed* fingerprints (less than ``lidar_fresh_days`` older than the walk: positions and radio
  that can judge it; older ones localizing worse against a fresher map is the change itself). The
  walk's own scans being served better never excuses harm to those (its positions are estimated).

The version's ``meta["phone_refresh"]`` says which areas (plan-frame cells of ``cell_m``) the walk
refreshed, how sure its placement was there (median ``sigma``), and which APs it adopted and retired;
:func:`phone_refreshes` lists them for the health and site reports.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from dungeon.config import Config, nested, setting
from dungeon.errors import ConflictError, InputError
from dungeon.fingerprints.estimated import EstimatedPolicy, estimated_keep
from dungeon.fingerprints.merge import (
    DAY_S, MergePolicy, _fill_times, _keyed_points, _survey_time, holdout_check, merge_survey,
    overlap_count,
)
from dungeon.fingerprints.store import SiteStore
from dungeon.freshness.changes import ChangeParams, ap_changes
from dungeon.types import FingerprintTable


@dataclass(frozen=True)
class PhoneMergePolicy(Config):
    """How estimated (phone-walk) fingerprints refresh a site (see the module docstring)."""

    radius_m: float = setting(3.0, help="an estimated fingerprint speaks for older ones within this (m)", gt=0)
    sigma_ref_m: float = setting(2.0, help="an estimated fingerprint this sure (68 % radius, m) weighs 1; "
                                           "weight falls as (sigma_ref / sigma)^2", gt=0)
    min_weight: float = setting(1.0, help="older fingerprints are superseded where the newer estimated ones "
                                          "within radius_m weigh at least this together", gt=0)
    estimated: EstimatedPolicy = nested(EstimatedPolicy, "which estimated fingerprints join at all")
    lidar_fresh_days: float = setting(3.0, help="surveyed fingerprints less than this many days older than the "
                                                "walk are never superseded by estimated ones", ge=0)
    retire_dead_aps: bool = setting(True, help="retire APs the walk no longer hears where the site did")
    traffic_dead_aps: bool = setting(True, help="also retire APs the walk's scans show vanished without their "
                                                "positions (dungeon.freshness.traffic)")
    pair_radius_m: float = setting(4.0, help="co-location radius (m) of the dead-AP evidence", gt=0)
    min_pairs: int = setting(5, help="co-located pairs an AP needs before it can be retired", ge=1)
    gone_fraction: float = setting(0.1, help="retired when the walk hears it in at most this share of the pairs",
                                   ge=0, lt=1)
    cell_m: float = setting(8.0, help="area size (m) of the refreshed-areas summary", gt=0)


def weights(sigma: np.ndarray, policy: PhoneMergePolicy) -> np.ndarray:
    """Each estimated fingerprint's weight from its 68 % radius (NaN = surveyed: 1)."""
    s = np.asarray(sigma, dtype=float)
    w = np.minimum(1.0, (policy.sigma_ref_m / np.maximum(s, 1e-9)) ** 2)
    return np.where(np.isfinite(s), w, 1.0)


def plan_phone_merge(site: FingerprintTable, site_sigma: np.ndarray, new: FingerprintTable, new_sigma: np.ndarray,
                     policy: MergePolicy, phone: PhoneMergePolicy) -> dict:
    """What a phone refresh would do, without writing: members, superseded, protected, dropped-unsure ids."""
    from scipy.spatial import cKDTree

    sure = estimated_keep(new_sigma, phone.estimated)
    add = new.subset(sure)
    w = weights(np.asarray(new_sigma, float)[sure], phone)
    superseded = np.zeros(len(site), dtype=bool)
    protected = np.zeros(len(site), dtype=bool)
    rejected = np.zeros(len(add), dtype=bool)
    if len(site) and len(add):
        ps = _keyed_points(site.positions, site.floors, policy.same_floor)
        pn = _keyed_points(add.positions, add.floors, policy.same_floor)
        pairs = cKDTree(pn).query_ball_point(ps, r=phone.radius_m)
        surveyed = ~np.isfinite(np.asarray(site_sigma, float))
        for j, near in enumerate(pairs):
            if not near:
                continue
            near = np.asarray(near, dtype=np.int64)
            gap = add.times[near] - site.times[j]
            newer = near[gap >= policy.min_age_gap_s]
            if surveyed[j] and len(newer) and np.all(add.times[newer] - site.times[j] < phone.lidar_fresh_days * DAY_S):
                protected[j] = True
                continue
            if surveyed[j]:
                newer = newer[add.times[newer] - site.times[j] >= phone.lidar_fresh_days * DAY_S]
            if w[newer].sum() >= phone.min_weight:
                superseded[j] = True
            older = near[-gap >= policy.min_age_gap_s]  # an archive walk older than the site: not over it
            rejected[older] = True
    members = np.union1d(site.ids[~superseded], add.ids[~rejected]).astype(np.int64)
    return {"members": members, "superseded_ids": np.sort(site.ids[superseded]).astype(np.int64),
            "protected_ids": np.sort(site.ids[protected]).astype(np.int64),
            "unsure_ids": np.sort(new.ids[~sure]).astype(np.int64),
            "rejected_older_ids": np.sort(add.ids[rejected]).astype(np.int64)}


def dead_aps(site: FingerprintTable, new: FingerprintTable, phone: PhoneMergePolicy) -> list[str]:
    """APs the site heard where the walk went that the walk no longer hears: by co-located pairs at the
    walk's estimated positions, and (``traffic_dead_aps``) by what the map's neighbours of each scan say
    it should hear (:func:`dungeon.freshness.traffic.learn`, no positions needed)."""
    params = ChangeParams(radius_m=phone.pair_radius_m, min_pairs=phone.min_pairs, gone_fraction=phone.gone_fraction)
    changes, _ = ap_changes(site, new, params)
    dead = {a.bssid for a in changes if a.status == "disappeared"}
    if phone.traffic_dead_aps:
        from dungeon.freshness.traffic import learn

        dead |= set(learn(site, new).vanished)
    return sorted(dead)


def refreshed_areas(new: FingerprintTable, sigma: np.ndarray, superseded: int, phone: PhoneMergePolicy) -> list[dict]:
    """The cells of ``cell_m`` (site frame, per floor) the walk's added fingerprints cover: count and median sigma."""
    if not len(new):
        return []
    cell = np.floor(new.positions[:, :2] / phone.cell_m).astype(np.int64)
    keys = [(int(f), int(a), int(b)) for f, (a, b) in zip(new.floors, cell)]
    out = []
    for key in sorted(set(keys)):
        m = np.asarray([k == key for k in keys])
        f, a, b = key
        out.append({"floor": f, "x0": a * phone.cell_m, "y0": b * phone.cell_m, "size_m": phone.cell_m,
                    "fingerprints": int(m.sum()), "sigma_median_m": round(float(np.median(sigma[m])), 3)})
    return out


def merge_phone_survey(store: SiteStore, survey_id: int, policy: MergePolicy | None = None,
                       phone: PhoneMergePolicy | None = None) -> int:
    """Publish a version refreshed from phone survey ``survey_id`` (see the module docstring); its id.

    Refuses (ConflictError, nothing written) a survey that is not a phone survey, one already in the
    current version, one that does not overlap the site, and one the held-back check finds worse."""
    policy = (policy or MergePolicy()).validate()
    phone = phone or PhoneMergePolicy()
    s = store.survey(int(survey_id))
    if s.get("kind") != "phone":
        raise ConflictError(f"survey {survey_id} is a {s.get('kind', 'survey')!r} survey: merge it with "
                            "dungeon.fingerprints.merge.merge_survey", field="survey")
    new = store.load_table(survey_id=int(survey_id))
    if not len(new):
        raise InputError(f"survey {survey_id} has no fingerprints to merge", field="survey")
    members = store.members()
    if len(members) and np.isin(new.ids, members).all():
        raise ConflictError(f"survey {survey_id} is already in the current version {store.current_version()}",
                            field="survey")
    times = {int(x["id"]): _survey_time(x) for x in store.surveys()}
    site = store.load_table()
    site = _fill_times(site.subset(~np.isin(site.ids, new.ids)), times)
    new = _fill_times(new, times)
    if not len(site):
        raise ConflictError(f"site {store.site!r} has no published fingerprints to refresh", field="site")
    new_sigma, site_sigma = store.placement_sigma(new.ids), store.placement_sigma(site.ids)
    overlap = overlap_count(site, new, policy.overlap_radius_m, policy.same_floor)
    if overlap < min(policy.min_overlap, len(new)):
        raise ConflictError(f"phone survey {survey_id} does not overlap site {store.site!r}: {overlap} of its "
                            f"{len(new)} fingerprints lie within {policy.overlap_radius_m:g} m of the site's", field="survey")
    plan = plan_phone_merge(site, site_sigma, new, new_sigma, policy, phone)
    sig = dict(zip(new.ids.tolist(), new_sigma.tolist())) | dict(zip(site.ids.tolist(), site_sigma.tolist()))

    def planner(base: FingerprintTable, add: FingerprintTable) -> np.ndarray:
        return plan_phone_merge(base, np.asarray([sig[i] for i in base.ids.tolist()]), add,
                                np.asarray([sig[i] for i in add.ids.tolist()]), policy, phone)["members"]

    fresh = ~np.isfinite(site_sigma) & (np.nanmin(new.times) - site.times < phone.lidar_fresh_days * DAY_S)
    check = (holdout_check(site, new, policy, planner=planner, trusted=fresh, today_overrides=False)
             if policy.validate_on_holdout else None)
    if check is not None and check["refuse"]:
        raise ConflictError(
            f"refreshing from phone survey {survey_id} would raise the error: {check['held_back']} "
            f"{check['validated_on']} localize with p75 {check['candidate_p75']:.2f} m against the refreshed map vs "
            f"{check['current_p75']:.2f} m against the current version; nothing was published", field="survey")
    added = new.subset(np.isin(new.ids, plan["members"]))
    retire = {b: float(np.nanmin(new.times)) for b in dead_aps(site, new, phone)} if phone.retire_dead_aps else {}
    known = set(site.bssids[j] for j in np.flatnonzero(site.heard_columns()))
    adopted = sorted(set(added.bssids[j] for j in np.flatnonzero(added.heard_columns())) - known)
    added_sigma = np.asarray([sig[i] for i in added.ids.tolist()])
    meta = {
        "kind": "phone_refresh", "merged_survey": int(survey_id), "base_version": store.current_version(),
        "policy": asdict(policy), "phone_policy": asdict(phone), "merged_at": time.time(),
        "added": int(len(added)), "superseded": int(len(plan["superseded_ids"])),
        "protected_fresh": int(len(plan["protected_ids"])), "unsure_dropped": int(len(plan["unsure_ids"])),
        "rejected_older": int(len(plan["rejected_older_ids"])), "overlap": int(overlap),
        "holdout": check,
        "phone_refresh": {
            "survey": int(survey_id), "walk_start_utc": float(np.nanmin(new.times)),
            "sigma_median_m": round(float(np.median(added_sigma)), 3) if len(added_sigma) else None,
            "areas": refreshed_areas(added, added_sigma, len(plan["superseded_ids"]), phone),
            "adopted_aps": adopted, "retired_aps": sorted(retire),
        },
        "superseded_ids": plan["superseded_ids"].tolist(),
    }
    note = (f"phone refresh from survey {survey_id}: +{meta['added']} estimated, {meta['superseded']} superseded, "
            f"{meta['protected_fresh']} fresh surveyed kept, {len(adopted)} APs adopted, {len(retire)} retired")
    return store.publish(plan["members"], note, meta, retire=retire)


def merge_any(store: SiteStore, survey_id: int, policy: MergePolicy | None = None,
              phone: PhoneMergePolicy | None = None) -> int:
    """Merge a survey by its kind: a phone survey by :func:`merge_phone_survey`, any other by ``merge_survey``."""
    if store.survey(int(survey_id)).get("kind") == "phone":
        return merge_phone_survey(store, survey_id, policy, phone)
    return merge_survey(store, survey_id, policy)


def phone_refreshes(store: SiteStore, version: int | None = None) -> list[dict]:
    """The phone refreshes behind ``version`` (default: current), oldest first: each one's
    ``meta["phone_refresh"]`` with the version that made it."""
    by_id = {v["id"]: v for v in store.versions()}
    v = by_id.get(version if version is not None else store.current_version())
    chain = []
    while v is not None:
        if v["meta"].get("kind") == "phone_refresh":
            chain.append(dict(v["meta"]["phone_refresh"], version=v["id"]))
        v = by_id.get(v["parent_id"])
    return chain[::-1]
