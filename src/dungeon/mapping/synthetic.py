"""A small synthetic LiDAR walk (ring corridor, drifting poses) for tests and benchmarks.

It has the same duck-typed surface as a MultiScan recording (``times_ns``, ``camera_to_world``,
``depth_intrinsics``, ``depth_shape``, ``iter_frames``) and raycasts depth frames on demand, so
nothing is ever held for the whole walk. The reported poses drift; ``true_camera_to_world``
holds the truth. Coordinates are ARKit's (metres, y up).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import numpy as np


def _box(o3d, lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = o3d.geometry.TriangleMesh.create_box(*(hi - lo))
    m.translate(lo)
    return m


def ring_corridor_mesh(width: float = 40.0, depth: float = 30.0, corridor: float = 3.0,
                       height: float = 3.0, seed: int = 3):
    """Open3D mesh of a rectangular ring corridor (x-z plane, y up) with irregular wall features."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    t = 0.2
    parts = [
        _box(o3d, (-1, -t, -1), (width + 1, 0, depth + 1)),  # floor
        _box(o3d, (-1, height, -1), (width + 1, height + t, depth + 1)),  # ceiling
        _box(o3d, (-t, 0, -t), (0, height, depth + t)),
        _box(o3d, (width, 0, -t), (width + t, height, depth + t)),
        _box(o3d, (-t, 0, -t), (width + t, height, 0)),
        _box(o3d, (-t, 0, depth), (width + t, height, depth + t)),
        _box(o3d, (corridor, 0, corridor), (width - corridor, height, depth - corridor)),  # core
    ]
    # irregular pillars / cabinets along the walls make positions along a corridor observable
    for x0, x1, z0, z1, axis in [
        (0, width, 0, corridor, "x"), (0, width, depth - corridor, depth, "x"),
        (0, corridor, 0, depth, "z"), (width - corridor, width, 0, depth, "z"),
    ]:
        pos = corridor + rng.uniform(0, 3)
        end = (x1 if axis == "x" else z1) - corridor
        while pos < end:
            size = rng.uniform(0.3, 1.0)
            thick = rng.uniform(0.25, 0.6)
            tall = rng.uniform(0.8, height)
            side = rng.integers(2)
            if axis == "x":
                zz = (z0, z0 + thick) if side == 0 else (z1 - thick, z1)
                parts.append(_box(o3d, (pos, 0, zz[0]), (pos + size, tall, zz[1])))
            else:
                xx = (x0, x0 + thick) if side == 0 else (x1 - thick, x1)
                parts.append(_box(o3d, (xx[0], 0, pos), (xx[1], tall, pos + size)))
            pos += size + rng.uniform(1.5, 5.0)
    mesh = parts[0]
    for p in parts[1:]:
        mesh += p
    return mesh


def _yaw(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _look(forward: np.ndarray, pitch: float) -> np.ndarray:
    """ARKit camera rotation (columns x right, y up, z backward) looking along ``forward``."""
    f = forward / np.linalg.norm(forward)
    f = np.array([f[0] * np.cos(pitch), np.sin(pitch), f[2] * np.cos(pitch)])
    z = -f
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


@dataclass
class SyntheticWalk:
    """A drifting walk round the ring corridor with raycast depth frames (see module doc)."""

    seconds: float = 120.0
    fps: float = 10.0
    speed: float = 1.0
    yaw_drift_deg_per_min: float = 1.5
    scale_drift: float = 0.015
    width: float = 40.0
    depth: float = 30.0
    corridor: float = 3.0
    seed: int = 3
    start_ns: int = 1_700_000_000_000_000_000
    max_range: float = 5.0
    depth_shape: tuple[int, int] = (192, 256)
    times_ns: np.ndarray = field(init=False)
    camera_to_world: np.ndarray = field(init=False)
    true_camera_to_world: np.ndarray = field(init=False)
    depth_intrinsics: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        n = int(self.seconds * self.fps)
        t = np.arange(n) / self.fps
        self.times_ns = self.start_ns + (t * 1e9).astype(np.int64)
        h, w = self.depth_shape
        f = 212.0 * w / 256.0
        self.depth_intrinsics = np.array([[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1.0]])
        c = self.corridor / 2
        loop = np.array([[c, c], [self.width - c, c], [self.width - c, self.depth - c],
                         [c, self.depth - c], [c, c]])
        seg = np.linalg.norm(np.diff(loop, axis=0), axis=1)
        per = seg.sum()
        s = (t * self.speed) % per
        cum = np.concatenate([[0], np.cumsum(seg)])
        k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, 3)
        a = (s - cum[k]) / seg[k]
        xz = loop[k] + (loop[k + 1] - loop[k]) * a[:, None]
        lateral = 0.25 * np.sin(t * 0.37) + 0.1 * np.sin(t * 1.3)
        d = loop[k + 1] - loop[k]
        d /= np.linalg.norm(d, axis=1)[:, None]
        normal = np.stack([-d[:, 1], d[:, 0]], axis=1)
        xz = xz + normal * lateral[:, None]
        # heading: smoothed direction of travel, plus a slow look-around
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        kern = np.ones(int(self.fps * 2) | 1)
        kern /= kern.sum()
        pad = len(kern) // 2
        heading = np.convolve(np.pad(heading, pad, mode="edge"), kern, mode="valid")
        heading = heading + 0.35 * np.sin(t * 0.5)
        y = 1.4 + 0.02 * np.sin(t * 2 * np.pi * 1.8)
        true = np.tile(np.eye(4), (n, 1, 1))
        for i in range(n):
            fwd = np.array([np.cos(heading[i]), 0.0, np.sin(heading[i])])
            true[i, :3, :3] = _look(fwd, np.radians(-12.0))
            true[i, :3, 3] = [xz[i, 0], y[i], xz[i, 1]]
        self.true_camera_to_world = true
        # reported poses: odometry increments with a growing heading error and a scale error
        rate = np.radians(self.yaw_drift_deg_per_min) / 60.0
        err = rate * t + np.cumsum(rng.normal(0, np.radians(0.02), n))
        rep = true.copy()
        for i in range(1, n):
            step = true[i, :3, 3] - true[i - 1, :3, 3]
            rep[i, :3, 3] = rep[i - 1, :3, 3] + _yaw(err[i]) @ step * (1 + self.scale_drift)
            rep[i, :3, :3] = _yaw(err[i]) @ true[i, :3, :3]
        self.camera_to_world = rep
        self._scene = None

    def __len__(self) -> int:
        return len(self.times_ns)

    def mesh(self):
        """The Open3D triangle mesh of the building."""
        return ring_corridor_mesh(self.width, self.depth, self.corridor, seed=self.seed)

    def _raycaster(self):
        if self._scene is None:
            import open3d as o3d

            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(self.mesh()))
            h, w = self.depth_shape
            v, u = np.mgrid[0:h, 0:w]
            k = self.depth_intrinsics
            dirs = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u, float)], -1)
            self._scene = (scene, dirs.reshape(-1, 3))
        return self._scene

    def render(self, i: int) -> np.ndarray:
        """True z-depth frame i (metres; 0 where nothing within range)."""
        import open3d as o3d

        from dungeon.mapping.camera import arkit_to_open3d

        scene, dirs = self._raycaster()
        t = arkit_to_open3d(self.true_camera_to_world[i])
        d = dirs @ t[:3, :3].T
        o = np.broadcast_to(t[:3, 3], d.shape)
        rays = o3d.core.Tensor(np.concatenate([o, d], 1).astype(np.float32))
        hit = scene.cast_rays(rays)["t_hit"].numpy()  # along unnormalized dirs = z-depth
        hit[~np.isfinite(hit) | (hit > self.max_range)] = 0.0
        return hit.reshape(self.depth_shape).astype(np.float32)

    def iter_frames(self, stride: int = 1) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
        """(index, depth metres, confidence) every ``stride`` frames; confidence 2, 1 near range end."""
        for i in range(0, len(self), stride):
            d = self.render(i)
            conf = np.where(d > 0.8 * self.max_range, 1, 2).astype(np.uint8)
            conf[d == 0] = 0
            yield i, d, conf
