"""MultiScan (iPad/iPhone LiDAR app) recording folders: metadata, camera records, depth streams.

A recording folder holds ``<id>.json`` (metadata), ``<id>.jsonl`` (one camera record a frame),
``<id>.depth.zlib`` and ``<id>.confidence.zlib`` (one raw DEFLATE stream each over all frames).
Camera times are device-uptime nanoseconds; they are anchored to UTC with ``timestamp_unix``
(whole seconds, truncated) using the seconds at which it ticks over, or else with the start time
in the recording id.
"""

from __future__ import annotations

import json
import math
import re
import zlib
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from dungeon.errors import InputError
from dungeon.recordings.base import iter_json_lines
from dungeon.recordings.lidar import LidarRecording, check_rigid, rigid_mask, scale_intrinsics

RECORDING_ID_RE = re.compile(r"^(\d{8}T\d{6})([+-]\d{4})_([0-9A-Fa-f-]+)$")
DEFAULT_DEPTH_SHAPE = (192, 256)
DEFAULT_COLOR_SHAPE = (1440, 1920)
CHUNK = 1 << 20

try:  # ISA-L's inflate gives the same bytes about twice as fast as zlib's (isal is a dependency)
    from isal import isal_zlib as _inflate
except ImportError:  # pragma: no cover - plain zlib decodes the same streams
    _inflate = zlib


def parse_recording_id(rec_id: str) -> tuple[float, str] | None:
    """(UTC start seconds, device UUID) from an id like 20231206T222514-0500_<uuid>, else None."""
    m = RECORDING_ID_RE.match(rec_id)
    if not m:
        return None
    start = datetime.strptime(m.group(1) + m.group(2), "%Y%m%dT%H%M%S%z")
    return start.timestamp(), m.group(3)


def estimate_subsecond(uptime_ns: np.ndarray, unix_s: np.ndarray) -> dict:
    """Sub-second anchoring from the truncated wall-clock seconds: offset c with unix = uptime + c.

    Each record gives ``unix_s <= uptime + c < unix_s + 1``; intersecting these intervals over all
    records pins c to within the spacing of the frames around the tick-overs.
    """
    u = (uptime_ns - uptime_ns[0]).astype(np.float64) * 1e-9  # relative, keeps float precision
    lo_all = unix_s.astype(np.float64) - unix_s[0] - u
    hi_all = lo_all + 1.0
    lo, hi = float(lo_all.max()), float(hi_all.min())
    inconsistent = 0
    if lo > hi:  # jitter in when records were built: drop the worst 1 % on each side
        lo, hi = float(np.quantile(lo_all, 0.99)), float(np.quantile(hi_all, 0.01))
        inconsistent = int(np.sum(lo_all > hi) + np.sum(hi_all < lo))
        if lo > hi:
            lo, hi = hi, lo
    c = 0.5 * (lo + hi)
    ticks = int(np.count_nonzero(np.diff(unix_s) > 0))
    return {
        "method": "timestamp_unix_ticks",
        "subsecond_offset_s": c,  # seconds to add to (first.timestamp_unix + uptime delta)
        "uncertainty_s": 0.5 * (hi - lo),
        "ticks": ticks,
        "inconsistent_records": inconsistent,
    }


@dataclass
class MultiScanRecording(LidarRecording):
    """One MultiScan recording: a :class:`LidarRecording` plus its metadata and raw DEFLATE streams."""

    metadata: dict = field(default_factory=dict)
    intrinsics_color_per_frame: np.ndarray | None = None
    color_shape: tuple[int, int] = DEFAULT_COLOR_SHAPE
    depth_path: Path | None = None
    confidence_path: Path | None = None
    depth_scale: float = 1.0
    euler_angles: np.ndarray | None = None

    @property
    def jsonl_path(self) -> Path:
        """The camera records (``<id>.jsonl``)."""
        return self.source_path

    @property
    def has_depth(self) -> bool:
        """Whether the folder holds ``<id>.depth.zlib``."""
        return self.depth_path is not None

    def _stream(self, path: Path, frame_bytes: int, what: str) -> Iterator[bytes]:
        """Frames of one raw DEFLATE stream, decoded incrementally; raises on a partial frame."""
        d = _inflate.decompressobj(-zlib.MAX_WBITS)
        buf = bytearray()
        n = 0
        with open(path, "rb") as fh:
            while True:
                chunk = fh.read(CHUNK)
                if not chunk:
                    break
                try:
                    buf += d.decompress(chunk)
                except (zlib.error, _inflate.error) as exc:
                    raise InputError(f"{what} stream is not raw DEFLATE data ({exc})", path=path) from None
                while len(buf) >= frame_bytes:
                    yield bytes(buf[:frame_bytes])
                    del buf[:frame_bytes]
                    n += 1
                if d.eof:
                    break
            buf += d.flush()
        while len(buf) >= frame_bytes:
            yield bytes(buf[:frame_bytes])
            del buf[:frame_bytes]
            n += 1
        if not d.eof:
            raise InputError(f"{what} stream is truncated after {n} whole frames (DEFLATE stream did not end)", path=path)
        if buf:
            raise InputError(
                f"{what} stream is not a whole number of frames: {n} frames of {frame_bytes} bytes and "
                f"{len(buf)} bytes left over",
                path=path,
            )

    def iter_frames(self, stride: int = 1) -> Iterator[tuple[int, np.ndarray, np.ndarray | None]]:
        """(index, depth float32 (H, W) metres, confidence uint8 (H, W) or None), decoded lazily."""
        if self.depth_path is None:
            raise InputError("recording has no depth stream (<id>.depth.zlib)", path=self.folder)
        h, w = self.depth_shape
        depth = self._stream(self.depth_path, h * w * 2, "depth")
        conf = self._stream(self.confidence_path, h * w, "confidence") if self.confidence_path else None
        for i, raw in enumerate(depth):
            c_raw = next(conf, None) if conf is not None else None
            if conf is not None and c_raw is None:
                raise InputError(f"confidence stream ends before depth frame {i}", path=self.confidence_path)
            if i >= len(self):
                raise InputError(
                    f"depth stream has more frames than the {len(self)} camera records", path=self.depth_path
                )
            if i % stride:
                continue
            d = np.frombuffer(raw, dtype="<f2").reshape(h, w).astype(np.float32)
            if self.depth_scale != 1.0:
                d *= self.depth_scale
            c = None if c_raw is None else np.frombuffer(c_raw, dtype=np.uint8).reshape(h, w)
            yield i, d, c

    def count_frames(self, progress: Any = None) -> dict:
        """Decode both streams once and check them against the camera records (frame counts)."""
        h, w = self.depth_shape
        out = {}
        for what, path, nbytes in (("depth", self.depth_path, h * w * 2), ("confidence", self.confidence_path, h * w)):
            if path is None:
                continue
            n = 0
            for _ in self._stream(path, nbytes, what):
                n += 1
                if progress is not None:
                    progress(what, n)
            if n != len(self):
                raise InputError(
                    f"{what} stream has {n} frames but there are {len(self)} camera records: expected one frame a record",
                    path=path,
                )
            out[what] = n
        return out


class MultiScanReader:
    """Reader for a MultiScan recording folder (or a ``.jsonl`` with ``metadata=`` json)."""

    name = "multiscan"

    def sniff(self, path: Path) -> bool:
        """A folder holding exactly one ``.jsonl`` with a ``.json`` beside it, or a camera ``.jsonl``."""
        p = Path(path)
        if p.is_dir():
            jsonls = list(p.glob("*.jsonl"))
            return len(jsonls) == 1 and self.sniff(jsonls[0])
        if p.suffix == ".jsonl" and p.is_file():
            with open(p, "rb") as fh:
                head = fh.read(4096)
            return b'"transform"' in head and b'"timestamp"' in head
        return False

    def _locate(self, path: Path, metadata: str | Path | None) -> tuple[str, Path, Path, Path | None, Path | None, Path | None]:
        p = Path(path)
        if not p.exists():
            raise InputError("no such file or folder", path=p)
        if p.is_dir():
            jsonls = sorted(q for q in p.glob("*.jsonl"))
            if not jsonls:
                raise InputError("no <id>.jsonl camera file in the MultiScan folder", path=p)
            if len(jsonls) > 1:
                raise InputError(f"{len(jsonls)} .jsonl files in the folder: expected one recording", path=p)
            jsonl = jsonls[0]
            folder = p
        else:
            jsonl, folder = p, p.parent
        rid = jsonl.name[: -len(".jsonl")]
        meta = Path(metadata) if metadata else folder / f"{rid}.json"
        depth = folder / f"{rid}.depth.zlib"
        conf = folder / f"{rid}.confidence.zlib"
        return rid, folder, jsonl, meta if meta.exists() else None, depth if depth.exists() else None, conf if conf.exists() else None

    def read(
        self,
        path: Path,
        *,
        metadata: str | Path | None = None,
        start_utc: float | None = None,
        require_depth: bool = False,
        **_: Any,
    ) -> MultiScanRecording:
        """Parse the metadata and camera records; depth frames stay on disk until iterated."""
        rid, folder, jsonl, meta_path, depth_path, conf_path = self._locate(Path(path), metadata)
        meta = _read_metadata(meta_path) if meta_path else {}
        if require_depth and depth_path is None:
            raise InputError(f"no {rid}.depth.zlib in the recording folder", path=folder)
        streams = {s.get("id"): s for s in meta.get("streams", []) if isinstance(s, dict)}
        depth_shape = _shape(streams.get("depth_back_1"), DEFAULT_DEPTH_SHAPE, meta_path)
        color_shape = _shape(streams.get("color_back_1"), DEFAULT_COLOR_SHAPE, meta_path)
        unit = meta.get("depth_unit", "m")
        scales = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}
        if unit not in scales:
            raise InputError(f"depth_unit {unit!r}: expected 'm' (or 'mm', 'cm')", path=meta_path, field="depth_unit")

        uptime, unix, transforms, intr, euler = _read_camera_records(jsonl)
        n = len(uptime)
        warnings: list[str] = []
        parsed = parse_recording_id(rid)
        if unix is not None:
            clock = estimate_subsecond(uptime, unix)
            base_ns = int(unix[0]) * 1_000_000_000 + int(round(clock["subsecond_offset_s"] * 1e9))
        elif start_utc is not None:
            clock = {"method": "given_start", "subsecond_offset_s": 0.0, "uncertainty_s": 0.0}
            base_ns = int(round(start_utc * 1e9))
        elif parsed is not None:
            clock = {"method": "recording_id", "subsecond_offset_s": 0.0, "uncertainty_s": 1.0}
            base_ns = int(round(parsed[0] * 1e9))
            warnings.append("no timestamp_unix in the camera records: anchored to the start time in the recording id (+-1 s)")
        else:
            clock = {"method": "unanchored", "subsecond_offset_s": 0.0, "uncertainty_s": math.inf}
            base_ns = 0
            warnings.append("no timestamp_unix and no recording id: times are seconds since the first frame")
        times = (uptime - uptime[0]) + base_ns
        clock["first_frame_utc"] = base_ns * 1e-9
        intr_depth = scale_intrinsics(intr, depth_shape, color_shape)
        dev = meta.get("device") or {}
        device = " ".join(str(v) for v in (dev.get("type"), dev.get("id")) if v) or (parsed[1] if parsed else "")
        for sid, s in streams.items():
            k = s.get("number_of_frames")
            if sid in ("camera_info_color_back_1",) and isinstance(k, int) and k != n:
                warnings.append(f"metadata says {k} camera records, the .jsonl has {n}")
        return MultiScanRecording(
            id=rid, folder=folder, app=self.name, metadata=meta, device=device, uptime_ns=uptime, times_ns=times,
            camera_to_world=transforms, intrinsics_color_per_frame=intr, intrinsics_depth_per_frame=intr_depth,
            depth_shape=depth_shape, color_shape=color_shape, clock_info=clock, source_path=jsonl,
            depth_path=depth_path, confidence_path=conf_path, depth_scale=scales[unit], euler_angles=euler,
            warnings=warnings,
        )


def _read_metadata(path: Path) -> dict:
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"metadata is not valid JSON ({exc})", path=path) from None
    if not isinstance(meta, dict):
        raise InputError("metadata must be a JSON object", path=path)
    return meta


def _shape(stream: dict | None, default: tuple[int, int], path: Path | None) -> tuple[int, int]:
    if not stream or stream.get("resolution") is None:
        return default
    res = stream["resolution"]
    if not (isinstance(res, list) and len(res) == 2 and all(isinstance(v, int) and v > 0 for v in res)):
        raise InputError(f"stream resolution {res!r}: expected [height, width]", path=path, field="resolution")
    return int(res[0]), int(res[1])


def _floats(rec: dict, key: str, n: int, path: Path, line: int) -> list[float]:
    v = rec.get(key)
    if not isinstance(v, list) or len(v) != n:
        raise InputError(f"expected a list of {n} numbers, got {str(v)[:60]}", path=path, line=line, field=key)
    try:
        return [float(x) for x in v]
    except (TypeError, ValueError):
        raise InputError(f"expected {n} numbers", path=path, line=line, field=key) from None


def _read_camera_records(path: Path) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray, np.ndarray | None]:
    uptime: list[int] = []
    unix: list[int] = []
    tf: list[list[float]] = []
    intr: list[list[float]] = []
    euler: list[list[float]] = []
    lines: list[int] = []
    for lineno, rec in iter_json_lines(path):
        if not isinstance(rec, dict):
            raise InputError("expected a JSON object a line", path=path, line=lineno)
        ts = rec.get("timestamp")
        if not isinstance(ts, int) or isinstance(ts, bool) or ts < 0:
            raise InputError(f"expected an integer uptime in ns, got {ts!r}", path=path, line=lineno, field="timestamp")
        if uptime and ts <= uptime[-1]:
            raise InputError(
                f"time goes backwards ({ts} after {uptime[-1]} ns): expected increasing timestamps",
                path=path, line=lineno, field="timestamp",
            )
        tu = rec.get("timestamp_unix")
        if tu is not None:
            if not isinstance(tu, (int, float)) or isinstance(tu, bool) or not math.isfinite(tu):
                raise InputError(f"expected whole epoch seconds, got {tu!r}", path=path, line=lineno, field="timestamp_unix")
            if unix and tu < unix[-1]:
                raise InputError(
                    f"wall clock goes backwards ({tu} after {unix[-1]})", path=path, line=lineno, field="timestamp_unix"
                )
            unix.append(int(tu))
        elif unix:
            raise InputError("timestamp_unix missing here but present on earlier lines", path=path, line=lineno, field="timestamp_unix")
        t = _floats(rec, "transform", 16, path, lineno)
        lines.append(lineno)
        k = _floats(rec, "intrinsics", 9, path, lineno)
        if not all(math.isfinite(x) for x in k):
            raise InputError("intrinsics must be finite", path=path, line=lineno, field="intrinsics")
        uptime.append(ts)
        tf.append(t)
        intr.append(k)
        e = rec.get("euler_angles")
        if isinstance(e, list) and len(e) == 3:
            euler.append([float(x) for x in e])
    if not uptime:
        raise InputError("no camera records (empty .jsonl)", path=path)
    if unix and len(unix) != len(uptime):
        raise InputError("timestamp_unix present on some lines only", path=path, field="timestamp_unix")
    transforms = np.asarray(tf, dtype=np.float64).reshape(-1, 4, 4).transpose(0, 2, 1).copy()  # column-major
    bad = ~rigid_mask(transforms)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        check_rigid(transforms[i], path=path, line=lines[i])
    k = np.asarray(intr, dtype=np.float64).reshape(-1, 3, 3).transpose(0, 2, 1).copy()
    return (
        np.asarray(uptime, dtype=np.int64),
        np.asarray(unix, dtype=np.int64) if unix else None,
        transforms,
        k,
        np.asarray(euler) if len(euler) == len(uptime) else None,
    )
