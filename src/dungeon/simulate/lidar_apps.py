"""Writers for the App Store LiDAR apps' exports (FORMATS.md 2b): 3D Scanner App and Stray Scanner.

Both take the same walk as :func:`dungeon.simulate.writers.write_multiscan` (device-uptime times,
ARKit camera-to-world poses as reported, true building-frame poses to render depth from) and
render depth and confidence with the same :class:`~dungeon.simulate.writers.DepthRenderer`.
Neither app records WiFi or a wall-clock date, so neither writer does.

* :func:`write_3dscannerapp`: a 3D Scanner App "All Data" export, as the real 1.9.7 sample in
  ``../shared/data/lidar_3dscannerapp/``: ``frame_NNNNN.json`` per frame (``cameraPoseARFrame``
  16 floats, row-major camera-to-world in ARKit camera axes; ``intrinsics`` row-major 3x3 of the
  1920x1440 image; ``time`` seconds since the device booted; ``frame_index``,
  ``projectionMatrix``, ``motionQuality``, ``averageVelocity``, ``averageAngularVelocity``,
  ``exposureDuration``, ``cameraGrain``), ``depth_NNNNN.png`` (uint16 millimetres, 256x192),
  ``conf_NNNNN.png`` (uint8 0/1/2) and ``info.json`` (``numImages``, ``title``,
  ``lastCameraPose`` as m11..m44 with mCR = row R, column C). The indoor walk has no GPS fix, so
  no ``gpsTime`` (the real sample has one on its first frame). The JPEG frames are not written.
* :func:`write_strayscanner`: a Stray Scanner dataset folder (the app's ``docs/format.md``,
  strayrobots/scanner): ``odometry.csv`` (header ``timestamp, frame, x, y, z, qx, qy, qz, qw, fx,
  fy, cx, cy, distortion_center_x, distortion_center_y``; ``timestamp`` = ARKit frame time,
  seconds since boot; position = the ARKit camera position; the quaternion is ARKit's camera
  rotation turned 180 degrees about its x axis, as the app's ``OdometryEncoder`` does, i.e. camera
  axes x right, y down, z forward), ``camera_matrix.csv`` (3x3 colour intrinsics, ``, ``-separated
  rows), ``imu.csv`` (``timestamp, a_x, a_y, a_z, alpha_x, alpha_y, alpha_z``: m/s^2 with gravity,
  rad/s, in the camera's ARKit axes, 50 Hz), ``depth/NNNNNN.png`` (uint16 mm, 256x192) and
  ``confidence/NNNNNN.png`` (uint8 0/1/2). ``rgb.mp4`` is not written; the distortion columns
  are empty (the app leaves them empty when the device gives no calibration).

Frames are numbered in the order they were stored (dropped ARKit frames leave gaps in the times,
not in the numbers), as both apps do. Every folder is written under ``<name>.part`` and renamed
when complete.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from dungeon.simulate.writers import COLOR_K, DepthRenderer

#: the LiDAR apps `dungeon simulate --lidar-app` writes
LIDAR_APPS = ("multiscan", "3dscannerapp", "strayscanner")
STRAY_HEADER = ("timestamp, frame, x, y, z, qx, qy, qz, qw, fx, fy, cx, cy, distortion_center_x, "
                "distortion_center_y")
STRAY_IMU_HEADER = "timestamp, a_x, a_y, a_z, alpha_x, alpha_y, alpha_z"
COLOR_W, COLOR_H = 1920, 1440
FLIP_YZ = np.diag([1.0, -1.0, -1.0])  # ARKit camera axes <-> OpenCV camera axes (180 deg about x)
G = 9.80665


def rendered_frames(
    building, rng: np.random.Generator, pos_b: np.ndarray, rot_b: np.ndarray, *, batch: int = 32, stride: int = 2,
    progress: Callable[[int], None] | None = None,
) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """(index, depth uint16 mm (H, W), confidence uint8 (H, W)) for each pose, rendered in batches."""
    renderer = DepthRenderer(building, rng, stride=stride)
    for s in range(0, len(pos_b), batch):
        depth, conf = renderer.render(pos_b[s : s + batch], rot_b[s : s + batch])
        mm = np.clip(np.rint(depth.astype(np.float32) * 1000.0), 0, 65535).astype(np.uint16)
        for k in range(len(depth)):
            yield s + k, mm[k], conf[k]
        if progress:
            progress(len(depth))


def _png(path: Path, image: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(image).save(path, format="PNG", compress_level=1)


def _finish(tmp: Path, folder: Path) -> Path:
    if folder.exists():
        shutil.rmtree(folder)
    os.replace(tmp, folder)
    return folder


def _start(parent: Path, name: str) -> tuple[Path, Path]:
    folder, tmp = parent / name, parent / (name + ".part")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    return folder, tmp


def projection_matrix(K: np.ndarray, width: int = COLOR_W, height: int = COLOR_H) -> np.ndarray:
    """ARKit's projection matrix (4x4) of intrinsics ``K`` for a ``width`` x ``height`` image (near 1 mm)."""
    return np.array([
        [2 * K[0, 0] / width, 0.0, 1 - 2 * K[0, 2] / width, 0.0],
        [0.0, 2 * K[1, 1] / height, 2 * K[1, 2] / height - 1, 0.0],
        [0.0, 0.0, -0.9999997615814209, -0.00099999981466680765],
        [0.0, 0.0, -1.0, 0.0],
    ])


def _speeds(t: np.ndarray, c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Speed (m/s) and angular speed (rad/s) between consecutive poses (0 at the first)."""
    from scipy.spatial.transform import Rotation

    v, w = np.zeros(len(t)), np.zeros(len(t))
    if len(t) > 1:
        dt = np.maximum(np.diff(t), 1e-6)
        v[1:] = np.linalg.norm(np.diff(c2w[:, :3, 3], axis=0), axis=1) / dt
        rel = np.einsum("nji,njk->nik", c2w[:-1, :3, :3], c2w[1:, :3, :3])
        w[1:] = Rotation.from_matrix(rel).magnitude() / dt
    return v, w


def write_3dscannerapp(
    parent: Path, name: str, uptime_ns: np.ndarray, reported_c2w: np.ndarray, pos_b: np.ndarray, rot_b: np.ndarray,
    building, rng: np.random.Generator, fps: float, *, batch: int = 32, stride: int = 2,
    progress: Callable[[int], None] | None = None, arkit: dict | None = None,
) -> Path:
    """Write a 3D Scanner App "All Data" export ``parent/<name>/`` (frame json, depth and conf PNGs, info.json)."""
    folder, tmp = _start(parent, name)
    t = np.asarray(uptime_ns, dtype=np.int64) / 1e9
    K = COLOR_K
    proj = projection_matrix(K).reshape(-1).tolist()
    speed, turn = _speeds(t, reported_c2w)
    for i, depth, conf in rendered_frames(building, rng, pos_b, rot_b, batch=batch, stride=stride, progress=progress):
        rec = {
            "cameraGrain": 0,
            "intrinsics": [float(v) for v in K.reshape(-1)],
            "exposureDuration": 0.01666666753590107,
            "averageAngularVelocity": float(turn[i]),
            "time": float(t[i]),
            "cameraPoseARFrame": [float(v) for v in reported_c2w[i].reshape(-1)],
            "frame_index": i,
            "projectionMatrix": proj,
            "averageVelocity": float(speed[i]),
            "motionQuality": float(np.clip(1.0 - 0.1 * turn[i], 0.0, 1.0)),
        }
        (tmp / f"frame_{i:05d}.json").write_text(json.dumps(rec, indent=2))
        _png(tmp / f"depth_{i:05d}.png", depth)
        _png(tmp / f"conf_{i:05d}.png", conf)
    last = reported_c2w[-1]
    info = {
        "numImages": int(len(t)), "appVersionString": "1.9.7", "appBuildString": "1", "title": name,
        "captureMode": 3, "captureResolution": -1, "projectVersion": 1, "numVertices": 0, "numFaces": 0,
        "lastCameraPose": {f"m{c + 1}{r + 1}": float(last[r, c]) for r in range(4) for c in range(4)},
        "transformToWorldMap": {f"m{c + 1}{r + 1}": float(r == c) for r in range(4) for c in range(4)},
        "simulator": {"generator": "dungeon.simulate", "jpg_written": False, "fps": fps, "arkit": arkit or {},
                      "note": "colour frames (frame_NNNNN.jpg) omitted; one depth and confidence map a frame"},
    }
    (tmp / "info.json").write_text(json.dumps(info, indent=2))
    return _finish(tmp, folder)


def _stray_imu(t: np.ndarray, pos_b: np.ndarray, rot_b: np.ndarray, rng: np.random.Generator,
               rate_hz: float = 50.0) -> np.ndarray:
    """IMU rows (timestamp, a_x, a_y, a_z, alpha_x, alpha_y, alpha_z) from the true motion (camera axes)."""
    from scipy.spatial.transform import Rotation, Slerp

    if len(t) < 3:
        return np.zeros((0, 7))
    ts = np.arange(t[0], t[-1], 1.0 / rate_hz)
    p = np.stack([np.interp(ts, t, pos_b[:, k]) for k in range(3)], 1)
    R = Slerp(t, Rotation.from_matrix(rot_b))(ts)
    dt = 1.0 / rate_hz
    acc = np.gradient(np.gradient(p, dt, axis=0), dt, axis=0)
    acc[:, 2] += G  # specific force: what an accelerometer at rest reads is +g up
    Rm = R.as_matrix()
    f_cam = np.einsum("nji,nj->ni", Rm, acc)  # R^T f
    rel = (R[:-1].inv() * R[1:]).as_rotvec() / dt
    gyro = np.vstack([rel, rel[-1:]])
    f_cam += rng.normal(0.0, 0.05, f_cam.shape)
    gyro += rng.normal(0.0, 0.01, gyro.shape)
    return np.column_stack([ts, f_cam, gyro])


def write_strayscanner(
    parent: Path, name: str, uptime_ns: np.ndarray, reported_c2w: np.ndarray, pos_b: np.ndarray, rot_b: np.ndarray,
    building, rng: np.random.Generator, fps: float, *, batch: int = 32, stride: int = 2,
    progress: Callable[[int], None] | None = None, imu_rng: np.random.Generator | None = None,
) -> Path:
    """Write a Stray Scanner dataset ``parent/<name>/`` (odometry, camera matrix, IMU, depth and confidence PNGs)."""
    from scipy.spatial.transform import Rotation

    folder, tmp = _start(parent, name)
    (tmp / "depth").mkdir()
    (tmp / "confidence").mkdir()
    t = np.asarray(uptime_ns, dtype=np.int64) / 1e9
    K = COLOR_K
    q = Rotation.from_matrix(reported_c2w[:, :3, :3] @ FLIP_YZ).as_quat()  # x y z w
    lines = [STRAY_HEADER]
    for i in range(len(t)):
        x, y, z = (float(v) for v in reported_c2w[i, :3, 3])
        lines.append(", ".join([repr(float(t[i])), f"{i:06d}", repr(x), repr(y), repr(z),
                                *(repr(float(v)) for v in q[i]),
                                *(repr(float(v)) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])), "", ""]))
    (tmp / "odometry.csv").write_text("\n".join(lines) + "\n")
    (tmp / "camera_matrix.csv").write_text("\n".join(", ".join(repr(float(v)) for v in row) for row in K))
    imu = _stray_imu(t, pos_b, rot_b, imu_rng if imu_rng is not None else np.random.default_rng(0))
    (tmp / "imu.csv").write_text("\n".join([STRAY_IMU_HEADER, *(", ".join(repr(float(v)) for v in row)
                                                                for row in imu)]) + "\n")
    for i, depth, conf in rendered_frames(building, rng, pos_b, rot_b, batch=batch, stride=stride, progress=progress):
        _png(tmp / "depth" / f"{i:06d}.png", depth)
        _png(tmp / "confidence" / f"{i:06d}.png", conf)
    return _finish(tmp, folder)

