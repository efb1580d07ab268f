"""Stray Scanner (App Store, iPhone/iPad Pro LiDAR) dataset folders.

The layout is the app's own documentation (``docs/format.md`` in strayrobots/scanner) and its
encoders: a folder named by a random hash holding

- ``odometry.csv``: header ``timestamp, frame, x, y, z, qx, qy, qz, qw`` (newer versions add
  ``fx, fy, cx, cy, distortion_center_x, distortion_center_y``), one row a stored frame;
  ``timestamp`` is ARKit's frame time (seconds since the device booted: not a date), ``frame``
  the six-digit number of the frame's depth and confidence files, ``x y z`` the ARKit camera
  position (metres, world y up), ``qx..qw`` ARKit's camera rotation turned 180 degrees about the
  camera x axis (``q_WA * q_AC`` in the app's ``OdometryEncoder``: OpenCV camera axes, x right,
  y down, z forward). The reader turns it back to ARKit camera axes;
- ``camera_matrix.csv``: the 3x3 colour-image intrinsics (of the last frame), ``, ``-separated;
  per-frame ``fx fy cx cy`` columns take precedence when present;
- ``depth/NNNNNN.png``: uint16 millimetres, 256x192 on LiDAR devices (0 = no reading);
  ``confidence/NNNNNN.png``: uint8 0/1/2;
- ``imu.csv`` (``timestamp, a_x, a_y, a_z, alpha_x, alpha_y, alpha_z``) and ``rgb.mp4``: not needed
  for mapping (``rgb.mp4`` is not read; the intrinsics are taken to be for 1920x1440, ARKit's
  LiDAR video format).

Nothing in the folder is a wall-clock time, so a recording is ``"unanchored"`` until it is given
a start (``start_utc=`` or :meth:`~dungeon.recordings.lidar.LidarRecording.with_start`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dungeon.errors import InputError
from dungeon.recordings.lidar import PngFramesRecording, check_png_frames, check_rigid, rigid_mask, scale_intrinsics

REQUIRED = ("timestamp", "frame", "x", "y", "z", "qx", "qy", "qz", "qw")
INTRINSIC_COLUMNS = ("fx", "fy", "cx", "cy")
COLOR_SHAPE = (1440, 1920)
FRAME_RE = re.compile(r"^\d{6}$")
#: |q| may differ from 1 by this much (the app writes float32 quaternions)
QUAT_TOL = 1e-3
FLIP_YZ = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes <-> ARKit camera axes


@dataclass
class StrayScannerRecording(PngFramesRecording):
    """One Stray Scanner dataset: ``depth/NNNNNN.png`` and ``confidence/NNNNNN.png`` a frame."""

    NO_DEPTH = "depth/ is empty: the dataset was recorded without LiDAR depth (the app's 'no depth' mode)"

    def depth_path(self, k: int) -> Path:
        """depth/NNNNNN.png of frame ``k``."""
        return self.folder / "depth" / f"{self.frame_names[k]}.png"

    def confidence_path(self, k: int) -> Path:
        """confidence/NNNNNN.png of frame ``k``."""
        return self.folder / "confidence" / f"{self.frame_names[k]}.png"


class StrayScannerReader:
    """Reader for a Stray Scanner dataset folder (or its ``odometry.csv``)."""

    name = "strayscanner"

    def sniff(self, path: Path) -> bool:
        """A folder (or its odometry.csv) whose odometry.csv header starts ``timestamp, frame, x, y, z, qx``."""
        p = Path(path)
        folder = p.parent if p.is_file() else p
        odo = folder / "odometry.csv"
        if not odo.is_file():
            return False
        try:
            with open(odo, "rb") as fh:
                head = fh.readline(4096).decode("utf-8", "replace")
        except OSError:
            return False
        return [c.strip() for c in head.split(",")][:6] == list(REQUIRED[:6])

    def read(self, path: Path, *, start_utc: float | None = None, **_: Any) -> StrayScannerRecording:
        """Parse odometry.csv and the camera matrix; check every frame's PNGs exist with one size."""
        p = Path(path)
        if not p.exists():
            raise InputError("no such file or folder", path=p)
        folder = p.parent if p.is_file() else p
        odo = folder / "odometry.csv"
        if not odo.is_file():
            raise InputError("no odometry.csv in the folder: expected a Stray Scanner dataset", path=folder)
        uptime, names, poses, intr = _read_odometry(odo)
        warnings: list[str] = []
        if intr is None:
            k = _read_camera_matrix(folder / "camera_matrix.csv")
            intr = np.repeat(k[None], len(names), axis=0)
        depth_shape, has_depth, has_conf = _check_images(folder, names)
        if has_depth and not has_conf:
            warnings.append("confidence/ is empty: depth is used without confidence")
        if start_utc is not None:
            clock = {"method": "given_start", "subsecond_offset_s": 0.0, "uncertainty_s": 0.0}
            base_ns = int(round(start_utc * 1e9))
        else:
            clock = {"method": "unanchored", "subsecond_offset_s": 0.0, "uncertainty_s": math.inf}
            base_ns = 0  # the app records no wall clock: times count from the first frame
        clock["first_frame_utc"] = base_ns * 1e-9
        clock["device_clock"] = "seconds since boot (odometry.csv timestamp)"
        return StrayScannerRecording(
            id=folder.name, folder=folder, app=self.name, device="Stray Scanner", uptime_ns=uptime,
            times_ns=(uptime - uptime[0]) + base_ns, camera_to_world=poses,
            intrinsics_depth_per_frame=scale_intrinsics(intr, depth_shape, COLOR_SHAPE), depth_shape=depth_shape,
            clock_info=clock, source_path=odo, warnings=warnings, frame_names=names, depth_files=has_depth,
            confidence_files=has_conf,
        )


def _read_odometry(path: Path) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray | None]:
    """(uptime ns, frame names, camera-to-world (N, 4, 4) in ARKit camera axes, colour intrinsics or None)."""
    from scipy.spatial.transform import Rotation

    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError("not UTF-8 text", path=path) from None
    lines = text.splitlines()
    header = [c.strip() for c in lines[0].split(",")] if lines else []
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise InputError(f"header lacks {', '.join(missing)}: expected '{', '.join(REQUIRED)}' (then optionally "
                         f"{', '.join(INTRINSIC_COLUMNS)}, ...)", path=path, line=1)
    col = {c: header.index(c) for c in header}
    has_k = all(c in col for c in INTRINSIC_COLUMNS)
    times: list[float] = []
    names: list[str] = []
    vals: list[list[float]] = []
    rows: list[int] = []
    numeric = ("timestamp", "x", "y", "z", "qx", "qy", "qz", "qw") + (INTRINSIC_COLUMNS if has_k else ())
    for lineno, line in enumerate(lines[1:], 2):
        if not line.strip():
            continue
        cells = [c.strip() for c in line.split(",")]
        if len(cells) != len(header):
            raise InputError(f"{len(cells)} fields: expected {len(header)} like the header (a truncated file?)",
                             path=path, line=lineno)
        try:
            v = {c: float(cells[col[c]]) for c in numeric}
        except ValueError:
            bad = next(c for c in numeric if not _is_float(cells[col[c]]))
            raise InputError(f"{cells[col[bad]]!r} is not a number", path=path, line=lineno, field=bad) from None
        if not all(math.isfinite(x) for x in v.values()):
            bad = next(c for c in numeric if not math.isfinite(v[c]))
            hint = " (the app's 'low-res depth' mode records no poses: record with LiDAR)" if bad in REQUIRED else ""
            raise InputError(f"{bad} is {cells[col[bad]]}: expected a finite number{hint}", path=path, line=lineno,
                             field=bad)
        frame = cells[col["frame"]]
        if not FRAME_RE.match(frame):
            raise InputError(f"frame {frame!r}: expected a six-digit frame number like 000005", path=path,
                             line=lineno, field="frame")
        if names and int(frame) <= int(names[-1]):
            raise InputError(f"frame {frame} after {names[-1]}: expected increasing frame numbers", path=path,
                             line=lineno, field="frame")
        if times and v["timestamp"] <= times[-1]:
            raise InputError(f"time goes backwards ({v['timestamp']} s after {times[-1]} s): expected increasing "
                             "timestamps", path=path, line=lineno, field="timestamp")
        q = np.array([v["qx"], v["qy"], v["qz"], v["qw"]])
        if abs(float(np.linalg.norm(q)) - 1.0) > QUAT_TOL:
            raise InputError(f"quaternion (qx, qy, qz, qw) has norm {np.linalg.norm(q):.4f}: expected a unit "
                             "quaternion (a rotation)", path=path, line=lineno, field="qw")
        times.append(v["timestamp"])
        names.append(frame)
        vals.append([v[c] for c in numeric[1:]])
        rows.append(lineno)
    if not names:
        raise InputError("no frames (only a header)", path=path)
    a = np.asarray(vals, dtype=np.float64)
    m = np.tile(np.eye(4), (len(a), 1, 1))
    m[:, :3, :3] = Rotation.from_quat(a[:, 3:7]).as_matrix() @ FLIP_YZ
    m[:, :3, 3] = a[:, :3]
    bad = ~rigid_mask(m)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        check_rigid(m[k], path=path, line=rows[k], field="qw")
    intr = None
    if has_k:
        fx, fy, cx, cy = a[:, 7], a[:, 8], a[:, 9], a[:, 10]
        if np.any(fx <= 0) or np.any(fy <= 0):
            k = int(np.flatnonzero((fx <= 0) | (fy <= 0))[0])
            raise InputError("focal lengths fx, fy must be positive", path=path, line=rows[k], field="fx")
        intr = np.zeros((len(a), 3, 3))
        intr[:, 0, 0], intr[:, 1, 1], intr[:, 0, 2], intr[:, 1, 2], intr[:, 2, 2] = fx, fy, cx, cy, 1.0
    uptime = np.round(np.asarray(times) * 1e9).astype(np.int64)
    return uptime, names, m, intr


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _read_camera_matrix(path: Path) -> np.ndarray:
    """The 3x3 colour intrinsics of camera_matrix.csv."""
    if not path.is_file():
        raise InputError("no camera_matrix.csv and no fx, fy, cx, cy columns in odometry.csv: expected the "
                         "camera intrinsics in one of them", path=path)
    rows = [r for r in path.read_text(encoding="utf-8", errors="replace").splitlines() if r.strip()]
    try:
        k = np.array([[float(c) for c in r.split(",")] for r in rows], dtype=np.float64)
    except ValueError:
        raise InputError("expected 3 rows of 3 numbers separated by commas", path=path) from None
    if k.shape != (3, 3) or not np.all(np.isfinite(k)):
        raise InputError(f"matrix is {k.shape[0]}x{k.shape[1] if k.ndim == 2 else '?'}: expected 3 rows of 3 finite "
                         "numbers (fx, 0, cx / 0, fy, cy / 0, 0, 1)", path=path)
    if k[0, 0] <= 0 or k[1, 1] <= 0 or not np.allclose(k[2], [0, 0, 1]):
        raise InputError("not an intrinsic matrix: expected fx, fy > 0 and a last row 0, 0, 1", path=path)
    return k


def _check_images(folder: Path, names: list[str]) -> tuple[tuple[int, int], bool, bool]:
    """The depth shape; whether depth/ and confidence/ hold a PNG for every frame (or none at all)."""
    present = {}
    for sub in ("depth", "confidence"):
        d = folder / sub
        files = {q.stem for q in d.glob("*.png")} if d.is_dir() else set()
        if not files:
            present[sub] = False
            continue
        want = set(names)
        lost = sorted(want - files)
        if lost:
            raise InputError(f"{sub}/{lost[0]}.png is missing ({len(lost)} of {len(names)} frames in odometry.csv "
                             f"have no {sub} image): expected one a frame", path=d)
        extra = sorted(files - want)
        if extra:
            raise InputError(f"{sub}/{extra[0]}.png has no row in odometry.csv ({len(files)} images, {len(names)} "
                             "rows): expected one image a frame (a partial copy?)", path=d)
        present[sub] = True
    if not present["depth"]:
        if present["confidence"]:
            raise InputError("confidence/ has images but depth/ is empty: expected both", path=folder / "depth")
        return (192, 256), False, False
    conf = [folder / "confidence" / f"{n}.png" for n in names] if present["confidence"] else []
    shape = check_png_frames([folder / "depth" / f"{n}.png" for n in names], conf, like=f"depth/{names[0]}.png")
    return shape, True, present["confidence"]
