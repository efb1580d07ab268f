"""Depth frames -> TSDF fragments over overlapping sliding windows, kept on disk.

Stage 1 (:func:`cache_frames`) streams the depth file once, keeps a time-subsampled,
confidence-filtered frame every ``frame_dt_s`` and writes them to one ``.npy`` memory map, so
memory stays bounded however long the survey. Stage 2 (:func:`build_fragment`, one call per
window, run in parallel) integrates a window's frames into a VoxelBlockGrid TSDF in the
fragment's own frame: the ARKit world axes (gravity y up) translated to the window's middle
camera position. Each fragment is saved as a point cloud with normals plus its camera track.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from dungeon.config import Config, setting
from dungeon.errors import ConfigError, InputError, StageError
from dungeon.mapping.camera import arkit_to_open3d, invert


@dataclass(frozen=True)
class FragmentConfig(Config):
    """Frame selection and TSDF integration of the sliding-window fragments."""

    window_s: float = setting(20.0, help="fragment window length (s)", gt=0)
    step_s: float = setting(10.0, help="step between fragment windows (s), at most the window", gt=0)
    frame_dt_s: float = setting(0.2, help="use one depth frame every this many seconds", gt=0)
    min_confidence: int = setting(2, help="depth pixels below this confidence are dropped (0, 1, 2)", ge=0, le=2)
    voxel_m: float = setting(0.05, help="TSDF voxel (m)", gt=0)
    trunc_voxels: float = setting(4.0, help="TSDF truncation in voxels", gt=0)
    max_depth_m: float = setting(4.0, help="depth beyond this is dropped (m)", gt=0)
    min_valid_fraction: float = setting(0.1, help="frames with fewer valid pixels are skipped (MultiScan: 10 %)",
                                        ge=0, le=1)
    cloud_voxel_m: float = setting(0.05, help="voxel of each fragment's cloud (m)", gt=0)
    min_frames: int = setting(5, help="a window needs this many frames", ge=1)
    block_count: int = setting(20000, help="TSDF voxel blocks reserved per fragment", ge=100)
    weight_threshold: float = setting(2.0, help="TSDF surface extracted where at least this many frames agree", ge=0)
    depth_jump_m: float | None = setting(
        None, help="MultiScan's depth filter: zero pixels that changed more than this (m) since the previous "
        "recorded frame (its exporter uses 0.05 at 60 fps); None = off", gt=0, optional=True)

    def validate(self) -> None:
        """Bounds, and a step no longer than the window."""
        super().validate()
        if self.step_s > self.window_s:
            raise ConfigError(f"need step ({self.step_s}) <= window ({self.window_s}) seconds", field="window")


class DepthFile:
    """A cache's ``depth.npy`` (M, H, W) float16, read and written one row at a time with plain file I/O.

    No memory map: the rows pass through the page cache without staying in this process's
    resident memory (a mapped 30-minute cache added its whole size to the peak RSS).
    """

    def __init__(self, path: Path, writable: bool = False) -> None:
        self._fh = open(path, "r+b" if writable else "rb")
        fmt = np.lib.format
        major, _ = fmt.read_magic(self._fh)
        shape, _, dtype = (fmt.read_array_header_1_0 if major == 1 else fmt.read_array_header_2_0)(self._fh)
        self.shape, self.dtype, self._offset = tuple(shape), np.dtype(dtype), self._fh.tell()
        self._row = int(np.prod(self.shape[1:], dtype=np.int64)) * self.dtype.itemsize

    @classmethod
    def create(cls, path: Path, shape: tuple[int, int, int]) -> "DepthFile":
        """A new zero-filled file of ``shape`` (sparse on disk), open for writing."""
        np.lib.format.open_memmap(path, mode="w+", dtype=np.float16, shape=shape).flush()
        return cls(path, writable=True)

    def __len__(self) -> int:
        return self.shape[0]

    def _at(self, r: int) -> int | None:
        """The byte offset of row ``r`` (negative counts from the end), None outside the file."""
        r = int(r)
        return self._offset + (r % len(self)) * self._row if -len(self) <= r < len(self) else None

    def __getitem__(self, r: int) -> np.ndarray:
        at = self._at(r)
        if at is None:
            raise IndexError(f"depth row {r} of {len(self)}")  # the sequence protocol
        return np.frombuffer(os.pread(self._fh.fileno(), self._row, at), self.dtype).reshape(self.shape[1:])

    def write(self, r: int, frame: np.ndarray) -> None:
        """Store one row."""
        at = self._at(r)
        if at is None:
            raise StageError(f"depth row {r} outside the frame cache's {len(self)} rows")
        os.pwrite(self._fh.fileno(), np.ascontiguousarray(frame, self.dtype).tobytes(), at)

    def close(self) -> None:
        """Close the file."""
        self._fh.close()

    def __enter__(self) -> "DepthFile":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


@dataclass(frozen=True)
class FrameCache:
    """The selected frames on disk: ``depth.npy`` (M, H, W) float16 plus poses and times."""

    folder: Path
    indices: np.ndarray  # (M,) frame index in the recording
    times_ns: np.ndarray  # (M,)
    poses: np.ndarray  # (M, 4, 4) ARKit camera-to-world as reported
    intrinsics: np.ndarray  # (M, 3, 3)

    @property
    def depth_path(self) -> Path:
        """The memory-mapped depth frames."""
        return self.folder / "depth.npy"

    def depth(self) -> DepthFile:
        """The depth frames, row by row (use as a context manager)."""
        return DepthFile(self.depth_path)

    def save(self) -> None:
        """Write the index arrays beside the depth frames."""
        np.savez(self.folder / "frames.npz", indices=self.indices, times_ns=self.times_ns,
                 poses=self.poses, intrinsics=self.intrinsics)

    @classmethod
    def load(cls, folder: Path) -> "FrameCache":
        """Re-open a cache written by :func:`cache_frames`."""
        z = np.load(Path(folder) / "frames.npz")
        return cls(Path(folder), z["indices"], z["times_ns"], z["poses"], z["intrinsics"])


@dataclass(frozen=True)
class Window:
    """One sliding window: rows [lo, hi) of the frame cache."""

    id: int
    lo: int
    hi: int
    t0_ns: int
    t1_ns: int
    segment: int = 0  # the stretch of trusted odometry (between breaks) it belongs to


@dataclass(frozen=True)
class Fragment:
    """A built fragment: its files, reference pose (fragment -> ARKit world) and track."""

    id: int
    window: Window
    cloud_path: str
    reference: list  # 4x4 fragment-to-world (drifted, as reported)
    n_frames: int
    n_points: int
    reference_frame: int = -1  # recording frame index whose position is the fragment origin

    @property
    def reference_matrix(self) -> np.ndarray:
        """The reference pose as an array."""
        return np.asarray(self.reference, dtype=float)


def select_frames(times_ns: np.ndarray, frame_dt_s: float) -> np.ndarray:
    """Indices of frames at least ``frame_dt_s`` apart in time (timestamps, not frame counts)."""
    keep = []
    last = None
    step = int(frame_dt_s * 1e9)
    for i, t in enumerate(np.asarray(times_ns, dtype=np.int64)):
        if last is None or t - last >= step:
            keep.append(i)
            last = t
    return np.asarray(keep, dtype=np.int64)


def _intrinsics(source: Any, n: int) -> np.ndarray:
    per = getattr(source, "intrinsics_depth_per_frame", None)
    if per is not None and len(per) == n:
        return np.asarray(per, dtype=float)
    return np.broadcast_to(np.asarray(source.depth_intrinsics, dtype=float), (n, 3, 3))


def filter_depth(depth: np.ndarray, confidence: np.ndarray | None, cfg: FragmentConfig) -> np.ndarray:
    """Depth with low-confidence, non-finite and out-of-range pixels set to 0."""
    d = np.array(depth, dtype=np.float32)
    bad = ~np.isfinite(d) | (d <= 0) | (d > cfg.max_depth_m)
    if confidence is not None:
        bad |= np.asarray(confidence) < cfg.min_confidence
    d[bad] = 0.0
    return d


def cache_frames(source: Any, folder: Path, cfg: FragmentConfig,
                 progress: Callable[[int, int], None] | None = None) -> FrameCache:
    """Stream ``source``'s depth once and write the selected, filtered frames to ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    times = np.asarray(source.times_ns, dtype=np.int64)
    poses_all = np.asarray(source.camera_to_world, dtype=float)
    if len(times) == 0:
        raise InputError("recording has no camera frames", field="frames")
    if len(poses_all) != len(times):
        raise InputError(f"{len(poses_all)} poses for {len(times)} frame times", field="transform")
    sel = select_frames(times, cfg.frame_dt_s)
    dt = np.median(np.diff(times)) / 1e9 if len(times) > 1 else cfg.frame_dt_s
    stride = max(1, int(cfg.frame_dt_s / max(dt, 1e-6) * 0.999)) if dt > 0 else 1
    # frames at the stride lattice only (the decoder can then skip conversion of the others)
    lattice = set(range(0, len(times), stride))
    sel = np.asarray([i for i in sel if i in lattice] or [0], dtype=np.int64)
    h, w = source.depth_shape
    mm = DepthFile.create(folder / "depth.npy", (len(sel), h, w))
    want = {int(i): r for r, i in enumerate(sel)}
    got = np.zeros(len(sel), bool)
    valid = np.zeros(len(sel))
    jump = cfg.depth_jump_m  # MultiScan's filter compares each frame with the one recorded before it
    prev = None
    for idx, depth, conf in source.iter_frames(stride=1 if jump else stride):
        r = want.get(int(idx))
        if r is None:
            prev = depth if jump else None
            continue
        d = filter_depth(depth, conf, cfg)
        if jump and prev is not None:
            d[np.abs(depth - prev) > jump] = 0.0
        prev = depth if jump else None
        mm.write(r, d.astype(np.float16))
        got[r] = True
        valid[r] = float((d > 0).mean())
        if progress is not None:
            progress(r + 1, len(sel))
    mm.close()
    keep = got & (valid >= cfg.min_valid_fraction)
    rows = np.flatnonzero(keep)
    if len(rows) < len(sel):
        # compact: rewrite only the usable rows (frames missing or nearly empty)
        with DepthFile(folder / "depth.npy") as src, DepthFile.create(folder / "depth.tmp.npy", (len(rows), h, w)) as tmp:
            for k, r in enumerate(rows):
                tmp.write(k, src[r])
        (folder / "depth.tmp.npy").replace(folder / "depth.npy")
    sel = sel[rows]
    if len(sel) == 0:
        raise InputError("no depth frame has enough valid pixels", field="depth")
    cache = FrameCache(folder, sel, times[sel], poses_all[sel], np.array(_intrinsics(source, len(times))[sel]))
    cache.save()
    return cache


def plan_windows(times_ns: np.ndarray, window_s: float, step_s: float, min_frames: int = 5) -> list[Window]:
    """Overlapping windows [t0 + k*step, t0 + k*step + window) covering the whole walk."""
    if window_s <= 0 or step_s <= 0 or step_s > window_s:
        raise ConfigError(f"need 0 < step ({step_s}) <= window ({window_s}) seconds", field="window")
    t = np.asarray(times_ns, dtype=np.int64)
    t0, t1 = int(t[0]), int(t[-1])
    out: list[Window] = []
    k = 0
    while True:
        a = t0 + int(k * step_s * 1e9)
        b = a + int(window_s * 1e9)
        lo, hi = int(np.searchsorted(t, a)), int(np.searchsorted(t, b))
        last = b >= t1
        if hi - lo >= min_frames or not out:
            out.append(Window(len(out), lo, hi, a, min(b, t1 + 1)))
        elif last and out:
            pass
        if last:
            break
        k += 1
    return out


def plan_segment_windows(times_ns: np.ndarray, trusted: np.ndarray, window_s: float, step_s: float,
                         min_frames: int = 5) -> list[Window]:
    """Windows that never cross a break: planned separately over each run of trusted frames.

    ``trusted`` (per cache row) is False around breaks; each run of consecutive trusted rows is
    one segment of the odometry chain. Window ids are global, in time order.
    """
    t = np.asarray(times_ns, dtype=np.int64)
    ok = np.asarray(trusted, bool)
    runs, k = [], 0
    while k < len(ok):
        if ok[k]:
            j = k
            while j < len(ok) and ok[j]:
                j += 1
            if j - k >= min_frames:
                runs.append((k, j))
            k = j
        else:
            k += 1
    out: list[Window] = []
    for seg, (a, b) in enumerate(runs):
        for w in plan_windows(t[a:b], window_s, step_s, min_frames):
            out.append(Window(len(out), w.lo + a, w.hi + a, w.t0_ns, w.t1_ns, seg))
    if not out:
        raise InputError(f"no stretch of at least {min_frames} trusted depth frames to build a fragment from",
                         field="frames")
    return out


def reference_pose(poses: np.ndarray) -> np.ndarray:
    """Fragment frame: world axes translated to the middle camera position (gravity stays y up)."""
    ref = np.eye(4)
    ref[:3, 3] = poses[len(poses) // 2][:3, 3]
    return ref


def build_fragment(cache_folder: str, window: Window, out_folder: str, cfg: FragmentConfig) -> Fragment:
    """Integrate one window into a TSDF and save its point cloud with normals (run in a worker)."""
    import open3d as o3d
    import open3d.core as o3c

    cache = FrameCache.load(Path(cache_folder))
    depth = cache.depth()
    poses = cache.poses[window.lo:window.hi]
    ref = reference_pose(poses)
    ref_inv = invert(ref)
    dev = o3c.Device("CPU:0")
    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight"), attr_dtypes=(o3c.float32, o3c.float32),
        attr_channels=((1), (1)), voxel_size=cfg.voxel_m, block_resolution=8,
        block_count=cfg.block_count, device=dev)
    for r in range(window.lo, window.hi):
        d = np.ascontiguousarray(depth[r], dtype=np.float32)
        img = o3d.t.geometry.Image(o3c.Tensor(d))
        k = o3c.Tensor(cache.intrinsics[r], o3c.float64)
        ext = o3c.Tensor(invert(ref_inv @ arkit_to_open3d(cache.poses[r])), o3c.float64)
        blocks = vbg.compute_unique_block_coordinates(img, k, ext, 1.0, cfg.max_depth_m, cfg.trunc_voxels)
        vbg.integrate(blocks, img, k, ext, 1.0, cfg.max_depth_m, cfg.trunc_voxels)
    depth.close()
    pcd = vbg.extract_point_cloud(weight_threshold=cfg.weight_threshold).to_legacy()
    pcd = pcd.voxel_down_sample(cfg.cloud_voxel_m)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * cfg.cloud_voxel_m, max_nn=30))
    out = Path(out_folder)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"fragment_{window.id:04d}.ply"
    tmp = out / f".fragment_{window.id:04d}.tmp.ply"
    o3d.io.write_point_cloud(str(tmp), pcd)
    tmp.replace(path)
    mid = window.lo + (window.hi - window.lo) // 2
    frag = Fragment(window.id, window, str(path), ref.tolist(), window.hi - window.lo, len(pcd.points),
                    int(cache.indices[mid]))
    (out / f"fragment_{window.id:04d}.json").write_text(json.dumps(_frag_json(frag)))
    return frag


def _frag_json(f: Fragment) -> dict:
    d = asdict(f)
    return d


def load_cloud(fragment: Fragment):
    """The fragment's Open3D point cloud (fragment frame)."""
    import open3d as o3d

    return o3d.io.read_point_cloud(fragment.cloud_path)


def track(cache: FrameCache, window: Window) -> np.ndarray:
    """The reported camera positions (K, 3) of one window, ARKit world frame."""
    return cache.poses[window.lo:window.hi, :3, 3]


def build_all(cache: FrameCache, windows: Iterable[Window], out: Path, cfg: FragmentConfig,
              runner: Any) -> list[Fragment]:
    """Build every window's fragment with ``runner.map`` (a process pool or Dask)."""
    ws = list(windows)
    args = [(str(cache.folder), w, str(out), cfg) for w in ws]
    return list(runner.map(build_fragment, args))
