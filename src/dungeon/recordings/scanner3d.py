"""3D Scanner App (App Store, iPhone/iPad Pro LiDAR) raw "All Data" export folders.

One file set a frame: ``frame_NNNNN.json`` (``cameraPoseARFrame``: 16 floats, a row-major 4x4
camera-to-world in the ARKit world frame and ARKit camera axes; ``intrinsics``: row-major 3x3 for
the colour image, 1920x1440; ``time``: seconds since the device booted), ``depth_NNNNN.png``
(uint16 millimetres, 256x192, 0 = no reading), ``conf_NNNNN.png`` (uint8 0/1/2), and one
``info.json`` (``numImages``, app version, title). See docs FORMATS.md section 2b.

Clock: ``time`` is not a date. When frames carry ``gpsTime`` (the UTC time of the phone's last
location fix, on the phone's own clock), the first frame is placed at the latest fix seen before
it (``clock_info["method"] = "gps_time"``, +-1 s: a fix precedes the frames that carry it);
otherwise the recording is unanchored until ingest gives it a start.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dungeon.errors import InputError
from dungeon.recordings.lidar import PngFramesRecording, check_png_frames, check_rigid, rigid_mask, scale_intrinsics

FRAME_RE = re.compile(r"^frame_(\d+)\.json$")
#: the colour image the intrinsics are given for, (H, W), when no frame_NNNNN.jpg says otherwise
COLOR_SHAPE = (1440, 1920)
#: a gpsTime fix is at most this old when a frame carries it (seconds; the anchor's uncertainty)
GPS_STALENESS_S = 1.0


def _name(kind: str, i: int, width: int) -> str:
    return f"{kind}_{i:0{width}d}"


@dataclass
class Scanner3dRecording(PngFramesRecording):
    """One 3D Scanner App export: depth_NNNNN.png and conf_NNNNN.png a frame, and its info.json."""

    info: dict = field(default_factory=dict)
    NO_DEPTH = "the export has no depth_NNNNN.png files (export 'All Data' from the app)"

    def depth_path(self, k: int) -> Path:
        """depth_NNNNN.png of frame ``k``."""
        return self.folder / f"depth_{self.frame_names[k]}.png"

    def confidence_path(self, k: int) -> Path:
        """conf_NNNNN.png of frame ``k``."""
        return self.folder / f"conf_{self.frame_names[k]}.png"


class Scanner3dReader:
    """Reader for a 3D Scanner App "All Data" export folder."""

    name = "3dscannerapp"

    def sniff(self, path: Path) -> bool:
        """A folder (or a file in it) whose first frame_NNNNN.json has a ``cameraPoseARFrame``."""
        p = Path(path)
        folder = p.parent if p.is_file() else p
        if not folder.is_dir():
            return False
        first = folder / "frame_00000.json"
        if not first.is_file():
            first = next((q for q in folder.glob("frame_*.json") if FRAME_RE.match(q.name)), None)
            if first is None:
                return False
        try:
            with open(first, "rb") as fh:
                head = fh.read(8192)
        except OSError:
            return False
        return b'"cameraPoseARFrame"' in head

    def read(self, path: Path, *, start_utc: float | None = None, **_: Any) -> Scanner3dRecording:
        """Parse info.json and every frame's JSON; check each frame's PNGs exist with the same size."""
        p = Path(path)
        if not p.exists():
            raise InputError("no such file or folder", path=p)
        folder = p.parent if p.is_file() else p
        frames = sorted((int(m.group(1)), m.group(1)) for q in folder.iterdir() if (m := FRAME_RE.match(q.name)))
        if not frames:
            raise InputError("no frame_NNNNN.json in the folder: expected a 3D Scanner App 'All Data' export",
                             path=folder)
        width = len(frames[0][1])
        for k, (i, _) in enumerate(frames):
            if i != k:
                raise InputError(f"{_name('frame', k, width)}.json is missing (frames {frames[0][0]}..{frames[-1][0]} "
                                 f"found, {len(frames)} files): expected frames numbered 0, 1, 2... without gaps",
                                 path=folder)
        names = [s for _, s in frames]
        info_path = folder / "info.json"
        info = _read_info(info_path, len(names)) if info_path.is_file() else {}
        warnings = [] if info else ["no info.json in the export (frame count not cross-checked)"]

        uptime, poses, intr, gps = _read_frames(folder, names)
        depth_shape, has_depth, has_conf = _check_images(folder, names)
        color_shape = _color_shape(folder, names)
        if not has_conf and has_depth:
            warnings.append("no conf_NNNNN.png files: depth is used without confidence")

        if start_utc is not None:
            clock = {"method": "given_start", "subsecond_offset_s": 0.0, "uncertainty_s": 0.0}
            base_ns = int(round(start_utc * 1e9))
        elif len(gps):
            offset = float(np.max(gps[:, 1] - gps[:, 0]))  # UTC = device time + offset, at least this
            base_ns = int(round((uptime[0] * 1e-9 + offset) * 1e9))
            clock = {"method": "gps_time", "subsecond_offset_s": 0.0, "uncertainty_s": GPS_STALENESS_S,
                     "gps_fixes": int(len(gps))}
            warnings.append(f"no wall clock in the frames: placed by the {len(gps)} location fixes' gpsTime "
                            f"(+-{GPS_STALENESS_S:g} s)")
        else:
            clock = {"method": "unanchored", "subsecond_offset_s": 0.0, "uncertainty_s": math.inf}
            base_ns = 0
            warnings.append("no wall clock in the frames: times are seconds since the first frame "
                            "(give the recording's start time to pair it with WiFi)")
        clock["first_frame_utc"] = base_ns * 1e-9
        clock["device_clock"] = "seconds since boot (frame_NNNNN.json time)"
        times = (uptime - uptime[0]) + base_ns
        return Scanner3dRecording(
            id=str(info.get("title") or folder.name), folder=folder, app=self.name,
            device=f"3D Scanner App {info.get('appVersionString', '')}".strip(), uptime_ns=uptime, times_ns=times,
            camera_to_world=poses, intrinsics_depth_per_frame=scale_intrinsics(intr, depth_shape, color_shape),
            depth_shape=depth_shape, clock_info=clock, source_path=folder / f"frame_{names[0]}.json",
            warnings=warnings, info=info, frame_names=names, depth_files=has_depth, confidence_files=has_conf,
            color_shape=color_shape,
        )


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc})", path=path) from None
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path=path) from None


def _read_info(path: Path, n: int) -> dict:
    info = _load_json(path)
    if not isinstance(info, dict):
        raise InputError("expected a JSON object", path=path)
    k = info.get("numImages")
    if k is not None and (not isinstance(k, int) or k != n):
        raise InputError(f"numImages is {k!r} but the folder has {n} frame_NNNNN.json: expected one frame file "
                         "per image (a partial copy?)", path=path, field="numImages")
    return info


def _numbers(rec: dict, key: str, n: int, path: Path) -> list[float]:
    v = rec.get(key)
    if not isinstance(v, list) or len(v) != n:
        raise InputError(f"expected a list of {n} numbers, got {str(v)[:60]}", path=path, field=key)
    try:
        out = [float(x) for x in v]
    except (TypeError, ValueError):
        raise InputError(f"expected {n} numbers", path=path, field=key) from None
    if not all(math.isfinite(x) for x in out):
        raise InputError(f"expected {n} finite numbers (NaN or infinity found)", path=path, field=key)
    return out


def _read_frames(folder: Path, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(uptime ns, camera-to-world (N, 4, 4), colour intrinsics (N, 3, 3), (time, gpsTime) pairs)."""
    times: list[float] = []
    poses: list[list[float]] = []
    intr: list[list[float]] = []
    gps: list[tuple[float, float]] = []
    for k, name in enumerate(names):
        path = folder / f"frame_{name}.json"
        rec = _load_json(path)
        if not isinstance(rec, dict):
            raise InputError("expected a JSON object", path=path)
        fi = rec.get("frame_index")
        if fi is not None and fi != k:
            raise InputError(f"frame_index is {fi!r}: expected {k} (the file's number)", path=path, field="frame_index")
        t = rec.get("time")
        if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t):
            raise InputError(f"expected seconds since boot, got {t!r}", path=path, field="time")
        if times and t <= times[-1]:
            raise InputError(f"time goes backwards ({t} s after {times[-1]} s): expected increasing times",
                             path=path, field="time")
        times.append(float(t))
        poses.append(_numbers(rec, "cameraPoseARFrame", 16, path))
        intr.append(_numbers(rec, "intrinsics", 9, path))
        g = rec.get("gpsTime")
        if isinstance(g, (int, float)) and not isinstance(g, bool) and math.isfinite(g) and g > 1e9:
            gps.append((float(t), float(g)))
    m = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)  # row-major: rows as written
    bad = ~rigid_mask(m)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        check_rigid(m[k], path=folder / f"frame_{names[k]}.json", field="cameraPoseARFrame")
    k3 = np.asarray(intr, dtype=np.float64).reshape(-1, 3, 3)
    if np.any(k3[:, 0, 0] <= 0) or np.any(k3[:, 1, 1] <= 0):
        k = int(np.flatnonzero((k3[:, 0, 0] <= 0) | (k3[:, 1, 1] <= 0))[0])
        raise InputError("focal lengths must be positive: expected [fx, 0, cx, 0, fy, cy, 0, 0, 1]",
                         path=folder / f"frame_{names[k]}.json", field="intrinsics")
    uptime = np.round(np.asarray(times) * 1e9).astype(np.int64)
    return uptime, m, k3, np.asarray(gps, dtype=np.float64).reshape(-1, 2)


def _check_images(folder: Path, names: list[str]) -> tuple[tuple[int, int], bool, bool]:
    """The depth shape; whether depth / confidence PNGs exist (all of them, or none)."""
    kinds = {}
    for kind, bits in (("depth", 16), ("conf", 8)):
        present = [(folder / f"{kind}_{n}.png").is_file() for n in names]
        if any(present) and not all(present):
            k = present.index(False)
            raise InputError(f"{kind}_{names[k]}.png is missing ({sum(present)} of {len(names)} frames have one): "
                             "expected one a frame", path=folder)
        kinds[kind] = (all(present), bits)
    if not kinds["depth"][0]:
        if kinds["conf"][0]:
            raise InputError("conf_NNNNN.png files but no depth_NNNNN.png: expected both", path=folder)
        return (192, 256), False, False
    conf = [folder / f"conf_{n}.png" for n in names] if kinds["conf"][0] else []
    shape = check_png_frames([folder / f"depth_{n}.png" for n in names], conf, like=f"depth_{names[0]}.png")
    return shape, True, kinds["conf"][0]


def _color_shape(folder: Path, names: list[str]) -> tuple[int, int]:
    """(H, W) of the colour image the intrinsics belong to: a frame_NNNNN.jpg's size, else 1920x1440."""
    jpg = next((folder / f"frame_{n}.jpg" for n in names if (folder / f"frame_{n}.jpg").is_file()), None)
    if jpg is None:
        return COLOR_SHAPE
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(jpg) as im:
            w, h = im.size
    except (OSError, UnidentifiedImageError) as exc:
        raise InputError(f"colour image cannot be read ({exc})", path=jpg) from None
    return h, w
