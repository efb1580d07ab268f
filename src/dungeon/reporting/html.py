"""Write a site report folder: ``index.html`` (static, no CDN, opens from disk), ``report.json``, PNGs.

Every figure of the page is a PNG beside it; every number of the page is in ``report.json``
(Table 1 cells carry ``data-row`` / ``data-key`` so a test can hold them against it).
"""

from __future__ import annotations

import html
import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from dungeon.evaluation.metrics import STAT_NAMES
from dungeon.reporting.model import SiteReport

STAT_TITLES = {"mean": "Mean", "std": "Std", "median": "Median", "max": "Max", "min": "Min", "p25": "25th",
               "p75": "75th"}


@dataclass
class ReportFiles:
    """What :func:`dungeon.reporting.write_site_report` wrote."""

    folder: Path
    html: Path
    json: Path
    figures: dict[str, Path] = field(default_factory=dict)
    report: SiteReport | None = None


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def fmt(v: Any, nd: int = 2) -> str:
    """A cell: '-' for None / NaN, floats to ``nd`` decimals."""
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.{nd}f}"
    return str(v)


def _e(v: Any) -> str:
    return html.escape(str(v))


def _table(head: Sequence[str], rows: Iterable[Sequence[Any]], cls: str = "") -> str:
    out = [f'<div class="scroll"><table class="{cls}"><thead><tr>' + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr></thead><tbody>"]
    for r in rows:
        out.append("<tr>" + "".join(c if str(c).startswith("<td") else f"<td>{_e(c)}</td>" for c in r) + "</tr>")
    return "".join(out) + "</tbody></table></div>"


def _figure(name: str, files: dict[str, Path], caption: str) -> str:
    if name not in files:
        return ""
    return (f'<figure><img src="{_e(files[name].name)}" alt="{_e(caption)}" data-figure="{_e(name)}">'
            f"<figcaption>{_e(caption)}</figcaption></figure>")


def _utc(t: float | None) -> str:
    return "-" if t is None else time.strftime("%Y-%m-%d %H:%M", time.gmtime(float(t)))


def render_html(rep: SiteReport, files: dict[str, Path]) -> str:
    """The page: surveys, versions, Table 1, CDF, coverage, mapping, alignments, health, the plan."""
    parts = [f"<h1>Site {_e(rep.site)}</h1>",
             f'<p class="meta">report of {_e(rep.created_utc)} · served version {_e(fmt(rep.current_version))}'
             + (f" · floor plan turned {rep.plan['rotation_deg']:.1f}° to the walls, {rep.plan['px_per_m']:g} px/m"
                if rep.plan else " · no LiDAR floor plan") + "</p>"]
    parts.append("<h2 id='surveys'>Surveys</h2>" + _table(
        ["id", "name", "format", "start (UTC)", "day", "frame", "fingerprints", "status"],
        [[s.id, s.name, s.format, _utc(s.start_utc), fmt(s.day), s.frame, s.fingerprints, s.status]
         for s in rep.surveys]))
    parts.append("<h2 id='versions'>Versions</h2>" + _table(
        ["id", "parent", "created (UTC)", "fingerprints", "note", "served"],
        [[v["id"], fmt(v["parent_id"]), _utc(v["created_at"]), v["fingerprints"], v["note"] or "",
          "*" if v["current"] else ""] for v in rep.versions]))
    parts.append("<h2 id='table1'>Table 1: 3-D error of later walks against the older database (m)</h2>")
    if rep.table1:
        keys = [f"{s}_3d" for s in STAT_NAMES]
        rows = []
        for i, r in enumerate(rep.table1):
            cells = [r.group, r.localizer, f"v{r.database_version}", f'<td data-row="{i}" data-key="n">{r.stats["n"]}</td>']
            cells += [f'<td data-row="{i}" data-key="{k}">{_e(fmt(r.stats.get(k)))}</td>' for k in keys]
            rows.append(cells)
        parts.append(_table(["walk", "localizer", "database", "n"] + [STAT_TITLES[s] for s in STAT_NAMES], rows,
                            "table1"))
        parts.append("<p class='note'>Reference positions: each walk's own LiDAR positions in the site frame "
                     "(through its alignment), as in the paper. " + _e("; ".join(
                         sorted({f'{r.localizer}: {r.config}' for r in rep.table1}))) + "</p>")
    parts.append(_figure("cdf", files, "CDF of the 3-D error, one colour per day"))
    if rep.coverage is not None:
        c = rep.coverage.to_dict()
        parts.append("<h2 id='coverage'>Coverage</h2>" + _table(
            ["fingerprints", "APs heard (median)", "APs heard (min..max)", "seen floor (m²)",
             f"holes > {c['hole_radius_m']:g} m from a fingerprint (m²)"],
            [[c["fingerprints"], fmt(c["aps_heard_median"], 1), f"{c['aps_heard_min']}..{c['aps_heard_max']}",
              fmt(c["seen_area_m2"], 0), fmt(c["hole_area_m2"], 0)]]))
        parts.append(_figure("coverage", files, "Fingerprints coloured by the APs they heard; red: coverage holes"))
    if rep.mapping:
        parts.append("<h2 id='mapping'>Mapping</h2>")
        for m in rep.mapping:
            d = m.to_dict()
            walls = [m.stats.get(f"wall_thickness_{w}_cm") for w in ("reported", "corrected")]
            parts.append(_table(["survey", "frames", "fragments", "loops kept", "loops refused", "breaks",
                                 "correction median (m)", "correction max (m)",
                                 "walls, app's poses (cm, median / p90)", "walls, corrected (cm)", "plan off axis (°)"],
                                [[m.survey, fmt(m.stats.get("frames")), fmt(m.stats.get("fragments")), d["loops_kept"],
                                  d["loops_refused"], d["breaks_found"], fmt(m.shift_m_median), fmt(m.shift_m_max),
                                  *["-" if w is None else f"{w[0]:.2f} / {w[1]:.2f}" for w in walls],
                                  fmt(m.stats.get("walls_off_axis_deg"), 2)]]))
            parts.append(_figure(f"mapping-{m.survey}", files,
                                 f"Survey {m.survey}: recorded vs drift-corrected trajectory, loops kept / refused"))
    if rep.alignments:
        parts.append("<h2 id='alignment'>Alignments</h2>" + _table(
            ["survey", "fitness", "RMSE (m)", "yaw (°)", "decided by", "WiFi residual (m)"],
            [[a.survey, fmt(a.fitness), fmt(a.rmse_m), fmt(a.yaw_deg, 1), a.decided_by or "-", fmt(a.wifi_residual_m)]
             for a in rep.alignments]))
        for a in rep.alignments:
            parts.append(_figure(f"alignment-{a.survey}", files,
                                 f"Survey {a.survey}'s cloud, fingerprints and stored trajectory over the site plan"))
    if rep.refused:
        parts.append("<h2 id='refused'>Refused alignments</h2>" + _table(
            ["survey", "when (UTC)", "by", "placement refused (yaw °, x, y m, fitness)", "cloud", "why"],
            [[r.survey, _utc(r.at_utc), r.by,
              "-" if r.yaw_deg is None else f"{r.yaw_deg:.1f}°, " + ", ".join(f"{v:.2f}" for v in (r.translation or [])[:2])
              + f", fitness {fmt(r.fitness)}", r.builder or "-", f'<td class="why">{_e(r.reason)}</td>']
             for r in rep.refused], "refused"))
    if rep.health is not None:
        s = rep.health.summary
        parts.append("<h2 id='health'>Health</h2><p>" + _e(
            f"{s.get('mode')} against version {s.get('version')}" + (f", survey {s['survey']}" if "survey" in s else "")
            + f": {s.get('scans')} scans, median {fmt(s.get('median_m'))} m, p75 {fmt(s.get('p75_m'))} m") + "</p>")
        parts.append(_figure("heatmap", files, "Expected error per area (plan metres); #n: re-survey first"))
        parts.append(_table(["rank", "area", "scans", "expected (m)", "p75 (m)", "age (days)"],
                            [[a.rank, a.label, a.scans, fmt(a.expected_m), fmt(a.p75_m), fmt(a.age_days, 1)]
                             for a in rep.health.ranked_areas()[:10]]))
    if rep.phone_refreshes:
        parts.append("<h2 id='phone'>Areas refreshed by phone walks</h2>" + _table(
            ["version", "survey", "area (site frame, m)", "floor", "fingerprints", "placement 68 % radius, median (m)"],
            [[r["version"], r["survey"], f"x {a['x0']:g}..{a['x0'] + a['size_m']:g}, y {a['y0']:g}..{a['y0'] + a['size_m']:g}",
              a["floor"], a["fingerprints"], fmt(a["sigma_median_m"])] for r in rep.phone_refreshes for a in r["areas"]])
            + "<p>" + _e("; ".join(f"version {r['version']}: {len(r['adopted_aps'])} APs adopted, "
                                   f"{len(r['retired_aps'])} retired" for r in rep.phone_refreshes)) + "</p>")
    parts.append("<h2 id='plan'>Floor plan (as the map page shows it)</h2>")
    parts.append(_figure("floorplan", files, "The site's floor plan: walls, seen floor, grid, scale bar, site axes"))
    if rep.notes:
        parts.append("<h2 id='notes'>Notes</h2><ul>" + "".join(f"<li>{_e(n)}</li>" for n in rep.notes) + "</ul>")
    return PAGE.format(title=_e(f"Site {rep.site}"), body="\n".join(p for p in parts if p))


def write_json(rep: SiteReport, path: Path) -> Path:
    """``report.json``: every number of the page."""
    from dungeon.jsonutil import to_jsonable

    atomic_write(path, json.dumps(to_jsonable(rep.to_dict()), indent=1).encode())
    return path


PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>
body {{ font: 14px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 1100px; padding: 0 1em; color: #222; }}
h1 {{ margin-bottom: 0.2em; }} h2 {{ margin-top: 1.8em; border-bottom: 1px solid #ddd; }}
.meta, .note, figcaption {{ color: #666; font-size: 0.92em; }}
.scroll {{ max-width: 100%; overflow-x: auto; }}  /* a wide table scrolls inside the page, never past it */
table {{ border-collapse: collapse; margin: 0.6em 0; }}
th, td {{ border: 1px solid #ddd; padding: 3px 8px; text-align: right; white-space: nowrap; }}
th {{ background: #f4f4f4; }} td:nth-child(2) {{ text-align: left; }}
td.why {{ text-align: left; white-space: normal; min-width: 24em; }}
figure {{ margin: 1em 0; }} img {{ max-width: 100%; border: 1px solid #eee; }}
</style></head>
<body>
{body}
</body></html>
"""
