"""Gather a site's report from its store: surveys, versions, Table 1, mapping, alignments, coverage, health.

Mapping diagnostics come from each survey's map folder (``meta["map_dir"]``: ``poses.npz`` for
the reported and corrected trajectories, ``map_run.json`` for the loops with their verdicts and
the detected breaks); alignment overlays from the survey's cloud asset through its transform.
What cannot be shown (no map folder, no cloud, a single survey) is said in ``notes``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from dungeon.errors import DungeonError, NotFoundError
from dungeon.freshness.phone_refresh import phone_refreshes
from dungeon.reporting.model import (AlignmentOverlay, BreakMark, Coverage, LoopMark, MappingDiagnostics,
                                     RefusedAlignment, SiteReport, SurveyRow)
from dungeon.reporting.table1 import day_of, site_start, site_table1
from dungeon.types import arkit_to_site

MAX_TRACK = 3000  # trajectory points kept per curve
MAX_CLOUD = 25000  # cloud points drawn per alignment


def build_site_report(store: Any, *, hole_radius_m: float = 3.0, table1: bool = True) -> SiteReport:
    """Everything the site report shows, computed from ``store`` (a :class:`SiteStore`)."""
    from dungeon.mapping.floorplan import load_from_site

    notes: list[str] = []
    try:
        plans = load_from_site(store)
    except NotFoundError:
        plans = []
        notes.append("the site has no LiDAR floor plan: figures are drawn over the fingerprint positions")
    surveys = store.surveys()
    t0 = site_start(surveys)
    rows = _surveys(surveys, t0)
    versions = [{k: v.get(k) for k in ("id", "parent_id", "created_at", "note", "fingerprints", "current")}
                for v in store.versions()]
    t1 = site_table1(store, notes) if table1 else []
    if table1 and not t1:
        notes.append("no later survey in the site frame: Table 1 needs a later walk aligned into the site")
    mapping = [m for s in surveys if (m := _mapping(s, notes)) is not None]
    level = plans[0].level_z if plans else None
    alignments = [a for s in surveys if (a := _alignment(store, s, level, notes)) is not None]
    refused = [r for s in surveys for r in _refusals(s)]
    return SiteReport(
        site=store.site, created_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        current_version=store.current_version(), plan=_plan_info(plans, _site_floors(store)), surveys=rows, versions=versions,
        table1=t1, mapping=mapping, alignments=alignments, coverage=_coverage(store, plans, hole_radius_m),
        health=_health(store, notes), notes=notes, phone_refreshes=phone_refreshes(store), refused=refused,
    )


def _refusals(survey: dict) -> list[RefusedAlignment]:
    """The refused alignments recorded in a survey (``meta["refused_alignments"]``, see sitealign)."""
    out = []
    for r in (survey.get("meta") or {}).get("refused_alignments", []):
        p = r.get("placement") or {}
        out.append(RefusedAlignment(survey=int(survey["id"]), at_utc=r.get("at_utc"), by=str(r.get("by", "unknown")),
                                    reason=str(r.get("reason", "")), builder=r.get("builder"),
                                    yaw_deg=p.get("yaw_deg"), translation=p.get("translation"),
                                    fitness=p.get("fitness")))
    return out


def _surveys(surveys: list[dict], t0: float | None) -> list[SurveyRow]:
    out = []
    for i, s in enumerate(surveys):
        al = (s.get("meta") or {}).get("alignment")
        if s["frame"] != "site":
            refused = (s.get("meta") or {}).get("refused_alignments") or []
            status = "own frame: not aligned" + (f" (alignment refused {len(refused)}x, see below)" if refused else "")
        elif s.get("kind") == "phone":
            pl = (s.get("meta") or {}).get("placement") or {}
            status = f"phone-only walk: estimated positions (68 % radius median {pl.get('sigma_median_m', '?')} m)"
        elif al:
            status = f"aligned (fitness {al.get('fitness', float('nan')):.2f}, {al.get('decided_by', '?')})"
        elif i == 0 or not s.get("transform"):
            status = "defines the site frame" if i == 0 else "site frame"
        else:
            status = "site frame"
        day = None if s.get("start_utc") is None else int(day_of(s["start_utc"], t0)[0])
        out.append(SurveyRow(id=int(s["id"]), name=str(s["name"]), format=str(s["format"]),
                             start_utc=s.get("start_utc"), day=day if day is not None and day >= 0 else None,
                             frame=s["frame"], fingerprints=int(s["fingerprints"]), status=status,
                             fitness=None if not al else al.get("fitness")))
    return out


def _plan_info(plans: list, site_floors: list[int]) -> dict[str, Any] | None:
    if not plans:
        return None
    from dungeon.labels import floor_label

    p = plans[0]
    names = [floor_label(f) for f in site_floors] if len(site_floors) == len(plans) else [
        floor_label(q.floor) for q in plans]
    return {"rotation_deg": round(p.rotation_deg, 3), "px_per_m": p.px_per_m, "width": p.shape[1],
            "height": p.shape[0], "floors": names, "level_z": p.level_z}


def _site_floors(store: Any) -> list[int]:
    if store.current_version() is None:
        return []
    return sorted(set(store.load_table().floors.tolist()))


def own_to_site(survey: dict) -> np.ndarray:
    """The survey's 4x4 own -> site transform (identity for the survey that defines the site)."""
    t = survey.get("transform")
    return np.eye(4) if not t else np.asarray(t, float)


def _site_xy(arkit_points: np.ndarray, survey: dict) -> np.ndarray:
    t = own_to_site(survey)
    p = arkit_to_site(np.asarray(arkit_points, float))
    return (p @ t[:3, :3].T + t[:3, 3])[:, :2]


def _thin(a: np.ndarray, n: int) -> np.ndarray:
    return a if len(a) <= n else a[np.linspace(0, len(a) - 1, n).round().astype(int)]


def _mapping(survey: dict, notes: list[str]) -> MappingDiagnostics | None:
    md = (survey.get("meta") or {}).get("map_dir")
    if not md:
        return None
    folder = Path(md)
    npz, run_json = folder / "poses.npz", folder / "map_run.json"
    if not npz.is_file() or not run_json.is_file():
        notes.append(f"survey {survey['id']}: its map folder {folder} is gone (no mapping diagnostics)")
        return None
    z = np.load(npz)
    run = json.loads(run_json.read_text())
    corrected = _site_xy(z["camera_to_world"][:, :3, 3], survey)
    raw = _site_xy(z["reported"][:, :3, 3], survey) if "reported" in z else corrected
    times = z["times_ns"].astype(np.int64)
    spans = z["fragment_spans_ns"] if "fragment_spans_ns" in z else np.zeros((0, 2), np.int64)

    def at_time(t_ns: float) -> tuple[float, float]:
        i = int(np.clip(np.searchsorted(times, t_ns), 0, len(times) - 1))
        return float(corrected[i, 0]), float(corrected[i, 1])

    def fragment_xy(k: int) -> tuple[float, float] | None:
        return at_time(float(spans[k].mean())) if 0 <= k < len(spans) else None

    loops = []
    for lp in run.get("loops", []):
        a, b = fragment_xy(int(lp.get("source", -1))), fragment_xy(int(lp.get("target", -1)))
        if a is None or b is None or lp.get("kind", "loop") != "loop":
            continue
        kept = bool(lp.get("kept", lp.get("accepted", False)))
        loops.append(LoopMark(int(lp["source"]), int(lp["target"]), kept,
                              str(lp.get("why") or lp.get("reason") or ("kept" if kept else "")), a, b))
    breaks = []
    for br in run.get("breaks", []):
        i = int(np.clip(br.get("start_frame", 0), 0, len(corrected) - 1))
        breaks.append(BreakMark(str(br.get("kind", "jump")), bool(br.get("kept", True)), str(br.get("verdict", "")),
                                float(br.get("size_m", 0.0)), (float(corrected[i, 0]), float(corrected[i, 1]))))
    shift = np.linalg.norm(corrected - raw, axis=1)
    stats = {k: v for k, v in (run.get("stats") or {}).items() if not isinstance(v, (dict, list))}
    quality = (run.get("stats") or {}).get("quality") or {}
    for which in ("reported", "corrected"):  # the walls' thickness with the app's and the corrected poses
        th = quality.get(which) or {}
        if th.get("median_m") is not None:
            stats[f"wall_thickness_{which}_cm"] = (100 * th["median_m"], 100 * th["p90_m"])
    stats["walls_off_axis_deg"] = ((run.get("stats") or {}).get("floorplan") or {}).get("walls_off_axis_deg")
    return MappingDiagnostics(survey=int(survey["id"]), map_dir=str(folder), stats=stats,
                              raw_xy=_thin(raw, MAX_TRACK), corrected_xy=_thin(corrected, MAX_TRACK), loops=loops,
                              breaks=breaks, shift_m_median=float(np.median(shift)) if len(shift) else None,
                              shift_m_max=float(shift.max()) if len(shift) else None)


def _alignment(store: Any, survey: dict, level_z: float | None, notes: list[str]) -> AlignmentOverlay | None:
    al = (survey.get("meta") or {}).get("alignment")
    if not al or survey["frame"] != "site":
        return None
    from dungeon.mapping.quickcloud import read_ply
    from dungeon.mapping.siteclouds import survey_cloud_name, trajectory_asset_name

    try:
        data, _, _ = store.get_asset(survey_cloud_name(int(survey["id"])))
    except NotFoundError:
        notes.append(f"survey {survey['id']}: no cloud asset, its alignment is listed but not drawn")
        data = None
    pts = np.zeros((0, 2))
    if data is not None:
        t = own_to_site(survey)
        p = read_ply(data) @ t[:3, :3].T + t[:3, 3]
        if level_z is not None:
            p = p[(p[:, 2] >= level_z + 0.3) & (p[:, 2] <= level_z + 1.8)]
        pts = p[np.random.default_rng(0).permutation(len(p))[:MAX_CLOUD], :2]
    fps = store.load_table(survey_id=int(survey["id"]))
    try:  # the trajectory `dungeon align` stored in the site frame
        doc = json.loads(store.get_asset(trajectory_asset_name(int(survey["id"])))[0])
        track = np.asarray(doc["positions"], float).reshape(-1, 3)[:, :2]
    except NotFoundError:
        notes.append(f"survey {survey['id']}: no stored trajectory, its alignment figure shows no track")
        track = np.zeros((0, 2))
    return AlignmentOverlay(survey=int(survey["id"]), fitness=al.get("fitness"), rmse_m=al.get("rmse"),
                            yaw_deg=al.get("yaw_deg"), decided_by=al.get("decided_by"),
                            wifi_residual_m=al.get("wifi_residual_m"), points_xy=pts,
                            fingerprints_xy=np.asarray(fps.positions, float)[:, :2],
                            trajectory_xy=_thin(track, MAX_TRACK))


def _coverage(store: Any, plans: list, radius_m: float) -> Coverage | None:
    from dungeon.mapping.floorplan import coverage_holes

    if store.current_version() is None:
        return None
    table = store.load_table()
    heard = table.readings.row_counts().astype(np.int64)
    hole = seen = None
    if plans and plans[0].seen is not None:
        p = plans[0]
        on = np.ones(len(table), bool) if len(plans) == 1 else table.floors == p.floor
        holes = coverage_holes(p, table.positions[on], radius_m)
        hole = float(holes.sum() / p.px_per_m ** 2)
        seen = float(p.seen.sum() / p.px_per_m ** 2)
    return Coverage(positions=np.asarray(table.positions, float), floors=np.asarray(table.floors),
                    aps_heard=heard, hole_radius_m=radius_m, hole_area_m2=hole, seen_area_m2=seen)


def _health(store: Any, notes: list[str]) -> Any:
    from dungeon.freshness.health import site_health

    try:
        rep, _ = site_health(store)
    except DungeonError as exc:
        notes.append(f"health: {exc.describe()}")
        return None
    return rep
