"""A LiDAR recording (any app) -> drift-corrected trajectory, site cloud and floor plan (``dungeon map``).

Stages, each leaving its artifact in the map folder: frame cache (streamed, subsampled,
confidence-filtered) -> TSDF fragments over sliding windows (parallel) -> loop candidates
from the reported tracks -> pair registration (parallel) -> pose graph -> corrected poses
blended back to every frame -> site cloud -> floor plan. ``map_run.json`` records the
config, input hashes, versions, counts and the time each stage took.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dungeon.config import Config, nested, setting
from dungeon.errors import ConfigError, InputError, NotFoundError
from dungeon.mapping import breaks as bk
from dungeon.mapping import fragments as fr
from dungeon.mapping import posegraph as pg
from dungeon.mapping import trajectory as tj
from dungeon.mapping.bridges import Bridge, bridge
from dungeon.mapping.loops import LoopConfig, loop_candidates
from dungeon.mapping.parallel import make_runner
from dungeon.mapping.refine import CHUNK, RefineConfig, RefineStats, refine_poses, spread_corrections
from dungeon.mapping.quality import MapQuality, QualityConfig, map_quality, off_axis_deg
from dungeon.mapping.registration import PairResult, RegistrationConfig, register_pair
from dungeon.mapping.rigid import invert
from dungeon.mapping.scale import ScaleConfig, ScaleEstimate, estimate_scale, rescale
from dungeon.types import Trajectory, arkit_to_site

MAP_FILES = ("trajectory.jsonl", "poses.npz", "cloud.ply", "floorplan.png", "floorplan.json", "map_run.json")


@dataclass(frozen=True)
class MapConfig(Config):
    """Every setting of a mapping run (written to ``map_run.json``), one nested config per stage."""

    fragment: fr.FragmentConfig = nested(fr.FragmentConfig)
    breaks: bk.BreakConfig = nested(bk.BreakConfig)
    scale: ScaleConfig = nested(ScaleConfig)
    loops: LoopConfig = nested(LoopConfig)
    registration: RegistrationConfig = nested(RegistrationConfig)
    graph: pg.GraphConfig = nested(pg.GraphConfig)
    refine: RefineConfig = nested(RefineConfig)
    quality: QualityConfig = nested(QualityConfig)
    workers: int | None = setting(None, help="process-pool size (None: the CPU count)", ge=1, optional=True)
    scheduler: str | None = setting(None, help="Dask scheduler address (tcp://host:8786)", optional=True)
    site_voxel_m: float = setting(0.05, help="voxel of the site cloud (m)", gt=0)
    floorplan_px_per_m: float = setting(10.0, help="floor-plan resolution (pixels per metre)", gt=0)
    keep_work: bool = setting(False, help="keep the fragment clouds under MAPDIR/work")


@dataclass(frozen=True)
class MapStats:
    """Counts of a mapping run."""

    frames: int
    frames_used: int
    fragments: int
    segments: int
    fragment_points: int
    loop_candidates: int
    loops_verified: int
    loops_kept: int
    bridges: int
    bridges_verified: int
    breaks_found: int
    breaks_kept: int
    drift_level_yaw: float
    drift_level_shift: float
    odometry_scale: float
    odometry_scale_sigma: float
    kept_reported: bool
    solves: int
    loop_chi2_raw: float
    loop_chi2_optimized: float
    cloud_points: int
    floorplan: dict = field(default_factory=dict)
    quality: MapQuality | None = None
    refine: RefineStats | None = None

    def as_dict(self) -> dict:
        """Plain-JSON form."""
        return asdict(self)


@dataclass
class MapResult:
    """What a mapping run produced."""

    out: Path
    trajectory: Trajectory  # corrected, ARKit frame, every frame
    raw: Trajectory  # as reported
    camera_to_world: np.ndarray  # (N, 4, 4) corrected
    n_fragments: int
    loops: list[PairResult]
    verdicts: list[pg.LoopVerdict]
    breaks: list[bk.Break]
    stats: MapStats
    timings: dict


Progress = Callable[[str, int], Callable[[int], None]]


def _no_progress(stage: str, total: int) -> Callable[[int], None]:
    return lambda n=1: None


def map_source(source: Any, out: Path, config: MapConfig | None = None,
               progress: Progress | None = None, inputs: dict | None = None) -> MapResult:
    """Map any recording-like source (``times_ns``, ``camera_to_world``, ``iter_frames``...)."""
    cfg = config or MapConfig()
    try:
        return _map(source, Path(out), cfg, progress, inputs)
    finally:
        if not cfg.keep_work:
            shutil.rmtree(Path(out) / "work", ignore_errors=True)


def _repair(times_all: np.ndarray, raw: np.ndarray, cache: fr.FrameCache, cfg: MapConfig, progress: Progress
            ) -> tuple[list[bk.Break], dict[int, Bridge], ScaleEstimate, np.ndarray, np.ndarray, fr.FrameCache]:
    """Breaks (checked with the depth), the odometry's scale, bridges; the repaired poses of every frame.

    A jump the depth confirmed is removed from the poses (the scene says the camera moved
    smoothly); the scale measured with depth frame pairs is divided out; lost tracking, and
    jumps the depth could not check, get a bridge registration. Returns the breaks, the bridges
    (by break start frame), the scale, the repaired poses, the trusted cache rows and the cache.
    """
    found = bk.check_with_depth(bk.pose_breaks(times_all, raw, cfg.breaks), cache, cfg.breaks)
    smooth = bk.smooth_poses(times_all, raw, found)
    trusted = bk.trusted_frames(times_all, found, cfg.breaks.guard_s)[cache.indices]
    cuts = np.sort([b.start for b in found if b.kept])
    segment_of = np.searchsorted(cuts, cache.indices, side="right")
    cache = fr.FrameCache(cache.folder, cache.indices, cache.times_ns, smooth[cache.indices], cache.intrinsics)
    scale = estimate_scale(cache, trusted, segment_of, cfg.scale)
    if scale.applied:
        smooth = rescale(smooth, scale.scale)
        cache = fr.FrameCache(cache.folder, cache.indices, cache.times_ns, smooth[cache.indices], cache.intrinsics)
    cache.save()
    todo = [b for b in found if b.kept and (b.kind != "jump" or b.verdict != "confirmed by depth")]
    bridges: dict[int, Bridge] = {}
    if cfg.breaks.bridge and todo:
        tick = progress("bridging breaks", len(todo))
        for k, br in enumerate(todo):
            bridges[br.start] = bridge(cache, cache.poses, trusted, br, k, cfg.breaks, cfg.registration)
            tick(1)
    return found, bridges, scale, smooth, trusted, cache


def _break_edge(a: fr.Fragment, b: fr.Fragment, between: list[bk.Break], bridges: dict[int, Bridge],
                refs: list[np.ndarray], dist: float, dt: float, cfg: MapConfig) -> pg.OdometryEdge:
    """The edge across the breaks between two consecutive fragments: repaired poses, bridges, larger errors."""
    g, b_cfg = cfg.graph, cfg.breaks
    x = np.eye(4)
    extra = np.zeros((6, 6))
    tilt = np.radians(g.drift_tilt_deg) ** 2
    weak = np.diag([tilt, np.radians(g.break_sigma_deg) ** 2, tilt, *([g.break_sigma_m ** 2] * 3)])
    starts = tuple(int(br.start) for br in between)
    registered = False
    for br in between:
        if br.kind == "jump" and br.verdict == "confirmed by depth":
            extra += np.diag([tilt, np.radians(b_cfg.jump_sigma_deg) ** 2, tilt, *([b_cfg.jump_sigma_m ** 2] * 3)])
            registered = True
            continue
        bd = bridges.get(br.start)
        if bd is not None and bd.pair.verified:
            x = bd.correction() @ x
            extra += bd.covariance(g.loop_sigma_m, g.loop_sigma_deg, g.break_sigma_m)
            registered = True
        else:
            extra += weak
    meas = invert(x @ refs[b.id]) @ refs[a.id]
    # if the loops overrule the bridges, the edge keeps only the repaired poses, weakly
    fallback = pg.OdometryEdge(a.id, b.id, pg.edge_information(dist, dt, g, weak * max(len(between), 1)), "break",
                               invert(refs[b.id]) @ refs[a.id], breaks=starts) if registered else None
    return pg.OdometryEdge(a.id, b.id, pg.edge_information(dist, dt, g, extra), "break", meas, fallback, starts)


def _odometry(frags: list[fr.Fragment], cache: fr.FrameCache, kept_breaks: list[bk.Break],
              bridges: dict[int, Bridge], cfg: MapConfig) -> list[pg.OdometryEdge]:
    """Drift-model edges between consecutive fragments; repaired, weaker ones where breaks lie between them."""
    refs = [f.reference_matrix for f in frags]
    out = []
    for a, b in zip(frags[:-1], frags[1:]):
        ma = (a.window.lo + a.window.hi) // 2
        mb = (b.window.lo + b.window.hi) // 2
        steps = np.linalg.norm(np.diff(cache.poses[ma:mb + 1, :3, 3], axis=0), axis=1)
        dist, dt = float(steps.sum()), (cache.times_ns[mb] - cache.times_ns[ma]) / 1e9
        if a.window.segment == b.window.segment:
            out.append(pg.OdometryEdge(a.id, b.id, pg.odometry_information(dist, dt, cfg.graph)))
            continue
        lo, hi = cache.indices[a.window.hi - 1], cache.indices[b.window.lo]
        between = [br for br in kept_breaks if lo < br.start <= hi]
        out.append(_break_edge(a, b, between, bridges, refs, dist, dt, cfg))
    return out


def _refine(cache: fr.FrameCache, corrected: np.ndarray, times_all: np.ndarray, cfg: MapConfig, progress: Progress
            ) -> tuple[np.ndarray, RefineStats | None]:
    """Every frame's corrected pose refined frame-to-model (``dungeon.mapping.refine``), when enabled."""
    if not cfg.refine.enabled:
        return corrected, None
    n_chunks = -(-min(len(cache.indices), cfg.refine.max_frames) // CHUNK) * cfg.refine.passes
    with make_runner(cfg.workers, cfg.scheduler) as runner:
        _, local, stats = refine_poses(cache, corrected[cache.indices], cfg.refine, runner,
                                       progress("refining frames", n_chunks))
    return spread_corrections(times_all, corrected, cache.times_ns, local), stats


def _map(source: Any, out: Path, cfg: MapConfig, progress: Progress | None, inputs: dict | None) -> MapResult:
    progress = progress or _no_progress
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    work = out / "work"
    if work.exists():
        shutil.rmtree(work)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    n_all = len(source.times_ns)
    raw_poses = np.asarray(source.camera_to_world, dtype=float)
    times_all = np.asarray(source.times_ns, dtype=np.int64)
    state: dict = {"tick": None, "last": 0}

    def on_frame(done: int, total: int) -> None:
        if state["tick"] is None:
            state["tick"] = progress("reading depth", total)
        state["tick"](max(0, done - state["last"]))
        state["last"] = done

    cache = fr.cache_frames(source, work / "frames", cfg.fragment, on_frame)
    timings["read_depth_s"] = time.perf_counter() - t0
    t = time.perf_counter()
    found, bridges, scale, smooth, trusted, cache = _repair(times_all, raw_poses, cache, cfg, progress)
    kept_breaks = [b for b in found if b.kept]
    timings["breaks_and_scale_s"] = time.perf_counter() - t

    windows = fr.plan_segment_windows(cache.times_ns, trusted, cfg.fragment.window_s, cfg.fragment.step_s,
                                      cfg.fragment.min_frames)
    with make_runner(cfg.workers, cfg.scheduler) as runner:
        t = time.perf_counter()
        tick = progress("fragments", len(windows))
        frags = runner.map(fr.build_fragment, [(str(cache.folder), w, str(work / "fragments"), cfg.fragment)
                                               for w in windows], tick)
        timings["fragments_s"] = time.perf_counter() - t

        t = time.perf_counter()
        refs = [f.reference_matrix for f in frags]
        tracks = [fr.track(cache, w) for w in windows]
        spans_s = [(w.t0_ns / 1e9, w.t1_ns / 1e9) for w in windows]
        cands = loop_candidates(tracks, spans_s, cfg.loops)
        tick = progress("loop closures", len(cands))
        args = []
        walked = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(cache.poses[:, :3, 3], axis=0), axis=1))])
        for i, j, _ in cands:
            init = invert(refs[i]) @ refs[j]
            mi, mj = (windows[i].lo + windows[i].hi) // 2, (windows[j].lo + windows[j].hi) // 2
            sigma = pg.prior_sigma(float(abs(walked[mj] - walked[mi])), cfg.graph)
            args.append((frags[j].cloud_path, frags[i].cloud_path, j, i, init, init[:3, 3], cfg.registration, sigma))
        loops = runner.map(register_pair, args, tick)
        timings["registration_s"] = time.perf_counter() - t

    t = time.perf_counter()
    odo = _odometry(frags, cache, kept_breaks, bridges, cfg)
    graph = pg.optimize(refs, odo, loops, cfg.graph)
    timings["pose_graph_s"] = time.perf_counter() - t

    t = time.perf_counter()
    spans = [(int(w.t0_ns), int(w.t1_ns)) for w in windows]
    corr = tj.corrections(refs, graph.poses)
    corrected = tj.apply(smooth, times_all, spans, corr)
    timings["trajectory_s"] = time.perf_counter() - t
    t = time.perf_counter()
    corrected, refined = _refine(cache, corrected, times_all, cfg, progress)
    timings["refine_s"] = time.perf_counter() - t
    t = time.perf_counter()
    tj.write_jsonl(out / "trajectory.jsonl", times_all, corrected[:, :3, 3])
    uptime = getattr(source, "uptime_ns", None)  # the device clock: pairs a map with a recording placed later
    _save_npz(out / "poses.npz", times_ns=times_all, camera_to_world=corrected, reported=raw_poses,
              repaired=smooth, fragment_spans_ns=np.asarray(spans, np.int64), corrections=corr,
              **({} if uptime is None else {"uptime_ns": np.asarray(uptime, np.int64)}))
    timings["trajectory_s"] += time.perf_counter() - t

    t = time.perf_counter()
    tick = progress("site cloud", len(frags))
    points = site_cloud(frags, graph.poses, out / "cloud.ply", cfg.site_voxel_m, tick)
    timings["cloud_s"] = time.perf_counter() - t
    t = time.perf_counter()
    plan = write_floorplan(points, out, cfg.floorplan_px_per_m)
    timings["floorplan_s"] = time.perf_counter() - t
    t = time.perf_counter()
    quality = map_quality(cache, {"reported": raw_poses[cache.indices], "corrected": corrected[cache.indices]},
                          cfg.quality)
    timings["quality_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t0

    if not cfg.keep_work:
        shutil.rmtree(work, ignore_errors=True)
    else:
        shutil.rmtree(work / "frames", ignore_errors=True)

    stats = MapStats(
        frames=n_all, frames_used=int(len(cache.indices)), fragments=len(frags),
        segments=len({w.segment for w in windows}), fragment_points=int(sum(f.n_points for f in frags)),
        loop_candidates=len(cands), loops_verified=int(sum(lp.verified for lp in loops)),
        loops_kept=len(graph.kept), bridges=len(bridges),
        bridges_verified=int(sum(b.pair.verified for b in bridges.values())),
        breaks_found=len(found), breaks_kept=len(kept_breaks), drift_level_yaw=graph.drift_level[0],
        drift_level_shift=graph.drift_level[1],
        odometry_scale=scale.scale if scale.applied else 1.0, odometry_scale_sigma=float(scale.sigma),
        kept_reported=graph.kept_reported, solves=graph.solves, loop_chi2_raw=graph.loop_chi2_raw,
        loop_chi2_optimized=graph.loop_chi2_optimized, cloud_points=int(len(points)), floorplan=plan,
        quality=quality, refine=refined)
    run = {"config": cfg.as_dict(), "inputs": inputs or {}, "versions": _versions(), "stats": stats.as_dict(),
           "timings": timings, "graph_counts": graph.counts, "scale": scale.as_dict(),
           "loops": [asdict(lp) | {"information": None} | {"kept": v.kept, "verdict": v.stage, "why": v.reason}
                     for lp, v in zip(loops, graph.verdicts)],
           "breaks": [b.as_dict() | {"bridge": _bridge_json(bridges.get(b.start)),
                                     "bridge_overruled_by_loops": b.start in graph.overruled_breaks} for b in found],
           "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    _write_json(out / "map_run.json", run)
    traj = Trajectory(times_all, corrected[:, :3, 3].copy(), corrected[:, :3, :3].copy(), "arkit")
    raw = Trajectory(times_all, raw_poses[:, :3, 3].copy(), raw_poses[:, :3, :3].copy(), "arkit")
    return MapResult(out, traj, raw, corrected, len(frags), loops, graph.verdicts, found, stats, timings)


def _bridge_json(bd: Bridge | None) -> dict | None:
    if bd is None:
        return None
    res = bd.pair
    return {"verified": res.verified, "reason": res.reason, "fitness": res.fitness, "rmse": res.rmse,
            "pivot_moved_m": float(np.linalg.norm(bd.correction()[:3, :3] @ bd.pivot + bd.correction()[:3, 3]
                                                  - bd.pivot)), "weak_axes": res.weak_axes}


def map_recording(folder: str | Path, out: str | Path, config: MapConfig | None = None,
                  progress: Progress | None = None) -> MapResult:
    """Map one LiDAR recording folder (any app the readers know) into ``out`` (see module doc)."""
    from dungeon.recordings.lidar import read_lidar

    folder = Path(folder)
    if not folder.exists():
        raise NotFoundError("recording folder does not exist", path=folder)
    rec = read_lidar(folder)
    return map_source(rec, Path(out), config, progress, inputs=input_hashes(folder))


def corrected_trajectory(mapdir: str | Path) -> Trajectory:
    """The corrected trajectory of a map folder (ARKit frame, with rotations when available)."""
    mapdir = Path(mapdir)
    npz = mapdir / "poses.npz"
    if npz.is_file():
        z = np.load(npz)
        t = z["camera_to_world"]
        return Trajectory(z["times_ns"].astype(np.int64), t[:, :3, 3].copy(), t[:, :3, :3].copy(), "arkit")
    jl = mapdir / "trajectory.jsonl"
    if jl.is_file():
        return tj.read_jsonl(jl)
    raise NotFoundError("not a map folder (no poses.npz or trajectory.jsonl)", path=mapdir)


def input_hashes(folder: Path) -> dict:
    """SHA-256 of each file of the recording (streamed)."""
    out = {}
    for p in sorted(Path(folder).iterdir()):
        if p.is_file():
            h = hashlib.sha256()
            with open(p, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
            out[p.name] = h.hexdigest()
    return out


def site_cloud(frags: list[fr.Fragment], poses: list[np.ndarray], path: Path, voxel: float,
               tick: Callable[[int], None] | None = None) -> np.ndarray:
    """Merge the fragments at their optimized poses, voxel-downsampled; write ``path``; (M,3) points."""
    import open3d as o3d

    merged = o3d.geometry.PointCloud()
    for k, (f, pose) in enumerate(zip(frags, poses)):
        pc = fr.load_cloud(f)
        pc.transform(np.asarray(pose))
        merged += pc
        if (k + 1) % 8 == 0:
            merged = merged.voxel_down_sample(voxel)
        if tick:
            tick(1)
    merged = merged.voxel_down_sample(voxel)
    tmp = path.with_name(f".{path.stem}.tmp.ply")
    o3d.io.write_point_cloud(str(tmp), merged)
    tmp.replace(path)
    return np.asarray(merged.points).copy()


def write_floorplan(points_arkit: np.ndarray, out: Path, px_per_m: float) -> dict:
    """``floorplan.png`` + ``floorplan.json`` from the cloud (``dungeon.mapping.floorplan`` when present).

    Several floors give ``floorplan.png`` (the first) plus ``floorplan_1.png``...; the json lists
    every floor's world-to-pixel transform (site frame = ``arkit_to_site`` of this recording).
    """
    try:
        from dungeon.mapping.floorplan import floorplan_from_cloud
    except ImportError:
        return simple_floorplan(points_arkit, out, px_per_m)
    plans = floorplan_from_cloud(np.asarray(points_arkit, float), px_per_m=px_per_m, frame="arkit")
    if not plans:
        return simple_floorplan(points_arkit, out, px_per_m)
    floors = []
    for k, plan in enumerate(plans):
        name = "floorplan.png" if k == 0 else f"floorplan_{k}.png"
        tmp = out / f".{name}.tmp"
        tmp.write_bytes(plan.to_png())
        tmp.replace(out / name)
        floors.append({"file": name, **plan.asset_meta(), "walls_off_axis_deg": off_axis_deg(plan)})
    meta = {**floors[0], "floors": floors, "maker": "dungeon.mapping.floorplan.floorplan_from_cloud"}
    _write_json(out / "floorplan.json", meta)
    return {k: v for k, v in meta.items() if k != "floors"} | {"n_floors": len(floors)}


def simple_floorplan(points_arkit: np.ndarray, out: Path, px_per_m: float) -> dict:
    """Occupancy of a height band 0.3-1.8 m above the floor, site frame (x east, y north), north up."""
    from PIL import Image

    pts = arkit_to_site(np.asarray(points_arkit, float))
    if len(pts) == 0:
        raise InputError("empty cloud: no floor plan", field="cloud")
    z = pts[:, 2]
    hist, edges = np.histogram(z, bins=np.arange(z.min() - 0.05, z.max() + 0.1, 0.05))
    low = edges[:-1] < np.percentile(z, 40)
    floor = float(edges[np.argmax(np.where(low, hist, -1))] + 0.025)
    band = pts[(z > floor + 0.3) & (z < floor + 1.8)]
    if len(band) == 0:
        band = pts
    margin = 1.0
    xmin, ymin = band[:, :2].min(0) - margin
    xmax, ymax = band[:, :2].max(0) + margin
    w = int(np.ceil((xmax - xmin) * px_per_m)) + 1
    h = int(np.ceil((ymax - ymin) * px_per_m)) + 1
    if w * h > 40_000_000:
        raise ConfigError(f"floor plan {w}x{h} px is too large: lower px_per_m", field="px_per_m")
    img = np.full((h, w), 255, np.uint8)
    col = ((band[:, 0] - xmin) * px_per_m).astype(int)
    row = ((ymax - band[:, 1]) * px_per_m).astype(int)
    img[row, col] = 0
    # site (x, y, 1) -> pixel (col, row, 1)
    m = np.array([[px_per_m, 0, -xmin * px_per_m], [0, -px_per_m, ymax * px_per_m], [0, 0, 1.0]])
    tmp = out / ".floorplan.tmp.png"
    Image.fromarray(img).save(tmp, format="PNG")
    tmp.replace(out / "floorplan.png")
    meta = {"frame": "site", "px_per_m": px_per_m, "width": w, "height": h, "floor_z_m": floor,
            "band_m": [0.3, 1.8], "site_to_pixel": m.tolist(), "site_from_arkit": "dungeon.types.arkit_to_site",
            "maker": "dungeon.mapping.pipeline.simple_floorplan"}
    _write_json(out / "floorplan.json", meta)
    return meta


def _write_json(path: Path, obj: dict) -> None:
    from dungeon.jsonutil import to_jsonable

    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(to_jsonable(obj), indent=2, default=str))
    tmp.replace(path)


def _save_npz(path: Path, **arrays: np.ndarray) -> None:
    tmp = path.with_name(f".{path.stem}.tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)


def _versions() -> dict:
    import platform

    out = {"python": platform.python_version(), "numpy": np.__version__}
    try:
        from importlib.metadata import version

        out["dungeon"] = version("dungeon")
        out["open3d"] = version("open3d-cpu")
    except Exception:  # noqa: BLE001 - versions are informative only
        pass
    return out
