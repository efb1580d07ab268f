"""The one recording type every LiDAR app reader returns, and reading a folder of any of them.

A :class:`LidarRecording` is what ingest, ``dungeon map`` and alignment consume, whichever app
wrote it (MultiScan, 3D Scanner App, Stray Scanner): per-frame device-clock times, camera-to-world
poses in the recording's ARKit world frame **and ARKit camera axes** (x right, y up, z toward the
viewer), depth intrinsics at the depth resolution, and depth + confidence frames decoded lazily by
the app's reader (:meth:`LidarRecording.iter_frames`, metres and 0/1/2).

Clocks: ``uptime_ns`` is the device's own clock; ``times_ns`` is UTC when ``clock_info["method"]``
says how it was anchored, and seconds since the first frame when it is ``"unanchored"`` (an app
that records no date). :meth:`LidarRecording.with_start` places such a recording in time.
"""

from __future__ import annotations

import dataclasses
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from dungeon.errors import InputError, StageError, UnknownFormatError
from dungeon.types import Trajectory

#: registered formats that are LiDAR recordings (reader names in ``recordings.base.FORMATS``)
LIDAR_FORMATS = ("multiscan", "3dscannerapp", "strayscanner")

#: file names that mark each app's folder (used when no file's content matched, to name what is wrong)
LIDAR_FILE_NAMES = {"multiscan": ("*.jsonl",), "3dscannerapp": ("frame_*.json", "depth_*.png"),
                    "strayscanner": ("odometry.csv", "camera_matrix.csv")}

#: tolerance of the rigid-transform check of every reader's poses
RIGID_TOL = 2e-3
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def rigid_mask(m: np.ndarray) -> np.ndarray:
    """Per transform (N, 4, 4): finite, bottom row [0, 0, 0, 1], orthonormal rotation with det +1."""
    with np.errstate(invalid="ignore"):
        finite = np.all(np.isfinite(m.reshape(len(m), -1)), axis=1)
        mm = np.where(finite[:, None, None], m, 0.0)
        r = mm[:, :3, :3]
        orth = np.abs(np.einsum("nji,njk->nik", r, r) - np.eye(3)).max(axis=(1, 2)) <= RIGID_TOL
        det = np.abs(np.linalg.det(r) - 1) <= RIGID_TOL
        bottom = np.all(np.abs(mm[:, 3] - [0, 0, 0, 1]) <= RIGID_TOL, axis=1)
    return finite & orth & det & bottom


def check_rigid(m: np.ndarray, *, path: Path, line: int | None = None, field: str = "transform") -> None:
    """Raise InputError unless ``m`` is a finite rigid 4x4 transform (rotation + translation)."""
    if not np.all(np.isfinite(m)):
        raise InputError("transform has NaN or infinite values: expected 16 finite floats", path=path, line=line, field=field)
    if not np.allclose(m[3], [0, 0, 0, 1], atol=RIGID_TOL):
        raise InputError(f"transform bottom row is {m[3].round(4).tolist()}: expected [0, 0, 0, 1]", path=path,
                         line=line, field=field)
    r = m[:3, :3]
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    det = float(np.linalg.det(r))
    if err > RIGID_TOL or abs(det - 1) > RIGID_TOL:
        raise InputError(
            f"transform is not rigid (|R^T R - I| = {err:.3g}, det R = {det:.4f}): expected a rotation and a translation",
            path=path, line=line, field=field,
        )


def png_header(path: Path) -> tuple[int, int, int, int]:
    """(height, width, bit depth, colour type) from a PNG's IHDR; InputError if it is not a PNG."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(26)
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path=path) from None
    if len(head) < 26 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise InputError("not a PNG image (bad signature or header)", path=path)
    w, h = struct.unpack(">II", head[16:24])
    return h, w, head[24], head[25]


def read_png(path: Path, shape: tuple[int, int], dtype: type, what: str) -> np.ndarray:
    """A greyscale PNG frame as an (H, W) array of ``dtype``; InputError naming ``path`` if missing,
    undecodable or not of ``shape`` (H, W)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            arr = np.asarray(im)
    except FileNotFoundError:
        raise InputError(f"{what} file is missing: expected one a frame", path=path) from None
    except (OSError, UnidentifiedImageError, SyntaxError, ValueError) as exc:
        raise InputError(f"{what} image cannot be decoded ({exc})", path=path) from None
    if arr.shape != tuple(shape):
        raise InputError(f"{what} image is {arr.shape[1::-1]} (W, H): expected {shape[1]}x{shape[0]} like the "
                         "other frames", path=path)
    return arr.astype(dtype, copy=False)


def check_png_frames(depth: list[Path], confidence: list[Path], *, like: str) -> tuple[int, int]:
    """(H, W) of the first depth PNG; InputError naming any PNG of another size, or not 16-bit (depth)
    / 8-bit (confidence) greyscale, by reading only their headers. ``like``: the first's name in messages."""
    h0, w0, _, _ = png_header(depth[0])
    for paths, bits, what in ((depth, 16, "millimetres"), (confidence, 8, "confidence 0/1/2")):
        for path in paths:
            h, w, b, colour = png_header(path)
            if (h, w) != (h0, w0):
                raise InputError(f"image is {w}x{h}: expected {w0}x{h0} like {like}", path=path)
            if b != bits or colour != 0:
                raise InputError(f"PNG is {b}-bit colour type {colour}: expected {bits}-bit greyscale ({what})",
                                 path=path)
    return int(h0), int(w0)


def scale_intrinsics(k: np.ndarray, depth_shape: tuple[int, int], color_shape: tuple[int, int]) -> np.ndarray:
    """Colour-image intrinsics (..., 3, 3) scaled to the depth map: rows 0 and 1 by W_d/W_c and H_d/H_c."""
    out = np.array(k, dtype=np.float64, copy=True)
    out[..., 0, :] *= depth_shape[1] / color_shape[1]
    out[..., 1, :] *= depth_shape[0] / color_shape[0]
    return out


@dataclass
class LidarRecording:
    """One LiDAR walk from a scanner app: poses, times, intrinsics; depth frames stay on disk.

    Subclasses (one per app) implement :meth:`iter_frames` and :meth:`count_frames`.
    """

    id: str
    folder: Path
    app: str  # the reader's format name ("multiscan", "3dscannerapp", "strayscanner")
    device: str
    uptime_ns: np.ndarray  # (N,) int64 device clock
    times_ns: np.ndarray  # (N,) int64 UTC ns, or ns since the first frame when unanchored
    camera_to_world: np.ndarray  # (N, 4, 4) ARKit world frame, ARKit camera axes
    intrinsics_depth_per_frame: np.ndarray  # (N, 3, 3) at the depth resolution
    depth_shape: tuple[int, int]  # (H, W)
    clock_info: dict  # "method", "uncertainty_s", "first_frame_utc", ...
    source_path: Path  # the file holding the camera records (named in errors)
    warnings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.times_ns)

    @property
    def trajectory(self) -> Trajectory:
        """Camera positions and rotations in the recording's ARKit frame."""
        return Trajectory(
            times_ns=self.times_ns.copy(),
            positions=self.camera_to_world[:, :3, 3].copy(),
            rotations=self.camera_to_world[:, :3, :3].copy(),
            frame="arkit",
        )

    @property
    def depth_intrinsics(self) -> np.ndarray:
        """Median depth-image intrinsics (3x3) at the depth resolution."""
        return np.median(self.intrinsics_depth_per_frame, axis=0)

    @property
    def anchored(self) -> bool:
        """True when ``times_ns`` are UTC (the recording, or the caller, placed it in time)."""
        return self.clock_info.get("method") != "unanchored"

    @property
    def start_utc(self) -> float:
        """UTC seconds of the first frame (seconds since the first frame, i.e. 0, when unanchored)."""
        return float(self.times_ns[0]) * 1e-9

    @property
    def end_utc(self) -> float:
        """UTC seconds of the last frame."""
        return float(self.times_ns[-1]) * 1e-9

    @property
    def duration_s(self) -> float:
        """Seconds from the first frame to the last (device clock)."""
        return float(self.uptime_ns[-1] - self.uptime_ns[0]) * 1e-9

    @property
    def has_depth(self) -> bool:
        """Whether depth frames can be iterated."""
        return True

    def with_start(self, start_utc: float, *, method: str = "given_start", uncertainty_s: float = 0.0,
                   **info: Any) -> "LidarRecording":
        """A copy whose first frame is at ``start_utc`` (UTC seconds); device-clock spacing kept."""
        if not math.isfinite(start_utc):
            raise InputError(f"start time {start_utc!r} is not a finite number of UTC seconds", field="start")
        base = int(round(start_utc * 1e9))
        clock = {"method": method, "subsecond_offset_s": 0.0, "uncertainty_s": float(uncertainty_s),
                 "first_frame_utc": base * 1e-9, **info}
        times = (self.uptime_ns - self.uptime_ns[0]) + base
        return dataclasses.replace(self, times_ns=times.astype(np.int64), clock_info=clock)

    def iter_frames(self, stride: int = 1) -> Iterator[tuple[int, np.ndarray, np.ndarray | None]]:
        """(index, depth float32 (H, W) metres with 0 = no reading, confidence uint8 (H, W) or None)."""
        raise NotImplementedError

    def count_frames(self, progress: Any = None) -> dict:
        """Check every depth (and confidence) frame is there and whole: {"depth": n, "confidence": n}."""
        raise NotImplementedError


@dataclass
class PngFramesRecording(LidarRecording):
    """A LiDAR recording with one depth PNG (uint16 mm) and one confidence PNG (uint8) a frame.

    3D Scanner App and Stray Scanner export this way; subclasses name the files
    (:meth:`depth_path`, :meth:`confidence_path`) and say what an export without depth lacks.
    """

    frame_names: list[str] = field(default_factory=list)  # the number in each frame's file names, in order
    depth_files: bool = True
    confidence_files: bool = True
    color_shape: tuple[int, int] = (1440, 1920)  # (H, W) of the colour image the intrinsics are for

    #: the error when there are no depth files
    NO_DEPTH = "the recording has no depth maps"

    @property
    def has_depth(self) -> bool:
        """Whether the recording holds a depth PNG a frame."""
        return self.depth_files

    def depth_path(self, k: int) -> Path:
        """The depth PNG of frame ``k``."""
        raise NotImplementedError

    def confidence_path(self, k: int) -> Path:
        """The confidence PNG of frame ``k``."""
        raise NotImplementedError

    def iter_frames(self, stride: int = 1) -> Iterator[tuple[int, np.ndarray, np.ndarray | None]]:
        """(index, depth float32 metres (0 = no reading), confidence uint8 or None), read lazily."""
        if not self.depth_files:
            raise InputError(self.NO_DEPTH, path=self.folder)
        for k in range(0, len(self), max(1, int(stride))):
            d = read_png(self.depth_path(k), self.depth_shape, np.uint16, "depth").astype(np.float32) * 1e-3
            c = read_png(self.confidence_path(k), self.depth_shape, np.uint8, "confidence") if self.confidence_files else None
            yield k, d, c

    def count_frames(self, progress: Any = None) -> dict:
        """Decode every depth and confidence image once (sizes checked); counts by kind."""
        n = 0
        for n, _ in enumerate(self.iter_frames(), 1):
            if progress is not None:
                progress("depth", n)
        return {"depth": n, **({"confidence": n} if self.confidence_files else {})}


def guess_lidar_format(path: str | Path) -> str:
    """The LiDAR app format of ``path`` (by content), or an error listing the formats known."""
    from dungeon.recordings.base import FORMATS, get_reader

    p = Path(path)
    if not p.exists():
        raise InputError("no such file or folder", path=p)
    known = [f for f in LIDAR_FORMATS if f in FORMATS]
    for fmt in known:
        if get_reader(fmt).sniff(p):
            return fmt
    folder = p if p.is_dir() else p.parent
    for fmt in known:  # no content matched: the files' names still say which reader can tell what is wrong
        if any(next(folder.glob(pattern), None) is not None for pattern in LIDAR_FILE_NAMES.get(fmt, ())):
            return fmt
    raise UnknownFormatError(
        f"not a LiDAR recording this product reads: expected a folder written by one of {', '.join(known)} "
        "(MultiScan: <id>.jsonl + <id>.json; 3D Scanner App 'All Data' export: frame_NNNNN.json + "
        "depth_NNNNN.png; Stray Scanner: odometry.csv + camera_matrix.csv + depth/)", path=p)


def read_lidar(path: str | Path, fmt: str | None = None, **options: Any) -> LidarRecording:
    """Read a LiDAR recording of any app (``fmt`` guessed by content when None)."""
    from dungeon.recordings.base import get_reader

    fmt = fmt or guess_lidar_format(path)
    if fmt not in LIDAR_FORMATS:
        raise UnknownFormatError(f"format {fmt!r} is not a LiDAR recording: expected one of {', '.join(LIDAR_FORMATS)}",
                                 path=Path(path), field="format")
    rec = get_reader(fmt).read(Path(path), **options)
    if not isinstance(rec, LidarRecording):  # a reader that breaks the contract is our bug, said plainly
        raise StageError(f"reader {fmt!r} returned {type(rec).__name__}, not a LidarRecording")
    return rec
