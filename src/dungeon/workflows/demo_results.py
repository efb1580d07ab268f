"""The typed results of `dungeon demo` (:func:`dungeon.workflows.demo.run_demo`); the CLI renders them."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dungeon.simulate.realism import PAPER_MEDIAN
from dungeon.workflows.progress import StageRun

if TYPE_CHECKING:  # the tracker (SciPy) is not loaded for `dungeon demo --help`
    from dungeon.tracking.replay import ReplayScore

#: stages whose failure fails the demo (the WiFi evaluation); the LiDAR ones only fall back
CORE = ("simulate", "ingest day 0")


@dataclass
class DayMapping:
    """`dungeon map` of day 0 against the simulator's true trajectory."""

    map_dir: str
    ate_raw_m: float
    ate_corrected_m: float
    frames: int
    frames_used: int
    fragments: int
    loop_candidates: int
    loops_accepted: int
    cloud_points: int
    seconds: float
    #: median distance of the day-0 fingerprints from where their RSSI was generated (m)
    fingerprint_error_raw_m: float | None = None
    fingerprint_error_corrected_m: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON record (fingerprint errors only when measured)."""
        return {k: v for k, v in asdict(self).items() if v is not None or not k.startswith("fingerprint_")}


@dataclass
class DayAlignment:
    """`dungeon align` of one later day, against the true transform."""

    survey: int
    rotation_error_deg: float
    translation_error_m: float
    yaw_deg: float
    fitness: float
    rmse_m: float
    decided_by: str
    wifi_residual_m: float | None
    builder: str
    transform: list
    #: median distance of the aligned fingerprints from where their RSSI was generated (m)
    fingerprint_error_m: float | None = None
    #: why the alignment was refused (``decided_by`` 'refused'; the errors are the refused placement's)
    refused: str | None = None
    #: the phone-to-iPad clock offset the ingest used (s), how it got it ('estimated' / 'assumed' / 'given')
    clock_offset_s: float | None = None
    clock_method: str | None = None
    #: that offset minus the true one (s; the simulator's clocks and the reader's boot-time bias)
    clock_error_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON record (fingerprint error and clock only when measured, the refusal only when refused)."""
        optional = ("fingerprint_error_m", "refused", "clock_offset_s", "clock_method", "clock_error_s")
        return {k: v for k, v in asdict(self).items() if v is not None or k not in optional}


@dataclass
class Score:
    """One localizer on one day: Table 1 statistics and the per-query errors behind them."""

    stats: dict[str, Any]  # dungeon.evaluation.metrics.summarize
    errors_3d: np.ndarray
    times: np.ndarray


@dataclass
class DayTracking:
    """One later day's walk tracked (`dungeon.tracking.replay.score`): Table 1 per estimator, 2-D and 3-D."""

    walks: int
    scans: int
    per_scan: dict[str, Any]  # dungeon.evaluation.metrics.summarize of the localizer's fixes
    tracked: dict[str, Any]  # ... of the fused track (IMU steps + fixes + walls)
    tracked_wifi_only: dict[str, Any]  # ... of the Kalman track (fixes alone)
    tracked_by_particles: float  # share of the scans answered by the particle filter
    motion_status: dict[str, int]  # how often each motion status was seen

    @classmethod
    def from_score(cls, score: "ReplayScore") -> "DayTracking":
        """From what :func:`dungeon.tracking.replay.score` returns."""
        return cls(walks=score.walks, scans=score.scans, per_scan=score.per_scan, tracked=score.tracked,
                   tracked_wifi_only=score.tracked_wifi_only, tracked_by_particles=score.tracked_by_particles,
                   motion_status=dict(score.motion_status))

    def fused_over_per_scan(self) -> float:
        """Mean 2-D error of the fused track over the per-scan fixes' (nan without per-scan error)."""
        per = self.per_scan["mean_2d"]
        return self.tracked["mean_2d"] / per if per else float("nan")

    def to_dict(self) -> dict[str, Any]:
        """The JSON record (the keys of ``score``)."""
        return asdict(self)


@dataclass
class PhoneRefresh:
    """The phone-only walk that refreshed the site before the last day: its placement and the merge."""

    day: int
    survey: int
    version: int
    format: str
    scans: int
    fingerprints: int
    sigma_median_m: float  # the smoother's 68 % radius, median over the stored scans
    placement_error_mean_m: float  # 2-D, against the simulator's truth
    placement_error_median_m: float
    added: int
    superseded: int
    adopted_aps: int
    retired_aps: int

    def to_dict(self) -> dict[str, Any]:
        """The JSON record."""
        return asdict(self)


@dataclass
class DemoResult:
    """What :func:`run_demo` did: the stages, day 0's map, later days' alignment and Table 1."""

    work: Path
    data_dir: Path
    site: str
    report: Path | None
    seconds: float
    stages: list[StageRun]
    table1: dict[int, dict[str, Score]]  # day -> localizer -> score
    reference: dict[int, str]  # day -> what Table 1's reference positions are
    mapping: DayMapping | None
    alignment: dict[int, DayAlignment]
    ok: bool
    paper_median_m: dict[int, float] = field(default_factory=lambda: dict(PAPER_MEDIAN))
    html_report: Path | None = None  # the site report's index.html (dungeon.reporting)
    tracking: dict[int, DayTracking] = field(default_factory=dict)  # day -> the day's walk tracked
    phone_refresh: PhoneRefresh | None = None  # the phone-only walk merged before the last day

    def core_failures(self) -> list[StageRun]:
        """The failed stages that the WiFi evaluation needs (simulate, ingest day 0, localize)."""
        return core_failures(self.stages)

    def to_dict(self) -> dict[str, Any]:
        """The JSON summary of ``dungeon demo --json``."""
        return {
            "work": str(self.work), "data_dir": str(self.data_dir), "site": self.site,
            "report": None if self.report is None else str(self.report), "seconds": self.seconds,
            "stages": [s.to_dict() for s in self.stages],
            "table1": {d: {name: s.stats for name, s in cfgs.items()} for d, cfgs in self.table1.items()},
            "reference": dict(self.reference),
            "mapping": {} if self.mapping is None else {0: self.mapping.to_dict()},
            "alignment": {d: a.to_dict() for d, a in self.alignment.items()},
            "paper_median_m": {str(d): v for d, v in self.paper_median_m.items()}, "ok": self.ok,
            "html_report": None if self.html_report is None else str(self.html_report),
            "tracking": {d: t.to_dict() for d, t in self.tracking.items()},
            "phone_refresh": None if self.phone_refresh is None else self.phone_refresh.to_dict(),
        }


def core_failures(stages: list[StageRun]) -> list[StageRun]:
    """The failed stages that the WiFi evaluation needs (simulate, ingest day 0, localize)."""
    return [s for s in stages if s.status == "failed" and (s.stage in CORE or s.stage.startswith("localize"))]
