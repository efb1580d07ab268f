"""A quick point cloud of a recording: confident depth back-projected with the recorded poses.

No drift correction (that is :mod:`dungeon.mapping.pipeline`); used by ``dungeon align --quick``
and as a fallback. Streams the depth file (never holds all frames) and keeps a voxel-averaged
cloud, so memory is bounded by the size of the site, not the length of the walk.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from dungeon.errors import InputError

#: ARKit camera axes -> OpenCV/Open3D camera axes (x right, y down, z forward).
ARKIT_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def backproject(depth: np.ndarray, k: np.ndarray, camera_to_world_arkit: np.ndarray,
                mask: np.ndarray | None = None, pixel_step: int = 1) -> np.ndarray:
    """Depth pixels (metres) to ARKit-frame world points (M, 3); the pose is ``T @ diag(1,-1,-1,1)``."""
    d = np.asarray(depth, np.float32)[::pixel_step, ::pixel_step]
    v, u = np.mgrid[0 : depth.shape[0] : pixel_step, 0 : depth.shape[1] : pixel_step]
    ok = np.isfinite(d) & (d > 0)
    if mask is not None:
        ok &= np.asarray(mask)[::pixel_step, ::pixel_step]
    z = d[ok].astype(float)
    cam = np.stack([(u[ok] - k[0, 2]) / k[0, 0] * z, (v[ok] - k[1, 2]) / k[1, 1] * z, z], axis=1)
    t = np.asarray(camera_to_world_arkit, float) @ ARKIT_TO_CV
    return cam @ t[:3, :3].T + t[:3, 3]


class VoxelAccumulator:
    """Running voxel-averaged cloud: points added in chunks, one mean point per occupied voxel."""

    _OFF = 1 << 20  # voxel indices within +-2^20 (52 km at 5 cm) pack into one int64 key

    def __init__(self, voxel: float) -> None:
        self.voxel = float(voxel)
        self.sums = np.zeros((0, 3))
        self.counts = np.zeros(0)
        self.keys = np.zeros(0, np.int64)
        self._pending: list[np.ndarray] = []
        self._n_pending = 0

    def add(self, pts: np.ndarray) -> None:
        """Queue points; they are merged every ~500k points."""
        if len(pts):
            self._pending.append(np.asarray(pts, float))
            self._n_pending += len(pts)
        if self._n_pending > 500_000:
            self._flush()

    def _key(self, p: np.ndarray) -> np.ndarray:
        ijk = np.floor(p / self.voxel).astype(np.int64) + self._OFF
        return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]

    def _flush(self) -> None:
        if not self._pending:
            return
        p = np.concatenate(self._pending)
        self._pending, self._n_pending = [], 0
        keys = np.concatenate([self.keys, self._key(p)])
        sums = np.concatenate([self.sums, p])
        counts = np.concatenate([self.counts, np.ones(len(p))])
        uk, inv = np.unique(keys, return_inverse=True)
        self.keys = uk
        self.sums = np.stack([np.bincount(inv, sums[:, i], len(uk)) for i in range(3)], axis=1)
        self.counts = np.bincount(inv, counts, len(uk))

    def points(self, min_count: int = 1) -> np.ndarray:
        """The voxel means (M, 3) of voxels holding at least ``min_count`` points."""
        self._flush()
        keep = self.counts >= min_count
        return self.sums[keep] / self.counts[keep, None]


def cloud_from_recording(
    rec: Any, stride: int = 10, voxel: float = 0.05, *, min_confidence: int = 2, max_depth: float = 5.0,
    pixel_step: int = 2, poses: np.ndarray | None = None, progress: Callable[[int], None] | None = None,
) -> np.ndarray:
    """ARKit-frame cloud (M, 3) of a MultiScan-like recording (``iter_frames``, ``camera_to_world``)."""
    if stride < 1 or voxel <= 0:
        raise InputError(f"need stride >= 1 and voxel > 0, got {stride}, {voxel}", field="stride")
    t = np.asarray(rec.camera_to_world if poses is None else poses, float)
    ks = getattr(rec, "intrinsics_depth_per_frame", None)
    k0 = np.asarray(rec.depth_intrinsics, float)
    acc = VoxelAccumulator(voxel)
    for i, depth, conf in rec.iter_frames(stride=stride):
        mask = np.isfinite(depth) & (depth > 0) & (depth <= max_depth)
        if conf is not None:
            mask &= conf >= min_confidence
        if mask.mean() < 0.1:  # MultiScan skips frames with < 10 % valid pixels
            continue
        k = k0 if ks is None else np.asarray(ks[i], float)
        acc.add(backproject(depth, k, t[i], mask, pixel_step))
        if progress:
            progress(stride)
    pts = acc.points()
    if len(pts) == 0:
        raise InputError("no confident depth in the recording: no cloud", path=getattr(rec, "folder", None))
    return pts


def write_ply(path: str | Path, points: np.ndarray) -> None:
    """Binary little-endian PLY with float32 x, y, z (atomic write)."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_bytes(ply_bytes(points))
    tmp.replace(p)


def ply_bytes(points: np.ndarray) -> bytes:
    """A binary PLY (float32 x, y, z) as bytes."""
    pts = np.ascontiguousarray(np.asarray(points, "<f4").reshape(-1, 3))
    head = ("ply\nformat binary_little_endian 1.0\n"
            f"element vertex {len(pts)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n")
    return head.encode() + pts.tobytes()


def read_ply(source: str | Path | bytes) -> np.ndarray:
    """x, y, z (M, 3) of a PLY file or bytes (Open3D reads whatever layout it has)."""
    import tempfile

    import open3d as o3d

    if isinstance(source, (bytes, bytearray)):
        with tempfile.NamedTemporaryFile(suffix=".ply") as fh:
            fh.write(source)
            fh.flush()
            pc = o3d.io.read_point_cloud(fh.name)
        path: Any = "<bytes>"
    else:
        path = Path(source)
        if not path.is_file():
            raise InputError("no such point cloud", path=path)
        pc = o3d.io.read_point_cloud(str(path))
    pts = np.asarray(pc.points).copy()
    if len(pts) == 0:
        raise InputError("point cloud is empty or not a PLY", path=path)
    return pts
