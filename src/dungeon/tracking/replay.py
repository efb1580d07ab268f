"""Replay recorded walks scan by scan through the trackers and score them against the truth.

For an MS Indoor 2020 floor folder (:func:`replay_ms_floor`): traces sorted by start time, every
``test_every``-th a test walk, the others the fingerprint database (the MS walk split of
:mod:`dungeon.evaluation.protocols`). The database is the product's default localizer's, fitted
on the database walks; the motion calibration (:mod:`dungeon.tracking.calibrate`) and nothing
else is learnt from the database walks' IMU and waypoints; the walls come from the floor's
GeoJSON / image. Each test walk's scans (fresh readings only, as ``dungeon evaluate``) are
localized one by one and fed in time order with the IMU samples since the previous scan to

- ``per_scan``: the localizer's answers themselves,
- ``tracked``: :class:`~dungeon.tracking.fused.FusedTracker` (motion + walls + fixes, causal),
- ``tracked_wifi_only``: the Kalman tracker on the fixes alone,
- ``tracked_smoothed`` (with ``smoother_lag_s``): the particles' fixed-lag smoothed positions,
- ``smoothed``: the whole-walk (offline) two-filter smoother of :mod:`dungeon.tracking.smoother`,
  with ``smoothed_coverage``: the share of scans whose error is within its reported radius,

each scored with the Table 1 statistics (2-D and 3-D) against the waypoint-interpolated truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dungeon.config import Config, nested, setting
from dungeon.errors import InputError
from dungeon.evaluation.metrics import summarize
from dungeon.localize.base import Estimate
from dungeon.tracking.calibrate import CalibrationWalk, MotionCalibration, calibrate
from dungeon.tracking.fused import FusedConfig, FusedTracker, Walls
from dungeon.tracking.kalman import Tracker
from dungeon.tracking.motion import SENSORS, SensorBatch
from dungeon.tracking.smoother import SmootherConfig, smooth_walk, walk_steps
from dungeon.tracking.walls import WallMap, load_ms_floor

Progress = Callable[[str, int, int], None] | None


@dataclass(frozen=True)
class ReplayConfig(Config):
    """How a floor is replayed."""

    test_every: int = setting(5, help="every n-th walk (by start time) is a test walk", ge=2)
    fresh_within_s: float = setting(2.0, help="readings last seen longer ago than this (s) are dropped", gt=0)
    smoother_lag_s: float | None = setting(None, help="also report a fixed-lag smoothed track with this lag (s)",
                                           gt=0, optional=True)
    use_walls: bool = setting(True, help="stop the particles at the floor's walls")
    use_motion: bool = setting(True, help="feed the walks' IMU to the tracker")
    calibrate: bool = setting(True, help="learn step length and heading offset from the database walks")
    tracker: FusedConfig = nested(FusedConfig)
    smoother: SmootherConfig = nested(SmootherConfig)


@dataclass
class WalkInput:
    """One walk ready to replay: its scans (BSSID -> dBm), times, truth, and the motion before each scan."""

    name: str
    times: np.ndarray  # (n,) UTC s, increasing
    truth: np.ndarray  # (n, 3) true positions at the scans
    scans: list[dict[str, float]]
    motions: list[SensorBatch | None]  # motions[i]: samples after scan i-1 up to scan i

    @classmethod
    def with_motion(cls, name: str, times: np.ndarray, truth: np.ndarray, scans: list[dict[str, float]],
                    motion: SensorBatch | None) -> "WalkInput":
        """Cut one motion recording at the scan times (samples up to the first scan go with it)."""
        times = np.asarray(times, dtype=float)
        motions: list[SensorBatch | None] = [None] * len(times)
        if motion is not None and not motion.is_empty:
            prev = None
            for i, t in enumerate(times.tolist()):
                motions[i] = motion.until(prev, t)
                prev = t
        return cls(name, times, np.asarray(truth, dtype=float), scans, motions)


@dataclass
class WalkReplay:
    """One replayed walk: positions per scan of each estimator (NaN = no answer)."""

    name: str
    times: np.ndarray
    truth: np.ndarray
    per_scan: np.ndarray
    tracked: np.ndarray
    tracked_wifi_only: np.ndarray
    smoothed: np.ndarray | None = None
    sources: list[str] = field(default_factory=list)
    motion: list[str] = field(default_factory=list)
    offline: np.ndarray | None = None  # the whole-walk smoother's positions (n, 3)
    offline_radius: np.ndarray | None = None  # and its 68 % radii (n,)


@dataclass
class ReplayResult:
    """A floor's replay: the walks, what was learnt, and the scores."""

    floor: str
    walks: list[WalkReplay]
    database_walks: int
    calibration: MotionCalibration
    walls: str  # source of the walls ('' = none)
    config: ReplayConfig

    def _stack(self, attr: str) -> np.ndarray:
        return _stack(self.walks, attr)

    def summary(self) -> dict[str, Any]:
        """``{"walks", "scans", "per_scan", "tracked", "tracked_wifi_only"[, "tracked_smoothed"]}`` and context."""
        out: dict[str, Any] = {"floor": self.floor,
                               **score(self.walks, self.config.smoother_lag_s is not None).as_dict()}
        out["database_walks"] = self.database_walks
        out["calibration"] = self.calibration.as_dict()
        out["walls"] = self.walls
        return out


def _stack(walks: Sequence[WalkReplay], attr: str) -> np.ndarray:
    parts = [getattr(w, attr) for w in walks]
    return np.vstack(parts) if parts else np.zeros((0, 3))


@dataclass(frozen=True)
class ReplayScore:
    """Table 1 (``summarize``: 2-D and 3-D) of each estimator over replayed walks, and who answered."""

    walks: int
    scans: int
    per_scan: dict[str, Any]  # the localizer's fixes, scan by scan
    tracked: dict[str, Any]  # the fused track (IMU steps + fixes + walls)
    tracked_wifi_only: dict[str, Any]  # the Kalman track (fixes alone)
    tracked_by_particles: float  # share of the scans the particle filter answered
    motion_status: dict[str, int]  # how often each motion status was seen
    tracked_smoothed: dict[str, Any] | None = None  # the fixed-lag smoother (with smoother_lag_s)
    smoothed: dict[str, Any] | None = None  # the whole-walk smoother (when every walk has it)
    smoothed_coverage: float | None = None  # share of scans within the smoother's 68 % radius

    def as_dict(self) -> dict[str, Any]:
        """The JSON form: the keys above, the smoothers' only when they ran."""
        out: dict[str, Any] = {"walks": self.walks, "scans": self.scans, "per_scan": self.per_scan,
                               "tracked": self.tracked, "tracked_wifi_only": self.tracked_wifi_only}
        if self.tracked_smoothed is not None:
            out["tracked_smoothed"] = self.tracked_smoothed
        if self.smoothed is not None:
            out["smoothed"], out["smoothed_coverage"] = self.smoothed, self.smoothed_coverage
        out["tracked_by_particles"], out["motion_status"] = self.tracked_by_particles, self.motion_status
        return out


def score(walks: Sequence[WalkReplay], smoothed: bool = False) -> ReplayScore:
    """Table 1 (``summarize``) of each estimator over the walks' scans, and who answered."""
    truth = _stack(walks, "truth")
    fixed = {key: summarize(_stack(walks, key), truth) for key in ("per_scan", "tracked", "tracked_wifi_only")}
    lagged = summarize(_stack(walks, "smoothed"), truth) if smoothed else None
    offline, coverage = None, None
    if walks and all(w.offline is not None for w in walks):
        est = _stack(walks, "offline")
        offline = summarize(est, truth)
        radius = np.concatenate([w.offline_radius for w in walks])
        err = np.linalg.norm(est[:, :2] - truth[:, :2], axis=1)
        ok = np.isfinite(err) & np.isfinite(radius)
        coverage = float(np.mean(err[ok] <= radius[ok])) if ok.any() else float("nan")
    sources = [x for w in walks for x in w.sources]
    motions = [m for w in walks for m in w.motion]
    return ReplayScore(
        walks=len(walks), scans=int(len(truth)), **fixed,
        tracked_by_particles=float(np.mean([x == "particles" for x in sources])) if sources else 0.0,
        motion_status={m: motions.count(m) for m in sorted(set(motions))},
        tracked_smoothed=lagged, smoothed=offline, smoothed_coverage=coverage)


# ---------------------------------------------------------------------- one walk
def replay_walk(walk: WalkInput, estimates: Sequence[Estimate], config: FusedConfig, walls: Walls = None,
                smoother_lag_s: float | None = None, offline: SmootherConfig | None = None) -> WalkReplay:
    """Feed one walk's estimates and motion through the fused and the Kalman trackers (and, with
    ``offline``, the whole-walk smoother)."""
    times = walk.times
    fused = FusedTracker(config, walls)
    kalman = Tracker(config.kalman)
    n = len(times)
    lag_back = _lag_targets(times, smoother_lag_s) if smoother_lag_s else None
    if lag_back is not None:
        fused.keep_history(int(lag_back.max(initial=0)) + 2)
    per_scan, tracked, wifi = (np.full((n, 3), np.nan) for _ in range(3))
    smoothed = np.full((n, 3), np.nan) if lag_back is not None else None
    sources, motion = [], []
    for i, (t, est) in enumerate(zip(times, estimates)):
        if est.known:
            per_scan[i] = est.position
        p = fused.update(float(t), est, walk.motions[i])
        tracked[i] = p.position
        sources.append(p.source)
        motion.append(p.motion)
        wifi[i] = kalman.update(float(t), est).position
        if smoothed is not None:
            smoothed[i] = p.position
            for k in _due(lag_back, i):
                s = fused.smoothed(i - k)
                if s is not None:
                    smoothed[k, :2] = s
    out = WalkReplay(walk.name, times, walk.truth, per_scan, tracked, wifi, smoothed, sources, motion)
    if offline is not None:
        out.offline, out.offline_radius = offline_track(walk, estimates, config, walls, tracked, offline)
    return out


def offline_track(walk: WalkInput, estimates: Sequence[Estimate], config: FusedConfig, walls: Walls,
                  fallback: np.ndarray, smoother: SmootherConfig) -> tuple[np.ndarray, np.ndarray]:
    """The whole-walk smoother's positions (n, 3) and radii: ``fallback`` (and NaN radii) where the
    motion is unusable or a scan has no answer; z from ``fallback``."""
    from dungeon.tracking.fused import FusedTracker

    pos = np.array(fallback, dtype=float, copy=True)
    radius = np.full(len(pos), np.nan)
    steps = walk_steps(walk.motions, config)
    floors = [int(e.floor) for e in estimates if e.known]
    floor = max(set(floors), key=floors.count) if floors else -1
    if steps.usable and len(pos):
        track = smooth_walk(walk.times, estimates, steps, FusedTracker(config, walls).walls_for(floor), config,
                            smoother)
        ok = track.answered
        pos[ok, :2] = track.positions[ok]
        radius[ok] = track.radius_m[ok]
    return pos, radius


def _lag_targets(times: np.ndarray, lag_s: float) -> np.ndarray:
    """For each scan, how many scans later the lag has passed (the smoother answers then)."""
    j = np.searchsorted(times, times + lag_s, side="left")
    return np.minimum(j, len(times) - 1) - np.arange(len(times))


def _due(lag_back: np.ndarray, i: int) -> list[int]:
    ks = np.arange(i + 1)
    return ks[ks + lag_back[: i + 1] == i].tolist()


# ---------------------------------------------------------------------- MS floors
def test_walks(n_traces: int, every: int) -> np.ndarray:
    """Test mask over traces in start-time order: the MS walk split (``evaluation.protocols.walk_split``)."""
    from dungeon.evaluation.protocols import walk_split

    return walk_split(_Ids(np.arange(n_traces)), every)


@dataclass
class _Ids:
    survey_ids: np.ndarray


def ms_walk_input(folder: Path, trace: Any, fresh_within_s: float, use_motion: bool) -> WalkInput:
    """A trace's scans (fresh readings, inside the waypoints) and its IMU between them."""
    from dungeon.recordings.ms_trace import MsTraceSet

    table = MsTraceSet(folder, [trace]).to_fingerprints(fresh_within_s=fresh_within_s)
    imu = SensorBatch.from_ms_imu(trace.imu_of(tuple(SENSORS.values())), path=str(trace.path)) if use_motion else None
    return WalkInput.with_motion(trace.name, table.times, table.positions, table.scans(), imu)


def capture_walk_input(name: str, scans: Sequence[Any], truth_at: Callable[[np.ndarray], np.ndarray],
                       motion: SensorBatch | None, fresh_within_s: float = 2.0) -> WalkInput:
    """A WiFi capture's scans (:class:`dungeon.types.Scan`, fresh readings only) with a motion recording.

    ``truth_at(times)`` gives the true positions (n, 3) at the scan times (NaN where unknown).
    """
    kept, times = [], []
    for sc in scans:
        fresh = {r.bssid: float(r.rssi) for r in sc.readings
                 if r.last_seen is None or sc.time - r.last_seen <= fresh_within_s}
        if fresh:
            kept.append(fresh)
            times.append(float(sc.time))
    t = np.asarray(times, dtype=float)
    order = np.argsort(t, kind="stable")
    t = t[order]
    return WalkInput.with_motion(name, t, truth_at(t), [kept[i] for i in order], motion)


def calibration_walk(trace: Any) -> CalibrationWalk | None:
    """A database trace as a calibration walk (None without IMU or with fewer than 2 waypoints)."""
    t_ms, xy = trace.waypoints
    if len(t_ms) < 2:
        return None
    imu = SensorBatch.from_ms_imu(trace.imu_of(tuple(SENSORS.values())), path=str(trace.path))
    if imu.is_empty:
        return None
    return CalibrationWalk(imu, np.asarray(t_ms, dtype=float) / 1000.0, np.asarray(xy, dtype=float))


def default_localizer() -> Any:
    """The product's default localizer (unfitted): the one the service uses."""
    from dungeon.localize.tuned import default_localizer as tuned

    return tuned()


def replay_ms_floor(folder: str | Path, config: ReplayConfig | None = None, *, progress: Progress = None,
                    walk_filter: Callable[[int, Any], bool] | None = None, validation: bool = False,
                    fmt: str = "ms-trace") -> ReplayResult:
    """Replay the test walks of an MS floor folder (see the module docstring); ``fmt`` ``getsensordata``:
    a folder of GetSensorData logs, one walk each (waypoints from their POSI marks; walls only where the
    folder has an MS ``floor_info.json``).

    ``validation`` replays the database walks instead, split among themselves the same way (the
    test walks are not read at all): the figures to choose settings by. ``walk_filter(i, trace)``
    keeps only some test walks (tests keep a few).
    """
    from dataclasses import replace

    from dungeon.recordings.base import get_reader

    cfg = config or ReplayConfig()
    folder = Path(folder)
    reader = get_reader(fmt)
    if fmt not in ("ms-trace", "getsensordata"):
        raise InputError(f"--format {fmt}: expected ms-trace or getsensordata walks", path=folder, field="format")
    if not (folder.is_dir() and reader.sniff(folder)):
        raise InputError("expected an MS floor folder with path_data_files/ (e.g. site1/F1)" if fmt == "ms-trace"
                         else "expected a folder of GetSensorData .txt logs (one walk each)", path=folder)
    say = progress or (lambda *_: None)
    say("reading traces", 0, 1)
    walks = reader.read(folder)
    traces = walks.traces
    test = test_walks(len(traces), cfg.test_every)
    if validation:  # the database walks alone, split again: for choosing settings without the test walks
        traces = [tr for tr, is_test in zip(traces, test) if not is_test]
        test = test_walks(len(traces), cfg.test_every)
    train = [tr for tr, is_test in zip(traces, test) if not is_test]
    tests = [(i, tr) for i, (tr, is_test) in enumerate(zip(traces, test)) if is_test]
    if walk_filter is not None:
        tests = [(i, tr) for i, tr in tests if walk_filter(i, tr)]
    if not train or not tests:
        raise InputError(f"{len(traces)} traces give {len(train)} database and {len(tests)} test walks: "
                         "expected at least one of each", path=folder)
    say("fitting the localizer", 0, 1)
    loc = default_localizer().fit(replace(walks, traces=train).to_fingerprints(fresh_within_s=cfg.fresh_within_s))
    calib = MotionCalibration(0)
    if cfg.calibrate and cfg.use_motion:
        say("calibrating motion", 0, 1)
        calib = calibrate([w for w in map(calibration_walk, train) if w is not None], cfg.tracker)
    tracker_cfg = calib.apply(cfg.tracker)
    walls: WallMap | None = load_ms_floor(folder) if cfg.use_walls else None
    out = []
    for k, (_, tr) in enumerate(tests):
        say("replaying walks", k, len(tests))
        walk = ms_walk_input(folder, tr, cfg.fresh_within_s, cfg.use_motion)
        if not len(walk.times):
            continue
        estimates = [loc.predict_one(scan) for scan in walk.scans]  # one by one, as the service
        out.append(replay_walk(walk, estimates, tracker_cfg, walls, cfg.smoother_lag_s, cfg.smoother))
    say("replaying walks", len(tests), len(tests))
    return ReplayResult(folder.name, out, len(train), calib, walls.source if walls is not None else "", cfg)


def pooled(results: Sequence[ReplayResult]) -> dict[str, Any]:
    """Table 1 of several replays' scans pooled (as if one floor), with tracked / per-scan mean."""
    out = score([w for r in results for w in r.walks],
                all(r.config.smoother_lag_s is not None for r in results)).as_dict()
    base = out["per_scan"]["mean_2d"]
    out["tracked_over_per_scan"] = out["tracked"]["mean_2d"] / base if base and math.isfinite(base) else float("nan")
    return out


def replay_site_capture(store: Any, walk: WalkInput, config: FusedConfig | None = None) -> WalkReplay:
    """A capture walked on a stored site: the default localizer on its served fingerprints, the site's
    LiDAR floor-plan walls, the fused and Kalman trackers (the demo's later days)."""
    from dungeon.tracking.walls import site_walls

    loc = default_localizer().fit(store.load_table())
    estimates = [loc.predict_one(scan) for scan in walk.scans]
    return replay_walk(walk, estimates, config or FusedConfig(), site_walls(store))
