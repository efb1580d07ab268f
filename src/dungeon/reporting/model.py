"""What a site report holds: typed results, each with its JSON form (every number of the page)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np


def _xy(a: np.ndarray | None, nd: int = 3) -> list | None:
    return None if a is None else np.round(np.asarray(a, float), nd).tolist()


@dataclass
class SurveyRow:
    """One survey of the site as the report lists it."""

    id: int
    name: str
    format: str
    start_utc: float | None
    day: int | None  # days after the site's first survey (rounded)
    frame: str  # 'site' | 'own'
    fingerprints: int
    status: str  # e.g. 'defines the site frame', 'aligned (fitness 0.39)', 'not aligned'
    fitness: float | None = None


@dataclass
class Table1Row:
    """Table 1 of one localizer on one later survey (or one of its days) against the older database."""

    group: str  # e.g. 'day 1 (survey 2)'
    day: int | None
    survey: int
    localizer: str  # 'default' | 'paper 1-NN'
    config: str  # the localizer's own description
    database_version: int
    stats: dict[str, Any]  # dungeon.evaluation.metrics.summarize (n, mean_3d, ..., floor_hit_rate)
    errors_3d: np.ndarray  # per query (NaN = unknown): the CDF

    def to_dict(self) -> dict[str, Any]:
        """JSON form (errors rounded to millimetres, unknown as null)."""
        d = {k: v for k, v in asdict(self).items() if k != "errors_3d"}
        d["errors_3d"] = [None if not np.isfinite(e) else round(float(e), 3) for e in self.errors_3d]
        return d


@dataclass
class LoopMark:
    """One loop closure of a mapping run, placed on the plan (site metres)."""

    source: int
    target: int
    kept: bool
    why: str
    a: tuple[float, float]
    b: tuple[float, float]


@dataclass
class BreakMark:
    """One detected jump or tracking loss of a mapping run (site metres)."""

    kind: str
    kept: bool
    verdict: str
    size_m: float
    at: tuple[float, float]


@dataclass
class MappingDiagnostics:
    """What `dungeon map` did to one survey: raw vs corrected trajectory, loops, breaks."""

    survey: int
    map_dir: str
    stats: dict[str, Any]
    raw_xy: np.ndarray  # (N, 2) site metres, reported ARKit poses
    corrected_xy: np.ndarray  # (N, 2) site metres, drift-corrected
    loops: list[LoopMark] = field(default_factory=list)
    breaks: list[BreakMark] = field(default_factory=list)
    shift_m_median: float | None = None
    shift_m_max: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"survey": self.survey, "map_dir": self.map_dir, "stats": self.stats,
                "loops_kept": sum(lp.kept for lp in self.loops), "loops_refused": sum(not lp.kept for lp in self.loops),
                "breaks_found": len(self.breaks), "shift_m_median": self.shift_m_median,
                "shift_m_max": self.shift_m_max,
                "loops": [asdict(lp) for lp in self.loops], "breaks": [asdict(b) for b in self.breaks],
                "raw_xy": _xy(self.raw_xy), "corrected_xy": _xy(self.corrected_xy)}


@dataclass
class AlignmentOverlay:
    """A later survey's alignment: its cloud (a height band, site metres) and the figures of the fit."""

    survey: int
    fitness: float | None
    rmse_m: float | None
    yaw_deg: float | None
    decided_by: str | None
    wifi_residual_m: float | None
    points_xy: np.ndarray  # (M, 2) site metres, subsampled
    fingerprints_xy: np.ndarray  # (K, 2) the survey's fingerprints, site metres
    trajectory_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # its stored trajectory, site metres

    def to_dict(self) -> dict[str, Any]:
        """JSON form (the drawn points are not repeated)."""
        return {"survey": self.survey, "fitness": self.fitness, "rmse_m": self.rmse_m, "yaw_deg": self.yaw_deg,
                "decided_by": self.decided_by, "wifi_residual_m": self.wifi_residual_m,
                "points_drawn": int(len(self.points_xy)), "trajectory_points": int(len(self.trajectory_xy))}


@dataclass(frozen=True)
class RefusedAlignment:
    """An alignment refused and recorded in the survey: who asked, when, the placement refused, why."""

    survey: int
    at_utc: float | None
    by: str
    reason: str
    builder: str | None
    yaw_deg: float | None  # the refused placement (None: refused before one was chosen)
    translation: list[float] | None
    fitness: float | None


@dataclass
class Coverage:
    """Where the served database has fingerprints, how many APs each heard, where it has none."""

    positions: np.ndarray  # (N, 3) site frame
    floors: np.ndarray  # (N,)
    aps_heard: np.ndarray  # (N,) int
    hole_radius_m: float
    hole_area_m2: float | None  # seen floor farther than hole_radius_m from every fingerprint
    seen_area_m2: float | None

    def to_dict(self) -> dict[str, Any]:
        """JSON form."""
        a = self.aps_heard
        return {"fingerprints": int(len(a)), "aps_heard_median": float(np.median(a)) if len(a) else None,
                "aps_heard_min": int(a.min()) if len(a) else None, "aps_heard_max": int(a.max()) if len(a) else None,
                "hole_radius_m": self.hole_radius_m, "hole_area_m2": self.hole_area_m2,
                "seen_area_m2": self.seen_area_m2}


@dataclass
class SiteReport:
    """Everything one site report shows."""

    site: str
    created_utc: str
    current_version: int | None
    plan: dict[str, Any] | None  # rotation_deg, px_per_m, size, floor label
    surveys: list[SurveyRow]
    versions: list[dict[str, Any]]
    table1: list[Table1Row]
    mapping: list[MappingDiagnostics]
    alignments: list[AlignmentOverlay]
    coverage: Coverage | None
    health: Any  # dungeon.freshness.changes.ChangeReport, or None
    notes: list[str] = field(default_factory=list)  # what could not be shown, and why
    figures: dict[str, str] = field(default_factory=dict)  # figure name -> PNG file name
    phone_refreshes: list[dict[str, Any]] = field(default_factory=list)  # dungeon.freshness.phone_refresh
    refused: list[RefusedAlignment] = field(default_factory=list)  # alignments refused, oldest first

    def to_dict(self) -> dict[str, Any]:
        """The report.json object."""
        return {
            "site": self.site, "created_utc": self.created_utc, "current_version": self.current_version,
            "plan": self.plan, "surveys": [asdict(s) for s in self.surveys], "versions": self.versions,
            "table1": [r.to_dict() for r in self.table1], "mapping": [m.to_dict() for m in self.mapping],
            "alignments": [a.to_dict() for a in self.alignments],
            "refused_alignments": [asdict(r) for r in self.refused],
            "coverage": None if self.coverage is None else self.coverage.to_dict(),
            "health": None if self.health is None else self.health.to_dict(), "notes": list(self.notes), "figures": dict(self.figures),
            "phone_refreshes": list(self.phone_refreshes),
        }
