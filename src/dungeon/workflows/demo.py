"""`dungeon demo`: the whole pipeline on a fresh simulated scenario, one function per stage.

Stages: simulate -> map day 0 (LiDAR: drift-corrected trajectory, cloud, floor plan) -> ingest
day 0 with the corrected trajectory (it defines the site frame) -> the site's floor plan -> for
every later day: ingest it in its own frame, align it into the site frame (FGR/correlative search
+ ICP), localize its fingerprints against the day-0 site -> Table 1 per day + the report folder.

The reference positions of a later day's scans are, as in the paper, that day's own LiDAR survey
expressed in the site frame through the *estimated* alignment; the same scans are also scored
against their true positions (where the simulator generated their RSSI, ``truth/scans.npz``,
through the true day-0 transform). A LiDAR stage that fails is reported with its reason and
the demo falls back: no map -> day 0 keeps the raw ARKit poses; no alignment of day N -> day N
is scored against the true positions only. Only a failure of the core WiFi evaluation (simulate,
ingest day 0, localize) makes the demo fail.

:func:`run_demo` returns a :class:`DemoResult`; the CLI (``dungeon.cli.demo``) draws its progress
and tables.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dungeon.config import DEFAULT_TZ, Config, setting
from dungeon.errors import ConfigError, StageError
from dungeon.simulate.realism import EQUAD_LIKE
from dungeon.simulate.scenario import Scenario, simulate_scenario
from dungeon.workflows.demo_results import (
    DayAlignment, DayMapping, DayTracking, DemoResult, PhoneRefresh, Score, core_failures,
)
from dungeon.workflows.demo_truth import (
    ate_m, clock_error_s, phone_minus_true_s, phone_truth_in_site, true_own_to_site, true_scan_positions,
)
from dungeon.workflows.progress import SILENT, Counter, Reporter, StageBars, StageRun, run_stage

SITE = "demo"
TZ = DEFAULT_TZ
REF_ALIGNED = "day's LiDAR survey, estimated alignment"
REF_TRUTH = "simulator's true positions"


@dataclass(frozen=True)
class DemoConfig(Config):
    """The demo's scenario and what of the pipeline it runs (`dungeon demo`)."""

    seed: int = setting(7, help="Random seed of the scenario.")
    days: tuple[int, ...] = setting((0, 1, 2, 10), help="Days: 0 is the survey, later days are evaluated.")
    minutes: float = setting(8.0, help="Survey length (minutes).", gt=0)
    test_minutes: float = setting(2.0, help="Test walk length (minutes).", gt=0)
    later_walks: str = setting("surveyed", choices=("anywhere", "surveyed"),
                               help="Later days walk the corridors the survey walked, or any corridor.")
    fps: float = setting(3.0, help="Camera records per second.", gt=0)
    lidar: bool = setting(True, help="Map day 0 and align later days (off: WiFi only).")
    cloud: str = setting("quick", help="Later days' clouds for alignment: 'quick' (recorded poses) or 'map' (slower).",
                         choices=("quick", "map"))
    min_fitness: float = setting(0.3, help="Refuse an alignment below this ICP fitness (0-1).", gt=0, le=1)
    map_voxel_m: float = setting(0.1, help="TSDF / cloud voxel of the day-0 map (m).", gt=0)
    phone_refresh: bool = setting(True, help="A phone-only walk (no LiDAR) on phone_day refreshes the site before "
                                  "the last day; Table 1 of the last day is scored with and without it.")
    phone_day: int = setting(9, help="The day of the phone-only walk.", ge=1)
    shared_history: bool = setting(True, help="The building keeps one history of radio changes (day 9's radio is "
                                   "day 10's a day younger; off: each day's changes drawn on their own).")
    phone_minutes: float = setting(4.0, help="Length of the phone-only walk (minutes).", gt=0)
    phone_format: str = setting("getsensordata", choices=("getsensordata", "ms-trace"),
                                help="The phone-only walk's log format.")
    lidar_app: str = setting("multiscan", choices=("multiscan", "3dscannerapp", "strayscanner"),
                             help="The LiDAR app whose format the walks are recorded in (3D Scanner App and Stray "
                             "Scanner record no date: ingest places them with the start the surveyor noted).")

    def validate(self) -> None:
        super().validate()
        if not self.days or min(self.days) < 0:
            raise ConfigError(f"days={self.days!r}: expected non-negative whole days", field="days")
        if self.phone_refresh and self.phone_day in self.days:
            raise ConfigError(f"phone_day={self.phone_day}: a day of its own (not one of the LiDAR days {self.days})",
                              field="phone_day")


@dataclass
class DemoState:
    """What the stages pass along."""

    work: Path
    data_dir: Path
    seed: int
    days: list[int]
    scenario: Scenario | None = None
    survey_id: int | None = None
    survey_ids: dict[int, int] = field(default_factory=dict)  # day -> survey id in the site
    map_dir: Path | None = None
    mapped: DayMapping | None = None
    aligned: dict[int, DayAlignment] = field(default_factory=dict)
    reference: dict[int, str] = field(default_factory=dict)
    results: dict[int, dict[str, Score]] = field(default_factory=dict)
    stages: list[StageRun] = field(default_factory=list)
    tracking: dict[int, DayTracking] = field(default_factory=dict)
    queries: dict[int, tuple[list[dict], dict[str, np.ndarray], np.ndarray]] = field(default_factory=dict)
    phone: PhoneRefresh | None = None


def _as_scans(table) -> list[dict]:
    return [{b: float(v) for b, v in zip(table.bssids, row) if not math.isnan(v)} for row in table.rssi]


# --------------------------------------------------------------------------- stages
def stage_simulate(state: DemoState, minutes: float, test_minutes: float, fps: float,
                   progress: Counter | None = None, building: dict | None = None,
                   later_walks: str = "surveyed", phone_days: tuple[int, ...] = (),
                   phone_format: str = "getsensordata", phone_minutes: float | None = None,
                   lidar_app: str = "multiscan", shared_history: bool = True) -> Scenario:
    """Write the scenario (day-0 survey + test walks + phone-only walks), its LiDAR walks in ``lidar_app``'s format."""
    state.scenario = simulate_scenario(
        state.work / "scenario", seed=state.seed, days=state.days, minutes=minutes, test_minutes=test_minutes,
        building=building, walk={"fps": fps}, tz=TZ, progress=progress, later_walks=later_walks,
        radio={"shared_history": shared_history},
        phone_days=phone_days, phone_format=phone_format, phone_minutes=phone_minutes, lidar_app=lidar_app,
    )
    return state.scenario


def stage_map(state: DemoState, config: Any = None, progress: StageBars | None = None) -> DayMapping:
    """`dungeon map` of day 0: drift-corrected trajectory, cloud and floor plan; ATE against the truth."""
    from dungeon.mapping.pipeline import map_recording

    d0 = state.scenario.day(0)
    out = state.work / "maps" / "day00"
    res = map_recording(d0.recording, out, config, progress=progress)
    truth = [json.loads(line)["location"] for line in (d0.truth / "trajectory.jsonl").read_text().splitlines() if line]
    truth = np.asarray(truth, float)
    state.map_dir = out
    s = res.stats
    state.mapped = DayMapping(
        map_dir=str(out), ate_raw_m=ate_m(res.raw.positions, truth),
        ate_corrected_m=ate_m(res.trajectory.positions, truth), frames=s.frames,
        frames_used=s.frames_used, fragments=s.fragments, loop_candidates=s.loop_candidates,
        loops_accepted=s.loops_kept, cloud_points=s.cloud_points,
        seconds=round(res.timings.get("total_s", float("nan")), 1),
    )
    return state.mapped


def stage_ingest(state: DemoState, progress: Counter | None = None, day: int = 0,
                 trajectory: str | Path | None = None) -> int:
    """`dungeon ingest` of a day: the site's first survey defines its frame and is published,
    a later one is stored in its own frame until aligned. ``trajectory``: a map folder."""
    from dungeon.survey.clock import parse_start
    from dungeon.survey.ingest import prepare_survey
    from dungeon.workflows.surveys import store_prepared

    dd = state.scenario.day(day)
    # an app without a date: the start the surveyor noted (the simulator's lidar_start.txt)
    start = None if dd.lidar_start is None else parse_start(dd.lidar_start)
    plan = prepare_survey(dd.wifi_csv, dd.recording, tz=TZ, check_depth=False, progress=progress,
                          trajectory=trajectory, lidar_start=start)
    if day == 0 and trajectory is not None and state.mapped is not None:
        # what the corrected trajectory buys the fingerprint map: its positions against the truth
        raw = prepare_survey(dd.wifi_csv, dd.recording, tz=TZ, check_depth=False, lidar_start=start).survey
        errs = []
        for surv in (raw, plan.survey):
            t = surv.table
            approx = t.times - surv.clock.offset_s - phone_minus_true_s(state.scenario, 0)
            truth = true_scan_positions(state.scenario, 0, _as_scans(t), approx)
            errs.append(float(np.nanmedian(np.linalg.norm(t.positions - truth, axis=1))))
        state.mapped = replace(state.mapped, fingerprint_error_raw_m=errs[0], fingerprint_error_corrected_m=errs[1])
    res = store_prepared(plan, state.data_dir, SITE)
    sid = int(res.survey_ids[0])
    state.survey_ids[day] = sid
    if day == 0:
        state.survey_id = sid
    return sid


def stage_floorplan(state: DemoState) -> list[str]:
    """The site cloud (from the day-0 map, else back-projected) and its floor plan, stored in the site."""
    from dungeon.fingerprints.store import SiteStore
    from dungeon.mapping.siteclouds import refresh_floorplans

    with SiteStore.open(state.data_dir, SITE) as store:
        return refresh_floorplans(store)


def stage_align(state: DemoState, day: int, params: Any = None, builder: str = "quick",
                progress: Any = None, map_progress: StageBars | None = None) -> DayAlignment:
    """`dungeon align` of day ``day`` (not published: Table 1 scores it against day 0 alone); its error.

    ``progress``: called with a short text per alignment phase.
    """
    from dungeon.errors import AlignmentError
    from dungeon.mapping.align import transform_error
    from dungeon.workflows.surveys import align_and_merge

    sid = state.survey_ids.get(day)
    if sid is None:
        raise StageError(f"day {day} was not ingested")
    try:
        res = align_and_merge(state.data_dir, SITE, sid, params=params, builder=builder, use_wifi=True,
                              publish=False, extend_site=False, progress=progress, map_progress=map_progress,
                              who="dungeon demo")
    except AlignmentError as err:  # refused: still report how far off the refused placement was
        cand = getattr(err, "candidate", None)
        if cand is not None:
            rot, trans = transform_error(cand.transform, true_own_to_site(state.scenario, day))
            state.aligned[day] = DayAlignment(
                survey=sid, rotation_error_deg=rot, translation_error_m=trans, yaw_deg=cand.yaw_deg,
                fitness=cand.fitness, rmse_m=cand.rmse, decided_by="refused", wifi_residual_m=cand.wifi_residual_m,
                builder=builder, transform=np.asarray(cand.transform, float).tolist(), refused=err.message)
        raise
    est = np.asarray(res.transform, float)
    rot, trans = transform_error(est, true_own_to_site(state.scenario, day))
    state.aligned[day] = DayAlignment(
        survey=sid, rotation_error_deg=rot, translation_error_m=trans, yaw_deg=res.yaw_deg,
        fitness=res.fitness, rmse_m=res.rmse, decided_by=res.decided_by,
        wifi_residual_m=res.wifi_residual_m, builder=builder, transform=est.tolist(),
    )
    return state.aligned[day]


def _localize(table, scans: list[dict], refs: dict[str, np.ndarray], times: np.ndarray) -> dict[str, Score]:
    from dungeon.evaluation.metrics import summarize
    from dungeon.localize.knn import paper_localizer
    from dungeon.localize.tuned import default_localizer

    out = {}
    # "default": the product's self-tuned localizer (chosen on the day-0 database alone)
    for name, loc in (("paper 1-NN", paper_localizer()), ("default", default_localizer())):
        est = loc.fit(table).predict(scans)
        pos = np.array([e.position if e.known else (np.nan, np.nan, np.nan) for e in est], float)
        for ref_name, ref in refs.items():
            out[name if ref_name == "main" else f"{name} vs true pos."] = Score(
                stats=summarize(pos, ref), errors_3d=np.linalg.norm(pos - ref, axis=1), times=times)
    return out


def stage_localize(state: DemoState, day: int) -> dict[str, Score]:
    """Localize a day's scans against the published (day-0) site; Table 1 statistics per localizer.

    With the day ingested, its fingerprints are the queries; their reference positions are the
    day's own survey in the site frame when aligned, else the simulator's truth. Without it, the
    day's fresh CSV scans are scored against the truth.
    """
    from dungeon.fingerprints.store import SiteStore
    from dungeon.recordings.base import get_reader

    sc = state.scenario
    sid = state.survey_ids.get(day)
    with SiteStore.open(state.data_dir, SITE, readonly=True) as store:
        table = store.load_table()
        queries = store.load_table(survey_id=sid) if sid is not None else None
        survey = store.survey(sid) if sid is not None else None
    if queries is not None and len(queries):
        heard = ~np.all(np.isnan(queries.rssi), axis=1)
        q = queries.subset(np.flatnonzero(heard))
        scans = _as_scans(q)
        approx = q.times - float(survey["clock_offset_s"] or 0.0) - phone_minus_true_s(sc, day)
        truth = true_scan_positions(sc, day, scans, approx)
        if survey["frame"] == "site":
            refs = {"main": q.positions, "truth": truth}
            state.reference[day] = REF_ALIGNED
        else:
            refs = {"main": truth}
            state.reference[day] = REF_TRUTH
        if day in state.aligned and survey["frame"] == "site":  # a refused day stays in its own frame
            err = float(np.nanmedian(np.linalg.norm(q.positions - truth, axis=1)))
            offset = float(survey["clock_offset_s"] or 0.0)
            meta = survey.get("meta") or {}
            given = (meta.get("lidar_clock") or {}).get("method") == "given_start"
            state.aligned[day] = replace(
                state.aligned[day], fingerprint_error_m=err, clock_offset_s=offset,
                clock_method=str((meta.get("clock") or {}).get("method", "")),
                clock_error_s=clock_error_s(sc, day, offset, TZ,
                                            meta["lidar_clock"]["first_frame_utc"] if given else None))
        times = q.times
    else:
        cap = get_reader("wifi-csv").read(sc.day(day).wifi_csv, tz=TZ)
        scans = [s.as_dict() for s in cap.scans if s.readings]
        times = np.array([s.time for s in cap.scans if s.readings])
        refs = {"main": true_scan_positions(sc, day, scans, times - phone_minus_true_s(sc, day))}
        state.reference[day] = REF_TRUTH + " (CSV scans)"
    state.queries[day] = (scans, refs, times)
    state.results[day] = _localize(table, scans, refs, times)
    return state.results[day]


def stage_track(state: DemoState, day: int) -> DayTracking:
    """Track a later day's capture with its phone IMU on the site's walls: per-scan vs fused vs Kalman.

    The day's fresh CSV scans (phone clock) are localized one by one against the site and fed with
    the IMU rows since the previous scan (``IMU_*.txt`` beside the capture); errors against the
    simulator's true positions (site frame). The heading offset is unknown here (uniform prior).
    """
    from dungeon.fingerprints.store import SiteStore
    from dungeon.recordings.base import get_reader
    from dungeon.recordings.ms_trace import parse_trace
    from dungeon.simulate.imu import imu_path
    from dungeon.tracking.motion import SENSORS, SensorBatch
    from dungeon.tracking.replay import capture_walk_input, replay_site_capture, score
    from dungeon.workflows.demo_truth import truth_in_site

    sc = state.scenario
    csv = sc.day(day).wifi_csv
    path = imu_path(csv)
    if not path.is_file():
        raise StageError(f"no phone IMU beside the capture ({path.name})")
    motion = SensorBatch.from_ms_imu(parse_trace(path).imu_of(tuple(SENSORS.values())), path=str(path))
    cap = get_reader("wifi-csv").read(csv, tz=TZ)
    walk = capture_walk_input(f"day {day}", cap.scans, lambda t: truth_in_site(sc, day, t), motion)
    with SiteStore.open(state.data_dir, SITE, readonly=True) as store:
        state.tracking[day] = DayTracking.from_score(score([replay_site_capture(store, walk)]))
    return state.tracking[day]


def stage_phone_refresh(state: DemoState, phone_day: int) -> PhoneRefresh:
    """`dungeon ingest --walk` of the phone-only walk of ``phone_day`` (placed by the smoother against the
    published site), then the phone refresh merge (:mod:`dungeon.freshness.phone_refresh`); its placement
    error against the simulator's truth."""
    from dungeon.fingerprints.store import SiteStore
    from dungeon.freshness.phone_refresh import merge_phone_survey
    from dungeon.workflows.phonewalks import ingest_walks

    pd = state.scenario.phone_day(phone_day)
    res = ingest_walks([pd.log], state.data_dir, SITE)
    (w,) = res.walks
    with SiteStore.open(state.data_dir, SITE) as store:
        table = store.load_table(survey_id=w.survey_id)
        truth = phone_truth_in_site(state.scenario, phone_day, table.times)
        err = np.linalg.norm(table.positions[:, :2] - truth[:, :2], axis=1)
        version = merge_phone_survey(store, w.survey_id)
        meta = next(v for v in store.versions() if v["id"] == version)["meta"]
    state.phone = PhoneRefresh(day=phone_day, survey=w.survey_id, version=version, format=pd.format,
                               scans=w.scans, fingerprints=w.fingerprints, sigma_median_m=w.sigma_median_m,
                               placement_error_mean_m=float(np.nanmean(err)),
                               placement_error_median_m=float(np.nanmedian(err)),
                               added=int(meta["added"]), superseded=int(meta["superseded"]),
                               adopted_aps=len(meta["phone_refresh"]["adopted_aps"]),
                               retired_aps=len(meta["phone_refresh"]["retired_aps"]))
    return state.phone


def stage_localize_refreshed(state: DemoState, day: int) -> dict[str, Score]:
    """The day's queries again, against the site refreshed from the phone walk: ``default + phone refresh``."""
    from dungeon.evaluation.metrics import summarize
    from dungeon.fingerprints.store import SiteStore
    from dungeon.localize.tuned import default_localizer

    scans, refs, times = state.queries[day]
    with SiteStore.open(state.data_dir, SITE, readonly=True) as store:
        table = store.load_table()
    est = default_localizer().fit(table).predict(scans)
    pos = np.array([e.position if e.known else (np.nan, np.nan, np.nan) for e in est], float)
    for ref_name, ref in refs.items():
        name = "default + phone refresh" + ("" if ref_name == "main" else " vs true pos.")
        state.results[day][name] = Score(stats=summarize(pos, ref), errors_3d=np.linalg.norm(pos - ref, axis=1),
                                         times=times)
    return state.results[day]


def stage_report(state: DemoState, folder: Path) -> Path:
    """Write the report folder (dungeon.evaluation.report) with one row per (day, localizer)."""
    from dungeon.evaluation.report import write_report

    rows, errors = [], {}
    for day, res in sorted(state.results.items()):
        for name, s in res.items():
            cfg = f"day {day} {name}"
            rows.append(dict(s.stats) | {"config": cfg})
            errors[cfg] = s.errors_3d
    path = write_report(folder, rows, errors, title="Simulated DungeonAssistant scenario: error by day",
                        extra={"stages": [s.to_dict() for s in state.stages], "seed": state.seed,
                               "reference": state.reference,
                               "mapping": {} if state.mapped is None else {0: state.mapped.to_dict()},
                               "alignment": {d: a.to_dict() for d, a in state.aligned.items()}})
    if state.map_dir is not None and (state.map_dir / "floorplan.png").is_file():
        shutil.copyfile(state.map_dir / "floorplan.png", Path(path) / "floorplan.png")
    return path


def stage_site_report(state: DemoState, folder: Path) -> Path:
    """The site's HTML report (dungeon.reporting): its index.html."""
    from dungeon.fingerprints.store import SiteStore
    from dungeon.reporting import write_site_report

    with SiteStore.open(state.data_dir, SITE, readonly=True) as store:
        return write_site_report(store, folder).html


# --------------------------------------------------------------------------- driver
def default_map_config(voxel_m: float = 0.1, workers: int | None = None) -> Any:
    """Demo mapping settings: the pipeline's defaults with ``voxel_m`` voxels (0.1 m: a few times faster)."""
    from dungeon.mapping.pipeline import MapConfig

    return MapConfig().replace(**{"fragment.voxel_m": voxel_m, "fragment.cloud_voxel_m": voxel_m,
                                  "site_voxel_m": voxel_m, "workers": workers})


def default_align_params(min_fitness: float = 0.3) -> Any:
    """Demo alignment settings: the library's, but accepting ICP fitness >= 0.3.

    A 2-minute later walk covers a small part of the 8-minute survey's cloud, so a right alignment
    scores fitness 0.3-0.7. The WiFi-residual limit stays at 10 m for a tie broken by a residual
    margin that is not clear (with a 20 m limit an earlier version picked a corridor-shifted
    alignment, 12.6 m off). The demo's later walks keep to the surveyed corridors
    (``later_walks="surveyed"``): when they could leave them (seed 7, day 10) the true placement fit
    only 0.31 (29 % of its walls seen by the survey) against 0.42-0.47 for placements 91 deg off,
    the aged WiFi could not separate them and the day was refused; keeping to them, seed 7 aligns
    days 1 / 2 / 10 by geometry (0.13 deg / 0.05 m, 0.04 / 0.21, 0.06 / 0.33). A refused day is
    scored against the true positions and its row in the alignment table gives the refused
    placement's error.
    """
    from dungeon.mapping.align import AlignParams

    return AlignParams(min_fitness=min_fitness)


def run_demo(
    out: str | Path | None = None,
    config: DemoConfig | None = None,
    *,
    building: dict | None = None,
    reporter: Reporter | None = None,
    map_config: Any = None,
    align_params: Any = None,
) -> DemoResult:
    """Run every stage; returns the per-day Table 1, mapping, alignment and stage records.

    Default (:class:`DemoConfig`): an Equad-like 100 m x 80 m floor, an 8-minute survey and
    2-minute test walks with camera records at 3 fps; day 0 mapped with 0.1 m voxels, later days
    aligned with clouds back-projected from their recorded poses (``cloud="quick"``; ``"map"`` maps
    them too). ``lidar=False`` skips mapping and alignment (the WiFi-only path). ``map_config`` /
    ``align_params`` replace the demo's mapping and alignment settings.
    """
    cfg = config or DemoConfig()
    seed, minutes, test_minutes, fps, lidar, cloud = (cfg.seed, cfg.minutes, cfg.test_minutes, cfg.fps,
                                                      cfg.lidar, cfg.cloud)
    rep = reporter or SILENT
    if align_params is None and lidar:
        align_params = default_align_params(cfg.min_fitness)
    building = dict(EQUAD_LIKE) if building is None else building
    work = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="dungeon-demo-"))
    work.mkdir(parents=True, exist_ok=True)
    days = sorted({0, *[int(d) for d in cfg.days]})
    state = DemoState(work=work, data_dir=work / "data", seed=seed, days=days)
    state.data_dir.mkdir(exist_ok=True)
    t0 = time.perf_counter()

    def stage(name: str, fn) -> tuple[bool, Any]:
        return run_stage(state.stages, name, fn, rep)

    def lidar_off() -> None:
        raise StageError("--no-lidar")

    phone_days = (cfg.phone_day,) if cfg.phone_refresh and len(days) > 1 and cfg.phone_day < days[-1] else ()
    ok, _ = stage("simulate", lambda: stage_simulate(state, minutes, test_minutes, fps,
                                                     rep.counter("simulate", cumulative=False), building,
                                                     cfg.later_walks, phone_days, cfg.phone_format,
                                                     cfg.phone_minutes, cfg.lidar_app, cfg.shared_history))
    if not ok:
        return _result(state, t0, None)
    mcfg = map_config if map_config is not None else (default_map_config(cfg.map_voxel_m) if lidar else None)
    mapped, _ = stage("map day 0 (LiDAR)",
                      (lambda: stage_map(state, mcfg, rep.stage_bars("map day 0"))) if lidar else lidar_off)
    traj = state.map_dir if mapped else None
    ok, _ = stage("ingest day 0", lambda: stage_ingest(state, rep.counter("ingest day 0", cumulative=True), 0, traj))
    if not ok and traj is not None:  # the corrected trajectory was refused: fall back to the raw poses
        rep.note("ingest day 0 again with the raw ARKit poses")
        state.stages[-1] = replace(state.stages[-1], stage="ingest day 0 (corrected trajectory)")
        ok, _ = stage("ingest day 0", lambda: stage_ingest(state, rep.counter("ingest day 0 (raw)", cumulative=True), 0))
    if ok:
        if lidar:
            fp = rep.step("site floor plan")
            stage("floor plan", lambda: stage_floorplan(state))
            fp.done()
        for d in days[1:]:
            stage(f"ingest day {d}", lambda d=d: stage_ingest(state, rep.counter(f"ingest day {d}", cumulative=True), d))
            if lidar:
                at = rep.step(f"align day {d}")
                stage(f"align day {d} (LiDAR)",
                      lambda d=d, at=at: stage_align(state, d, align_params, cloud,
                                                     lambda msg: at.update(f"align day {d}: {msg}"),
                                                     rep.stage_bars(f"map day {d}")))
                at.done()
            t = rep.step(f"localize day {d}")
            stage(f"localize day {d}", lambda d=d: stage_localize(state, d))
            t.done()
            tr = rep.step(f"track day {d}")
            stage(f"track day {d}", lambda d=d: stage_track(state, d))
            tr.done()
        last = days[-1]
        if phone_days and last in state.queries:
            pr = rep.step(f"phone refresh (day {phone_days[0]})")
            done, _ = stage(f"phone refresh day {phone_days[0]}", lambda: stage_phone_refresh(state, phone_days[0]))
            if done:
                stage(f"localize day {last} (phone refresh)", lambda: stage_localize_refreshed(state, last))
            pr.done()
    report = html = None
    if state.results:
        _, report = stage("report", lambda: stage_report(state, work / "report"))
        sr = rep.step("site report")
        _, html = stage("site report", lambda: stage_site_report(state, work / "site-report"))
        sr.done()
    return _result(state, t0, report, html)


def _result(state: DemoState, t0: float, report: Path | None, html: Path | None = None) -> DemoResult:
    missing = [d for d in state.days[1:] if d not in state.results]
    simulated = any(s.stage == "simulate" and s.status == "ok" for s in state.stages)
    return DemoResult(
        work=state.work, data_dir=state.data_dir, site=SITE, report=report,
        seconds=round(time.perf_counter() - t0, 1), stages=list(state.stages),
        table1=dict(sorted(state.results.items())), reference=dict(state.reference), mapping=state.mapped,
        alignment=dict(state.aligned), ok=not core_failures(state.stages) and not missing and simulated,
        html_report=html, tracking=dict(sorted(state.tracking.items())), phone_refresh=state.phone,
    )
