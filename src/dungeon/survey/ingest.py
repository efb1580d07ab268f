"""Library side of `dungeon ingest` / `dungeon import` / `dungeon info`: read, validate, store.

Everything is read and validated before the site file is opened, and written in one transaction,
so a bad input leaves the data directory exactly as it was.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dungeon.errors import ConfigError, ConflictError, InputError
from dungeon.fingerprints.store import SiteStore, open_site_for_write, site_path
from dungeon.recordings.base import FORMATS, get_reader
from dungeon.recordings.lidar import LIDAR_FORMATS, read_lidar
from dungeon.survey.assemble import PairingStats, Survey, SurveyOptions, assemble
from dungeon.survey.baseline import ExactSecondJoin
from dungeon.survey.clock import ClockEstimate, place_in_time
from dungeon.types import FingerprintTable, Trajectory

#: formats that `dungeon import` turns into fingerprints directly
IMPORTABLE = ("dungeon-csv", "ms-trace", "uji", "uji-longterm")

Progress = Callable[[str, int, int], None]


@dataclass
class ImportResult:
    """What one import or ingest stored."""

    site: str
    survey_ids: list[int]
    fingerprints: int
    access_points: int
    version: int | None  # the version published (None: a later survey waiting in its own frame)
    frame: str  # 'site', or 'own' until `dungeon align`

    def as_dict(self) -> dict:
        """JSON-ready."""
        return {
            "site": self.site, "surveys": self.survey_ids, "fingerprints": self.fingerprints,
            "access_points": self.access_points, "version": self.version, "frame": self.frame,
        }


@dataclass
class TableImport(ImportResult):
    """A fingerprint table imported (`dungeon import`)."""

    format: str = ""
    dropped: dict[str, int] | None = None  # scans the reader skipped, by reason (readers that say so)
    fresh_within_s: float | None = None  # ms-trace: readings kept when last seen within this many seconds

    def as_dict(self) -> dict:
        """JSON-ready (the reader's notes under ``meta``)."""
        meta: dict[str, Any] = {} if self.dropped is None else {"dropped": self.dropped}
        if self.fresh_within_s is not None:
            meta["fresh_within_s"] = self.fresh_within_s
        return super().as_dict() | {"format": self.format, "meta": meta}


@dataclass
class SurveyIngest(ImportResult):
    """A WiFi capture + a LiDAR recording (any app) stored as one survey (`dungeon ingest`)."""

    clock: ClockEstimate | None = None  # the phone-to-camera offset
    pairing: PairingStats | None = None  # how scans got positions (Survey.stats)
    exact_second_join: ExactSecondJoin | None = None  # the original app's join, for comparison
    warnings: list[str] = field(default_factory=list)
    trajectory: dict[str, Any] | None = None  # the corrected trajectory used, and how far it moved the poses
    lidar_app: str = "multiscan"  # the LiDAR recording's format
    lidar_clock: dict[str, Any] = field(default_factory=dict)  # how the recording was placed in time

    def as_dict(self) -> dict:
        """JSON-ready."""
        return super().as_dict() | {
            "clock": None if self.clock is None else self.clock.as_dict(),
            "pairing": None if self.pairing is None else self.pairing.as_dict(),
            "exact_second_join": None if self.exact_second_join is None else self.exact_second_join.as_dict(),
            "warnings": self.warnings, "trajectory": self.trajectory,
            "lidar_app": self.lidar_app, "lidar_clock": _jsonable(self.lidar_clock)}


def publish_after(store: SiteStore, survey_ids: Sequence[int], new_ids: np.ndarray, note: str) -> int:
    """Publish a site-frame import: one survey merged into the site, else (or disjoint) current ∪ new."""
    from dungeon.fingerprints.merge import merge_survey

    if store.current_version() is None:
        return store.publish(new_ids, note)
    if len(survey_ids) == 1:
        try:
            return merge_survey(store, survey_ids[0])
        except ConflictError:  # no overlap with the site: keep everything
            pass
    return store.publish(np.union1d(store.members(), new_ids), note)


def import_table(
    path: str | Path, fmt: str, data_dir: str | Path | None, site: str, *,
    tz: str | None = None, allow_duplicate: bool = False, name: str | None = None,
    progress: Progress | None = None, **options: Any,
) -> TableImport:
    """Import a fingerprint-table format (dungeon-csv, ms-trace, uji, uji-longterm) into ``site``."""
    site_path(data_dir, site)  # validates the name before any work
    get_reader(fmt)  # unknown format -> UnknownFormatError
    if fmt not in IMPORTABLE:
        hint = " (use `dungeon ingest --wifi ... --lidar ...`)" if fmt == "wifi-csv" or fmt in LIDAR_FORMATS else ""
        raise ConfigError(
            f"format {fmt!r} holds no fingerprints{hint}: `dungeon import` takes {', '.join(IMPORTABLE)}",
            field="format",
        )
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or folder", path=p)
    reader = get_reader(fmt)
    read_opts: dict[str, Any] = {}
    if tz:
        read_opts["tz"] = tz
    if fmt == "ms-trace" and progress is not None:
        read_opts["progress"] = lambda i, n: progress("reading traces", i, n)
    obj = reader.read(p, **read_opts)
    table: FingerprintTable = obj.to_fingerprints(**options)
    if len(table) == 0:
        raise InputError("no fingerprints in the input (nothing to import)", path=p)
    # split into surveys: one per trace (ms-trace) / dataset (uji-longterm) / file
    groups: list[tuple[str, list[Path], np.ndarray, dict]] = []
    sid = table.survey_ids if table.survey_ids is not None else np.zeros(len(table), np.int64)
    if fmt == "ms-trace":
        traces = obj.traces
        for k in np.unique(sid):
            tr = traces[int(k)]
            groups.append((tr.name, [tr.path], np.flatnonzero(sid == k),
                           {"header": {kk: v for kk, v in tr.header.items() if kk in ("SiteID", "FloorName", "Brand", "Model", "AndroidName")}}))
    elif len(np.unique(sid)) > 1:
        for i, k in enumerate(np.unique(sid)):
            groups.append((f"{name or p.stem}:{int(k)}", [p] if i == 0 else [], np.flatnonzero(sid == k), {"group": int(k)}))
    else:
        groups.append((name or p.stem, [p], np.arange(len(table)), {}))
    freqs = getattr(obj, "freqs", None) if fmt == "ms-trace" else None
    tzname = getattr(obj, "tz", None) or tz
    with open_site_for_write(data_dir, site) as store:
        with store.transaction():
            first = store.current_version() is None and not store.surveys()
            survey_ids: list[int] = []
            new_ids: list[np.ndarray] = []
            for i, (gname, sources, rows, meta) in enumerate(groups):
                sub = table.subset(rows)
                if len(groups) > 1:  # only the APs this survey heard
                    heard = ~np.all(np.isnan(sub.rssi), axis=0)
                    sub = _columns(sub, heard)
                t = sub.times[np.isfinite(sub.times)]
                s = store.add_survey(
                    gname, fmt, sources, device=(sub.devices[0] if sub.devices else ""),
                    start_utc=float(t.min()) if t.size else None, end_utc=float(t.max()) if t.size else None,
                    timezone=tzname, frame="site", meta={"source": str(p.resolve()), **meta},
                    allow_duplicate=allow_duplicate,
                )
                new_ids.append(store.add_fingerprints(s, sub, freqs=freqs))
                survey_ids.append(s)
                if progress is not None:
                    progress("storing", i + 1, len(groups))
            ids = np.concatenate(new_ids)
            note = f"import {fmt} {p.name}"
            version = store.publish(ids, note) if first else publish_after(store, survey_ids, ids, note)
    return TableImport(site, survey_ids, len(table), len(table.bssids), version, "site", format=fmt,
                       dropped=table.meta.get("dropped"), fresh_within_s=table.meta.get("fresh_within_s"))


@dataclass
class IngestPlan:
    """A validated survey ready to store (what `dungeon ingest` prints before writing)."""

    survey: Survey
    wifi_path: Path
    lidar_path: Path
    recording_id: str
    device: str
    tz: str
    depth_frames: dict
    warnings: list[str] = field(default_factory=list)
    trajectory: dict | None = None  # the corrected trajectory used for positions (None: raw ARKit poses)
    lidar_app: str = "multiscan"  # the LiDAR recording's format
    lidar_clock: dict = field(default_factory=dict)  # how the recording was placed in time (clock_info)


#: a corrected trajectory may move a camera position by at most this much (beyond: another frame)
MAX_TRAJECTORY_SHIFT_M = 25.0


def load_trajectory(path: str | Path) -> tuple[Trajectory, Path, Path | None]:
    """A corrected trajectory from a `dungeon map` folder or a trajectory.jsonl; (trajectory, file, map dir)."""
    p = Path(path)
    if p.is_dir():
        npz, jl = p / "poses.npz", p / "trajectory.jsonl"
        if npz.is_file():
            try:
                with np.load(npz) as z:
                    times = np.asarray(z["times_ns"]).astype(np.int64)
                    m = np.asarray(z["camera_to_world"], dtype=float)
            except Exception as exc:  # noqa: BLE001 - any unreadable npz is a bad input
                raise InputError(f"unreadable map poses ({type(exc).__name__}: {exc}); expected times_ns and "
                                 "camera_to_world (N, 4, 4) as written by `dungeon map`", path=npz) from None
            if m.ndim != 3 or m.shape[1:] != (4, 4) or len(m) != len(times):
                raise InputError(f"camera_to_world must be (N, 4, 4) with N = len(times_ns), got {m.shape}",
                                 path=npz, field="camera_to_world")
            traj, file = Trajectory(times, m[:, :3, 3].copy(), m[:, :3, :3].copy(), "arkit"), npz
        elif jl.is_file():
            traj, file = get_reader("trajectory-jsonl").read(jl), jl
        else:
            raise InputError("not a map folder: expected poses.npz or trajectory.jsonl (run `dungeon map`)", path=p)
        map_dir = p if (p / "cloud.ply").is_file() else None
    elif p.is_file():
        traj, file, map_dir = get_reader("trajectory-jsonl").read(p), p, None
    else:
        raise InputError("no such trajectory file or map folder", path=p)
    if len(traj.times_ns) < 2:
        raise InputError("a trajectory needs at least two poses", path=file)
    if np.any(np.diff(traj.times_ns) < 0):
        raise InputError("time goes backwards: expected non-decreasing timestamps", path=file, field="timestamp")
    if not np.all(np.isfinite(traj.positions)):
        raise InputError("expected finite positions", path=file, field="location")
    return traj, file, map_dir


def apply_trajectory(rec: Any, traj: Trajectory, path: Path) -> tuple[Any, dict]:
    """The recording with its camera positions replaced by a corrected trajectory's (same ARKit frame).

    The correction (corrected minus reported position) is interpolated in time onto every camera
    record and held constant past the trajectory's ends; rotations are taken too when the
    trajectory has one per record at the same times. Refuses a trajectory that does not cover
    the recording in time or moves positions by more than :data:`MAX_TRAJECTORY_SHIFT_M`.
    """
    t_rec = np.asarray(rec.times_ns, dtype=np.int64)
    t_tr = np.asarray(traj.times_ns, dtype=np.int64)
    lo, hi = t_tr[0] - 500_000_000, t_tr[-1] + 500_000_000
    covered = float(np.mean((t_rec >= lo) & (t_rec <= hi)))
    if covered < 0.9:
        raise InputError(
            f"trajectory covers UTC {t_tr[0] / 1e9:.1f}..{t_tr[-1] / 1e9:.1f} s but the recording "
            f"{rec.id} runs {t_rec[0] / 1e9:.1f}..{t_rec[-1] / 1e9:.1f} s ({100 * covered:.0f}% overlap): "
            "expected the trajectory of this recording", path=path, field="timestamp")
    raw = np.asarray(rec.camera_to_world, dtype=float)
    ref = t_rec[0]
    tr_s, rec_s = (t_tr - ref) / 1e9, (t_rec - ref) / 1e9
    raw_at = np.stack([np.interp(tr_s, rec_s, raw[:, k, 3]) for k in range(3)], 1)
    delta = np.asarray(traj.positions, float) - raw_at
    shift = np.stack([np.interp(rec_s, tr_s, delta[:, k]) for k in range(3)], 1)
    norm = np.linalg.norm(shift, axis=1)
    if float(np.median(norm)) > MAX_TRAJECTORY_SHIFT_M:
        raise InputError(
            f"trajectory moves camera positions by {np.median(norm):.1f} m (median, limit "
            f"{MAX_TRAJECTORY_SHIFT_M:g} m): expected a corrected trajectory in this recording's own ARKit frame",
            path=path, field="location")
    m = raw.copy()
    m[:, :3, 3] += shift
    same_times = traj.rotations is not None and len(t_tr) == len(t_rec) and np.array_equal(t_tr, t_rec)
    if same_times:
        m[:, :3, :3] = np.asarray(traj.rotations, float)
    info = {"path": str(Path(path).resolve()), "poses": int(len(t_tr)), "rotations": bool(same_times),
            "shift_m_median": float(np.median(norm)), "shift_m_max": float(norm.max())}
    return dataclasses.replace(rec, camera_to_world=m), info


def read_wifi_side(path: str | Path, tz: str) -> Any:
    """The phone's WiFi of a LiDAR survey: a WiFiSignalCapturer CSV (local times in ``tz``) or a
    GetSensorData log (its own GMT offset), as a :class:`~dungeon.recordings.wifi_csv.WifiCapture`."""
    p = Path(path)
    if get_reader("getsensordata").sniff(p) and p.is_file():
        (walk,) = get_reader("getsensordata").read(p).traces
        return walk.as_capture()
    return get_reader("wifi-csv").read(p, tz=tz)


def prepare_survey(
    wifi: str | Path, lidar: str | Path, *, tz: str, options: SurveyOptions | None = None,
    check_depth: bool = True, progress: Progress | None = None, trajectory: str | Path | None = None,
    lidar_start: float | None = None, lidar_format: str | None = None,
) -> IngestPlan:
    """Read both recordings, check them, place the LiDAR one in time and pair scans with positions (nothing written).

    ``lidar``: a recording folder of any LiDAR app (``lidar_format`` detected by content when None).
    ``trajectory``: a `dungeon map` folder or a trajectory.jsonl of this recording; its drift-corrected
    positions replace the reported ARKit poses for the fingerprints. ``lidar_start``: UTC seconds of
    the recording's first frame (:func:`dungeon.survey.clock.parse_start`), required for an app that
    records no date; the phone-to-LiDAR offset estimate then refines it (``options.start_search_s``).
    """
    cap = read_wifi_side(wifi, tz)
    rec = read_lidar(Path(lidar), lidar_format)
    traj_info = None
    if trajectory is not None:  # on the recording's own clock (a map of a date-less recording is too)
        traj, file, map_dir = load_trajectory(trajectory)
        rec, traj_info = apply_trajectory(rec, traj, file)
        traj_info["map_dir"] = None if map_dir is None else str(map_dir.resolve())
    if lidar_start is None and rec.clock_info.get("method") == "unanchored" and rec.app == "multiscan":
        raise InputError("camera records have no timestamp_unix and the folder name is not a recording id: "
                         "cannot put the camera on UTC (pass --lidar-start)", path=rec.source_path,
                         field="timestamp_unix")
    rec = place_in_time(rec, lidar_start)
    frames: dict = {}
    if check_depth and rec.has_depth:
        cb = (lambda what, n: progress(f"checking {what} frames", n, len(rec))) if progress else None
        frames = rec.count_frames(cb)
    survey = assemble(cap, rec, options)
    if survey.stats.paired == 0:
        raise InputError(
            f"no scan got a position ({survey.stats.outside_trajectory} outside the camera time range, "
            f"{survey.stats.refused_gap} across gaps > {survey.stats.max_gap_s} s)",
            path=Path(wifi),
        )
    warnings = list(rec.warnings) + list(cap.warnings)
    if cap.rows["blank_lines"]:
        warnings.append(f"skipped {cap.rows['blank_lines']} blank lines in {Path(wifi).name}")
    if survey.stats.outside_trajectory or survey.stats.refused_gap:
        warnings.append(
            f"{survey.stats.outside_trajectory} scans outside the camera time range and "
            f"{survey.stats.refused_gap} across camera gaps > {survey.stats.max_gap_s} s got no position"
        )
    if lidar_start is not None and survey.clock.method != "estimated" and survey.clock.method != "given":
        warnings.append("the clock estimate could not refine --lidar-start (no revisited places to pair scans "
                        f"by): positions rely on the start as given (+-{survey.clock.uncertainty_s:g} s)")
    return IngestPlan(survey, Path(wifi), Path(lidar), rec.id, rec.device, tz, frames, warnings, traj_info,
                      lidar_app=rec.app, lidar_clock=dict(rec.clock_info))


def store_survey(plan: IngestPlan, data_dir: str | Path | None, site: str, *, allow_duplicate: bool = False,
                 name: str | None = None) -> SurveyIngest:
    """Write a prepared survey: the site's first defines the frame and is published; later ones wait for alignment.

    (The site's floor plan from a map folder is drawn by :func:`dungeon.workflows.surveys.store_prepared`.)
    """
    s = plan.survey
    positions = "raw ARKit poses, axes turned z up"
    extra: dict = {}
    if plan.trajectory is not None:
        positions = "drift-corrected trajectory, axes turned z up"
        extra["trajectory"] = plan.trajectory
        if plan.trajectory.get("map_dir"):
            extra["map_dir"] = plan.trajectory["map_dir"]
    with open_site_for_write(data_dir, site) as store:
        with store.transaction():
            first = not store.surveys()
            frame = "site" if first else "own"
            sid = store.add_survey(
                name or plan.recording_id, f"{plan.lidar_app}+wifi-csv", [plan.lidar_path, plan.wifi_path],
                device=plan.device, start_utc=s.start_utc, end_utc=s.end_utc, timezone=plan.tz,
                clock_offset_s=s.clock.offset_s, frame=frame,
                meta={
                    **({"multiscan": str(plan.lidar_path.resolve())} if plan.lidar_app == "multiscan" else {}),
                    "lidar": str(plan.lidar_path.resolve()), "lidar_app": plan.lidar_app,
                    "lidar_clock": _jsonable(plan.lidar_clock), "wifi": str(plan.wifi_path.resolve()),
                    "recording_id": plan.recording_id, "clock": s.clock.as_dict(), "pairing": s.stats.as_dict(),
                    "exact_second_join": s.baseline.as_dict(), "depth_frames": plan.depth_frames,
                    "times": "camera clock (UTC s)", "positions": positions, **extra,
                },
                allow_duplicate=allow_duplicate,
            )
            ids = store.add_fingerprints(sid, s.table, pair_errors=s.pair_errors_s, freqs=s.freqs)
            version = store.publish(ids, f"ingest {plan.recording_id}") if first else None
    return SurveyIngest(site, [sid], len(s.table), len(s.table.bssids), version, frame, clock=s.clock,
                        pairing=s.stats, exact_second_join=s.baseline, warnings=list(plan.warnings),
                        trajectory=plan.trajectory, lidar_app=plan.lidar_app, lidar_clock=plan.lidar_clock)


def _jsonable(d: dict) -> dict:
    """A clock_info dict for JSON (infinite uncertainties as None)."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


@dataclass(frozen=True)
class Extent:
    """The bounding box of a site's fingerprints (site frame, metres)."""

    min: list[float]
    max: list[float]
    size: list[float]


@dataclass(frozen=True)
class SurveySummary:
    """One survey of a site as `dungeon info` lists it."""

    id: int
    name: str
    format: str
    device: str | None
    start_utc: float | None
    end_utc: float | None
    timezone: str | None
    clock_offset_s: float | None
    frame: str
    fingerprints: int
    sources: int  # source files recorded
    in_version: int  # its fingerprints in the version summarised


@dataclass(frozen=True)
class SiteInfo:
    """Summary of a site at one version (`dungeon info`)."""

    site: str
    version: int | None
    fingerprints: int
    access_points: int
    stored_fingerprints: int
    stored_access_points: int
    readings: int
    aps_per_fingerprint_median: float | None
    fingerprints_without_readings: int
    extent: Extent | None
    floors: list[int]
    surveys: list[SurveySummary]
    versions: list[dict[str, Any]]  # the store's version rows: id, parent_id, created_at, note, fingerprints, current
    ap_coverage: list[dict[str, Any]]  # per AP: bssid, ssid, freq, fingerprints, coverage, rssi_min/max/mean

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (the keys of `dungeon info --json`)."""
        return dataclasses.asdict(self)


def site_info(data_dir: str | Path | None, site: str, *, version: int | None = None,
              top_aps: int | None = None) -> SiteInfo:
    """Summary of a site: surveys, versions, fingerprints, access points, extent, per-AP coverage."""
    with SiteStore.open(data_dir, site, readonly=True) as store:
        v = store._resolve_version(version)
        table = store.load_table(v)
        surveys = store.surveys()
        versions = store.versions()
        aps = _ap_coverage(store, v)
        total_fp = store.conn.execute("SELECT COUNT(*) FROM fingerprints").fetchone()[0]
        total_ap = store.conn.execute("SELECT COUNT(*) FROM access_points").fetchone()[0]
    n = len(table)
    extent = None
    if n:
        lo, hi = table.positions.min(0), table.positions.max(0)
        extent = Extent(lo.tolist(), hi.tolist(), (hi - lo).tolist())
    heard = (~np.isnan(table.rssi)).sum(1) if n else np.zeros(0)
    return SiteInfo(
        site=site, version=v, fingerprints=n, access_points=len(table.bssids), stored_fingerprints=int(total_fp),
        stored_access_points=int(total_ap), readings=int(heard.sum()),
        aps_per_fingerprint_median=float(np.median(heard)) if n else None,
        fingerprints_without_readings=int((heard == 0).sum()), extent=extent,
        floors=sorted({int(f) for f in table.floors}) if n else [],
        surveys=[SurveySummary(**{k: s[k] for k in ("id", "name", "format", "device", "start_utc", "end_utc", "timezone",
                                                    "clock_offset_s", "frame", "fingerprints")},
                               sources=len(s["sources"]),
                               in_version=int(np.isin(table.survey_ids, [s["id"]]).sum()) if n else 0)
                 for s in surveys],
        versions=[{k: x[k] for k in ("id", "parent_id", "created_at", "note", "fingerprints", "current")} for x in versions],
        ap_coverage=aps[:top_aps] if top_aps else aps,
    )


def _ap_coverage(store: SiteStore, version: int | None) -> list[dict]:
    """Per AP in ``version``: fingerprints hearing it (count and fraction), RSSI range and mean."""
    if version is None:
        return []
    n = store.conn.execute("SELECT COUNT(*) FROM version_members WHERE version_id = ?", (version,)).fetchone()[0]
    rows = store.conn.execute(
        "SELECT a.bssid, a.ssid, a.freq, COUNT(*) AS fingerprints, MIN(r.rssi) AS rssi_min, MAX(r.rssi) AS rssi_max,"
        " AVG(r.rssi) AS rssi_mean FROM version_members m JOIN readings r ON r.fingerprint_id = m.fingerprint_id"
        " JOIN access_points a ON a.id = r.ap_id WHERE m.version_id = ? GROUP BY a.id ORDER BY fingerprints DESC, a.bssid",
        (version,),
    ).fetchall()
    return [dict(r) | {"coverage": r["fingerprints"] / n if n else math.nan} for r in rows]


def _columns(t: FingerprintTable, keep: np.ndarray) -> FingerprintTable:
    """The same rows with only the AP columns in ``keep``."""
    bssids = [b for b, k in zip(t.bssids, keep) if k]
    return FingerprintTable(
        bssids=bssids, rssi=t.rssi[:, keep], positions=t.positions, floors=t.floors, buildings=t.buildings,
        times=t.times, ids=t.ids, survey_ids=t.survey_ids, devices=t.devices,
        ssids={b: t.ssids[b] for b in bssids if b in t.ssids}, meta=t.meta,
    )


def known_formats() -> list[str]:
    """Every registered format name."""
    return sorted(FORMATS)
