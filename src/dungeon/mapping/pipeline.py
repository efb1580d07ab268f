"""A MultiScan recording -> drift-corrected trajectory, site cloud and floor plan (``dungeon map``).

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
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dungeon.errors import ConfigError, InputError, NotFoundError
from dungeon.mapping import fragments as fr
from dungeon.mapping import posegraph as pg
from dungeon.mapping import trajectory as tj
from dungeon.mapping.camera import invert
from dungeon.mapping.parallel import make_runner
from dungeon.types import Trajectory, arkit_to_site

MAP_FILES = ("trajectory.jsonl", "poses.npz", "cloud.ply", "floorplan.png", "floorplan.json", "map_run.json")


@dataclass(frozen=True)
class MapConfig:
    """Every setting of a mapping run (written to ``map_run.json``)."""

    fragment: fr.FragmentConfig = field(default_factory=fr.FragmentConfig)
    graph: pg.GraphConfig = field(default_factory=pg.GraphConfig)
    workers: int | None = None
    scheduler: str | None = None
    site_voxel_m: float = 0.05
    floorplan_px_per_m: float = 10.0
    keep_work: bool = False

    def check(self) -> "MapConfig":
        """Raise ConfigError on out-of-range settings."""
        f = self.fragment
        if not (0 < f.step_s <= f.window_s):
            raise ConfigError(f"need 0 < step ({f.step_s}) <= window ({f.window_s}) seconds", field="window")
        if f.frame_dt_s <= 0 or f.voxel_m <= 0 or self.site_voxel_m <= 0:
            raise ConfigError("frame interval and voxel sizes must be positive", field="voxel")
        if not (0 <= f.min_confidence <= 2):
            raise ConfigError("confidence threshold must be 0, 1 or 2", field="min_confidence")
        if self.floorplan_px_per_m <= 0:
            raise ConfigError("floor-plan resolution must be positive", field="px_per_m")
        return self

    def to_dict(self) -> dict:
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
    loops: list[pg.PairResult]
    stats: dict
    timings: dict


Progress = Callable[[str, int], Callable[[int], None]]


def _no_progress(stage: str, total: int) -> Callable[[int], None]:
    return lambda n=1: None


def map_source(source: Any, out: Path, config: MapConfig | None = None,
               progress: Progress | None = None, inputs: dict | None = None) -> MapResult:
    """Map any recording-like source (``times_ns``, ``camera_to_world``, ``iter_frames``...)."""
    cfg = (config or MapConfig()).check()
    try:
        return _map(source, Path(out), cfg, progress, inputs)
    finally:
        if not cfg.keep_work:
            shutil.rmtree(Path(out) / "work", ignore_errors=True)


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
    state: dict = {"tick": None, "last": 0}

    def on_frame(done: int, total: int) -> None:
        if state["tick"] is None:
            state["tick"] = progress("reading depth", total)
        state["tick"](max(0, done - state["last"]))
        state["last"] = done

    cache = fr.cache_frames(source, work / "frames", cfg.fragment, on_frame)
    timings["read_depth_s"] = time.perf_counter() - t0

    windows = fr.plan_windows(cache.times_ns, cfg.fragment.window_s, cfg.fragment.step_s, cfg.fragment.min_frames)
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
        cands = pg.loop_candidates(tracks, spans_s, cfg.graph)
        tick = progress("loop closures", len(cands))
        args = []
        walked = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(cache.poses[:, :3, 3], axis=0), axis=1))])
        for i, j, _ in cands:
            init = invert(refs[i]) @ refs[j]
            mi, mj = (windows[i].lo + windows[i].hi) // 2, (windows[j].lo + windows[j].hi) // 2
            sigma = pg.prior_sigma(float(abs(walked[mj] - walked[mi])), cfg.graph)
            args.append((frags[j].cloud_path, frags[i].cloud_path, j, i, init, init[:3, 3], cfg.graph, sigma))
        loops = runner.map(pg.register_pair, args, tick)
        timings["registration_s"] = time.perf_counter() - t

    t = time.perf_counter()
    odo = []
    for a, b in zip(frags[:-1], frags[1:]):
        ma = (a.window.lo + a.window.hi) // 2
        mb = (b.window.lo + b.window.hi) // 2
        steps = np.linalg.norm(np.diff(cache.poses[ma:mb + 1, :3, 3], axis=0), axis=1)
        dt = (cache.times_ns[mb] - cache.times_ns[ma]) / 1e9
        odo.append((a.id, b.id, pg.odometry_information(float(steps.sum()), float(dt), cfg.graph)))
    optimized, gstats = pg.optimize(refs, odo, loops, cfg.graph)
    timings["pose_graph_s"] = time.perf_counter() - t

    t = time.perf_counter()
    raw_poses = np.asarray(source.camera_to_world, dtype=float)
    times_all = np.asarray(source.times_ns, dtype=np.int64)
    spans = [(int(w.t0_ns), int(w.t1_ns)) for w in windows]
    corr = tj.corrections(refs, optimized)
    corrected = tj.apply(raw_poses, times_all, spans, corr)
    tj.write_jsonl(out / "trajectory.jsonl", times_all, corrected[:, :3, 3])
    _save_npz(out / "poses.npz", times_ns=times_all, camera_to_world=corrected, reported=raw_poses,
              fragment_spans_ns=np.asarray(spans, np.int64), corrections=corr)
    timings["trajectory_s"] = time.perf_counter() - t

    t = time.perf_counter()
    tick = progress("site cloud", len(frags))
    points = site_cloud(frags, optimized, out / "cloud.ply", cfg.site_voxel_m, tick)
    timings["cloud_s"] = time.perf_counter() - t
    t = time.perf_counter()
    plan = write_floorplan(points, out, cfg.floorplan_px_per_m)
    timings["floorplan_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t0

    if not cfg.keep_work:
        shutil.rmtree(work, ignore_errors=True)
    else:
        shutil.rmtree(work / "frames", ignore_errors=True)

    accepted = [lp for lp in loops if lp.accepted]
    stats = {"frames": n_all, "frames_used": int(len(cache.indices)), "fragments": len(frags),
             "fragment_points": int(sum(f.n_points for f in frags)), "loop_candidates": len(cands),
             "loops_accepted": len(accepted), **gstats, "cloud_points": int(len(points)),
             "floorplan": plan}
    run = {"config": cfg.to_dict(), "inputs": inputs or {}, "versions": _versions(), "stats": stats,
           "timings": timings,
           "loops": [asdict(lp) | {"information": None} for lp in loops],
           "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    _write_json(out / "map_run.json", run)
    traj = Trajectory(times_all, corrected[:, :3, 3].copy(), corrected[:, :3, :3].copy(), "arkit")
    raw = Trajectory(times_all, raw_poses[:, :3, 3].copy(), raw_poses[:, :3, :3].copy(), "arkit")
    return MapResult(out, traj, raw, corrected, len(frags), loops, stats, timings)


def map_recording(folder: str | Path, out: str | Path, config: MapConfig | None = None,
                  progress: Progress | None = None) -> MapResult:
    """Map one MultiScan recording folder into ``out`` (see module doc)."""
    from dungeon.recordings.base import get_reader

    folder = Path(folder)
    if not folder.exists():
        raise NotFoundError("recording folder does not exist", path=folder)
    rec = get_reader("multiscan").read(folder)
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
        floors.append({"file": name, **plan.asset_meta()})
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


def with_overrides(cfg: MapConfig, **kw: Any) -> MapConfig:
    """A copy of ``cfg`` with fragment/graph/top-level fields replaced by name."""
    fk = {k: v for k, v in kw.items() if k in fr.FragmentConfig.__dataclass_fields__ and v is not None}
    gk = {k: v for k, v in kw.items() if k in pg.GraphConfig.__dataclass_fields__ and v is not None}
    tk = {k: v for k, v in kw.items() if k in MapConfig.__dataclass_fields__ and v is not None}
    return replace(cfg, fragment=replace(cfg.fragment, **fk), graph=replace(cfg.graph, **gk), **tk)
