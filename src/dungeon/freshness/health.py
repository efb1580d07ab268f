"""Site health: change detection of a (partial) re-survey against the site, and its report folder.

Which database a survey is compared with:

- a survey not yet in the current version (in the site frame): the current version;
- a survey already merged (by :func:`dungeon.fingerprints.merge.merge_survey`): the version it was
  merged into (``base_version`` in the merge's meta), so the comparison sees the old fingerprints it
  superseded;
- no survey given: the newest survey that is in the site frame and has a base to compare with;
  if there is none (a site with a single survey), a leave-one-out self-check of the current
  version (expected error per area; it cannot see change).

Areas are cells of the site's **plan frame** (:mod:`dungeon.planframe`: the site frame turned like
its LiDAR floor plan, so cells follow the walls; the site frame itself when there is no plan),
named by :func:`dungeon.labels.area_label`; ``summary["rotation_deg"]`` says how far it is turned.

The report folder holds ``health.json`` (everything), ``aps.csv`` (changed APs with evidence),
``areas.csv`` (ranked areas), ``heatmap.png`` (expected error per area on the floor plan, axes in
plan metres: the site asset ``floorplan.png`` with ``meta["world_to_pixel"]``, or
``floorplan-<floor>.png`` per floor; else drawn over the fingerprint positions) and ``report.md``.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from dungeon.errors import ConflictError, EmptyDatabaseError, InputError, NotFoundError
from dungeon.fingerprints.merge import MergePolicy, merged_version_of, overlap_count
from dungeon.fingerprints.store import SiteStore
from dungeon.freshness.changes import ChangeParams, ChangeReport, detect_changes, self_check
from dungeon.labels import floor_label
from dungeon.planframe import as_affine, plan_extent, rotation_of, site_to_plan, to_plan
from dungeon.types import FingerprintTable


def comparison(store: SiteStore, survey_id: int | None = None) -> tuple[FingerprintTable, FingerprintTable | None, dict]:
    """(site table to compare with, survey table or None for a self-check, description)."""
    current = store.current_version()
    if current is None:
        raise EmptyDatabaseError(f"site {store.site!r} has no published version yet", field="site")
    members = store.members()
    if survey_id is None:
        for s in reversed(store.surveys()):
            if s["frame"] != "site" or not s["fingerprints"] or s.get("kind") == "phone":
                continue  # a phone walk's positions are estimated: not a reference to judge the site by
            ids = store.load_table(survey_id=s["id"]).ids
            merged = merged_version_of(store, s["id"])
            if not np.isin(ids, members).any() or (merged and merged["meta"].get("base_version") is not None):
                survey_id = s["id"]
                break
    if survey_id is None:
        site = store.load_table()
        return site, None, {"mode": "self-check", "version": current}
    s = store.survey(int(survey_id))
    if s["frame"] != "site":
        raise ConflictError(f"survey {survey_id} is in its own frame: align it into the site frame first",
                            field="frame")
    new = store.load_table(survey_id=int(survey_id))
    if len(new) == 0:
        raise InputError(f"survey {survey_id} has no fingerprints", field="survey")
    if not np.isin(new.ids, members).any():
        base = current
    else:
        merged = merged_version_of(store, int(survey_id))
        base = merged["meta"].get("base_version") if merged else None
        if base is None:
            raise ConflictError(
                f"survey {survey_id} founded the current database: there is no older version to compare "
                "it with (run health without --survey for a self-check)", field="survey")
    site = store.load_table(base)
    site = site.subset(~np.isin(site.ids, new.ids))
    return site, new, {"mode": "survey", "survey": int(survey_id), "version": base}


def site_rotation(store: SiteStore) -> float:
    """How far the site's floor plan is turned (degrees; 0 without a plan)."""
    try:
        _, _, meta = store.get_asset("floorplan.png")
    except NotFoundError:
        return 0.0
    return rotation_of(as_affine(meta["world_to_pixel"])) if "world_to_pixel" in meta else 0.0


def in_plan_frame(table: FingerprintTable, rotation_deg: float) -> FingerprintTable:
    """A copy of ``table`` with (x, y) in plan metres (z kept); the table itself when not turned."""
    if rotation_deg == 0.0 or len(table) == 0:
        return table
    out = table.subset(np.arange(len(table)))
    pos = np.array(table.positions, dtype=float)
    pos[:, :2] = site_to_plan(pos[:, :2], rotation_deg)
    out.positions = pos
    return out


def site_health(store: SiteStore, survey_id: int | None = None, params: ChangeParams | None = None) -> tuple[ChangeReport, dict]:
    """The change report of ``survey_id`` (or the newest re-survey, or a self-check) and what was compared.

    Positions in the report (areas, estimates) are plan metres (see the module docstring)."""
    site, new, how = comparison(store, survey_id)
    rot = site_rotation(store)
    site = in_plan_frame(site, rot)
    new = in_plan_frame(new, rot) if new is not None else None
    if len(site) == 0:
        raise EmptyDatabaseError("nothing to compare with: the base version has no other fingerprints")
    if new is not None:
        policy = MergePolicy()
        overlap = overlap_count(site, new, policy.overlap_radius_m, policy.same_floor)
        if overlap < min(policy.min_overlap, len(new)):
            raise ConflictError(
                f"survey {how['survey']} does not overlap the site: {overlap} of its {len(new)} fingerprints "
                f"lie within {policy.overlap_radius_m:g} m of version {how['version']}'s; is it aligned?",
                field="survey")
    report = detect_changes(site, new, params) if new is not None else self_check(site, params)
    report.summary.update(how)
    report.summary.update(frame="plan" if rot else "site", rotation_deg=round(rot, 4))
    from dungeon.freshness.phone_refresh import phone_refreshes

    report.summary["phone_refreshes"] = phone_refreshes(store, how.get("version"))
    return report, how


# ------------------------------------------------------------------------------------ report
def floor_plans(store: SiteStore, floors: list[int]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Floor -> (RGB image array, 2x3 world_to_pixel) for the floors that have a stored plan."""
    from PIL import Image

    out = {}
    for f in floors:
        for name in (f"floorplan-{f}.png", "floorplan.png"):
            try:
                data, _, meta = store.get_asset(name)
            except NotFoundError:
                continue
            if "world_to_pixel" not in meta:
                continue
            with Image.open(io.BytesIO(data)) as im:
                out[f] = (np.asarray(im.convert("RGB")), as_affine(meta["world_to_pixel"]))
            break
    return out


def plot_heatmap(report: ChangeReport, site: FingerprintTable, path: Path,
                 plans: dict[int, tuple[np.ndarray, np.ndarray]] | None = None, top: int = 5) -> Path:
    """Expected error per area, one panel per floor, on the floor plan when there is one (plan metres).

    ``site`` is in the site frame; the report's areas in plan metres (:func:`site_health`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    plans = plans or {}
    rot = float(report.summary.get("rotation_deg") or 0.0)
    floors = sorted({a.floor for a in report.areas}) or [0]
    xs = [v for a in report.areas for v in (a.x0, a.x1)] or [0.0, 1.0]
    ys = [v for a in report.areas for v in (a.y0, a.y1)] or [0.0, 1.0]
    aspect = float(np.clip((max(ys) - min(ys)) / max(max(xs) - min(xs), 1e-6), 0.35, 1.6))
    fig, axes = plt.subplots(1, len(floors), figsize=(7.5 * len(floors), 1.2 + 6.0 * aspect), squeeze=False)
    checked = [a.expected_m for a in report.areas if a.expected_m is not None]
    vmax = max(checked) if checked else 1.0
    cmap = plt.get_cmap("RdYlGn_r")
    for ax, f in zip(axes[0], floors):
        plan = plans.get(f)
        if plan:
            img, a = plan
            ax.imshow(img, extent=plan_extent(a, img.shape[1], img.shape[0]), origin="upper", zorder=0)
        on = site.floors == f if len(site) else np.zeros(0, bool)
        if on.any():
            xy = site.positions[on, :2]
            p = to_plan(plan[1], xy) if plan else site_to_plan(xy, rot)
            ax.scatter(p[:, 0], p[:, 1], s=2, c="0.45", label="site fingerprints", zorder=2)
        areas = [a for a in report.areas if a.floor == f]
        polys = [np.array([[a.x0, a.y0], [a.x1, a.y0], [a.x1, a.y1], [a.x0, a.y1]]) for a in areas]
        colours = [cmap(a.expected_m / vmax) if a.expected_m is not None else (0.8, 0.8, 0.8, 1.0) for a in areas]
        ax.add_collection(PolyCollection(polys, facecolors=colours, edgecolors="0.3", alpha=0.55,
                                         linewidths=0.5, zorder=3))
        for a, poly in zip(areas, polys):
            if a.rank <= top:
                ax.annotate(f"#{a.rank}", poly.mean(axis=0), ha="center", va="center", fontsize=9, weight="bold",
                            zorder=4)
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_xlabel("plan x (m)" if rot else "x (m)")
        ax.set_ylabel("plan y (m)" if rot else "y (m)")
        ax.set_title(f"{floor_label(f)}: expected error per area (grey: not re-surveyed)")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, vmax))
    fig.colorbar(sm, ax=axes[0].tolist(), label="expected 2-D error (m)", shrink=0.8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as fh:
        if not rows:
            fh.write("")
            return
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def write_report(report: ChangeReport, store: SiteStore, out: str | Path, site: FingerprintTable | None = None,
                 top: int = 10) -> dict[str, Path]:
    """Write the health report folder; returns the files written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    site = site if site is not None else store.load_table()
    d = report.to_dict()
    files = {"json": out / "health.json", "aps": out / "aps.csv", "areas": out / "areas.csv",
             "heatmap": out / "heatmap.png", "markdown": out / "report.md"}
    tmp = files["json"].with_suffix(".json.tmp")
    tmp.write_text(json.dumps(d, indent=2, default=str))
    tmp.replace(files["json"])
    _write_csv(files["aps"], [asdict(a) for a in report.changed_aps()])
    _write_csv(files["areas"], d["areas"])
    floors = sorted({a.floor for a in report.areas})
    plot_heatmap(report, site, files["heatmap"], floor_plans(store, floors))
    lines = [f"# Health of site {store.site!r}", "", f"Mode: {report.summary.get('mode')}; "
             f"compared with version {report.summary.get('version')}"
             + (f"; survey {report.summary['survey']}" if "survey" in report.summary else ""), "",
             f"Scans checked: {report.summary['scans']}, median error {report.summary['median_m']} m, "
             f"p75 {report.summary['p75_m']} m, floor hit rate {report.summary['floor_hit_rate']}.", "",
             "## Changed access points", ""]
    ch = report.changed_aps()
    if ch:
        lines += ["| BSSID | status | pairs | both | shift dB |", "|---|---|---|---|---|"]
        lines += [f"| {a.bssid} | {a.status} | {a.pairs} | {a.both} | {a.shift_db} |" for a in ch]
    else:
        lines.append("None detected.")
    lines += ["", "## Areas to re-survey first", "", "| rank | area | scans | expected error (m) | age (days) |",
              "|---|---|---|---|---|"]
    for a in report.ranked_areas()[:top]:
        lines.append(f"| {a.rank} | {a.label} | {a.scans} | {a.expected_m} | {a.age_days} |")
    lines += ["", "![expected error per area](heatmap.png)", ""]
    lines += phone_refresh_lines(report.summary.get("phone_refreshes") or [])
    files["markdown"].write_text("\n".join(lines))
    return files


def phone_refresh_lines(refreshes: list[dict]) -> list[str]:
    """Markdown of the areas phone-only walks refreshed (site-frame cells) and how sure their placement was."""
    if not refreshes:
        return []
    lines = ["## Areas refreshed by phone walks", "",
             "| version | survey | area (site frame, m) | floor | fingerprints | placement 68 % radius, median (m) |",
             "|---|---|---|---|---|---|"]
    for r in refreshes:
        for a in r["areas"]:
            lines.append(f"| {r['version']} | {r['survey']} | x {a['x0']:g}..{a['x0'] + a['size_m']:g}, "
                         f"y {a['y0']:g}..{a['y0'] + a['size_m']:g} | {floor_label(a['floor'])} | {a['fingerprints']} | "
                         f"{a['sigma_median_m']} |")
    lines += ["", "Adopted / retired APs: " + "; ".join(
        f"version {r['version']}: +{len(r['adopted_aps'])} / -{len(r['retired_aps'])}" for r in refreshes), ""]
    return lines
