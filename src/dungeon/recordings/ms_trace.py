"""Microsoft Indoor Location Competition 2020 path traces (``.txt`` / ``.txt.gz``).

Tab-separated ``<unix ms>\\t<TYPE>\\t...`` rows after ``#`` header lines. A WiFi scan is the group
of ``TYPE_WIFI`` rows sharing one timestamp; ``TYPE_WAYPOINT`` rows are sparse ground truth (floor
image metres). IMU rows are parsed on demand (``trace.imu``) so fingerprint imports stay fast.
"""

from __future__ import annotations

import gzip
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from dungeon.errors import InputError
from dungeon.recordings.wifi_csv import BSSID_RE
from dungeon.types import FingerprintTable, Reading, Scan

IMU_TYPES = (
    "TYPE_ACCELEROMETER", "TYPE_GYROSCOPE", "TYPE_MAGNETIC_FIELD", "TYPE_ROTATION_VECTOR",
    "TYPE_ACCELEROMETER_UNCALIBRATED", "TYPE_GYROSCOPE_UNCALIBRATED", "TYPE_MAGNETIC_FIELD_UNCALIBRATED",
)


def _open_text(path: Path):
    if path.name.endswith(".gz"):
        return gzip.open(path, "rt", encoding="utf-8", errors="replace", newline="")
    return open(path, "r", encoding="utf-8", errors="replace", newline="")


def _line(text: str, pos: int) -> int:
    """The line number of offset ``pos`` (computed only when an error needs it)."""
    return text.count("\n", 0, pos) + 1


def _read_all(path: Path) -> str:
    try:
        if path.name.endswith(".gz"):
            with gzip.open(path, "rb") as fh:
                data = fh.read()
        else:
            data = path.read_bytes()
    except (EOFError, gzip.BadGzipFile, zlib.error) as exc:
        raise InputError(f"cannot read the gzip stream ({exc}): truncated or not gzip", path=path) from None
    return data.decode("utf-8", errors="replace")


def _typed_lines(text: str, markers: tuple[str, ...]) -> list[tuple[int, str]]:
    """(offset, line) of every line holding one of ``markers``, in file order."""
    out = []
    for m in markers:
        i = text.find(m)
        while i >= 0:
            a = text.rfind("\n", 0, i) + 1
            b = text.find("\n", i)
            if b < 0:
                b = len(text)
            out.append((a, text[a:b]))
            i = text.find(m, b)
    out.sort(key=lambda x: x[0])
    return out


def _lines(path: Path) -> Iterator[tuple[int, str]]:
    try:
        with _open_text(path) as fh:
            yield from enumerate(fh, 1)
    except (EOFError, gzip.BadGzipFile, OSError) as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise InputError(f"cannot read the gzip stream ({exc}): truncated or not gzip", path=path) from None


@dataclass
class MsTrace:
    """One walked path: header fields, WiFi scans, waypoints, and IMU rows on demand."""

    name: str
    path: Path
    start_ms: int
    end_ms: int | None
    header: dict[str, str]
    scans: list[Scan]  # time in UTC s; Reading.last_seen UTC s
    waypoint_times_ms: np.ndarray  # (K,) int64
    waypoints_xy: np.ndarray  # (K, 2)
    freqs: dict[str, int] = field(default_factory=dict)
    _imu: dict[str, tuple[np.ndarray, np.ndarray]] | None = field(default=None, repr=False)

    @property
    def waypoints(self) -> tuple[np.ndarray, np.ndarray]:
        """(times ms, xy metres) of the ground-truth waypoints."""
        return self.waypoint_times_ms, self.waypoints_xy

    @property
    def imu(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """IMU rows by type: (times ms (M,), values (M, k)); parsed from the file on first use."""
        if self._imu is None:
            rows: dict[str, tuple[list[int], list[list[float]]]] = {}
            for _, text in _lines(self.path):
                if text.startswith("#"):
                    continue
                parts = text.rstrip("\r\n").split("\t")
                if len(parts) > 2 and parts[1] in IMU_TYPES:
                    try:
                        vals = [float(v) for v in parts[2:]]
                        t = int(parts[0])
                    except ValueError:
                        continue
                    ts, vs = rows.setdefault(parts[1], ([], []))
                    ts.append(t)
                    vs.append(vals)
            out = {}
            for k, (ts, vs) in rows.items():
                width = min(len(v) for v in vs)
                out[k] = (np.asarray(ts, dtype=np.int64), np.asarray([v[:width] for v in vs], dtype=float))
            self._imu = out
        return self._imu

    def positions_at(self, times_ms: np.ndarray) -> np.ndarray:
        """Waypoints interpolated linearly in time (NaN outside the first..last waypoint)."""
        t = np.asarray(times_ms, dtype=float)
        wt = self.waypoint_times_ms.astype(float)
        out = np.full((len(t), 2), np.nan)
        if len(wt) == 0:
            return out
        inside = (t >= wt[0]) & (t <= wt[-1])
        for k in range(2):
            out[inside, k] = np.interp(t[inside], wt, self.waypoints_xy[:, k])
        return out


def parse_trace(path: Path) -> MsTrace:
    """Parse one trace file, validating the rows used for fingerprints."""
    p = Path(path)
    header: dict[str, str] = {}
    scans: list[Scan] = []
    wp_t: list[int] = []
    wp_xy: list[tuple[float, float]] = []
    freqs: dict[str, int] = {}
    cur_t: int | None = None
    cur: list[Reading] = []
    first_t: int | None = None
    n_lines = 0

    def flush() -> None:
        if cur:
            scans.append(Scan(time=cur_t / 1000.0, readings=tuple(cur), device=header.get("Model", "")))

    text_all = _read_all(p)
    n_lines = 0 if not text_all else text_all.count("\n") + (0 if text_all.endswith("\n") else 1)
    for line in text_all[:8000].split("\n"):
        if not line.startswith("#"):
            break
        for item in line[1:].strip().split("\t"):
            if ":" in item:
                k, v = item.split(":", 1)
                header[k.strip()] = v.strip()
    good_bssid: dict[str, str] = {}
    for pos, text in _typed_lines(text_all, ("\tTYPE_WIFI\t", "\tTYPE_WAYPOINT\t")):
        if text.startswith("#"):
            continue
        parts = text.rstrip("\r").split("\t")
        try:
            t = int(parts[0])
        except ValueError:
            raise InputError(f"{parts[0]!r}: expected unix milliseconds", path=p, line=_line(text_all, pos), field="time") from None
        if first_t is None:
            first_t = t
        if parts[1] == "TYPE_WAYPOINT":
            if len(parts) < 4:
                raise InputError("expected TYPE_WAYPOINT x y", path=p, line=_line(text_all, pos))
            try:
                x, y = float(parts[2]), float(parts[3])
            except ValueError:
                raise InputError(f"{parts[2:4]}: expected metres", path=p, line=_line(text_all, pos), field="waypoint") from None
            if not (math.isfinite(x) and math.isfinite(y)):
                raise InputError("expected finite waypoint coordinates", path=p, line=_line(text_all, pos), field="waypoint")
            wp_t.append(t)
            wp_xy.append((x, y))
            continue
        # TYPE_WIFI ssid bssid rssi freq [lastseen]: the SSID may hold tabs, so count from the right
        if len(parts) < 6:
            raise InputError(f"TYPE_WIFI row has {len(parts)} fields: expected ssid bssid rssi freq lastseen", path=p, line=_line(text_all, pos))
        if len(parts) == 7:
            ssid, bssid, rssi_s, freq_s, seen_s = parts[2], parts[3], parts[4], parts[5], parts[6]
        elif len(parts) > 7:  # tabs in the SSID
            bssid, rssi_s, freq_s, seen_s = parts[-4:]
            ssid = "\t".join(parts[2:-4])
        else:
            ssid, bssid, rssi_s, freq_s, seen_s = parts[2], parts[3], parts[4], parts[5], ""
        b_low = good_bssid.get(bssid)
        if b_low is None:
            if not BSSID_RE.match(bssid):
                raise InputError(f"{bssid!r}: expected a BSSID like aa:bb:cc:dd:ee:ff", path=p, line=_line(text_all, pos), field="bssid")
            b_low = good_bssid[bssid] = bssid.lower()
        try:
            rssi = float(rssi_s)
        except ValueError:
            raise InputError(f"{rssi_s!r}: expected dBm", path=p, line=_line(text_all, pos), field="rssi") from None
        if not -120 <= rssi <= 0:
            raise InputError(f"{rssi_s} dBm outside [-120, 0]", path=p, line=_line(text_all, pos), field="rssi")
        freq = int(freq_s) if freq_s.isdigit() else None
        seen = int(seen_s) / 1000.0 if seen_s.isdigit() else None
        if cur_t is not None and t != cur_t:
            if t < cur_t:
                raise InputError("time goes backwards between WiFi scans", path=p, line=_line(text_all, pos), field="time")
            flush()
            cur = []
        cur_t = t
        cur.append(Reading(b_low, rssi, ssid, freq, seen))
        if freq is not None:
            freqs[b_low] = freq
    flush()
    for line in text_all[-400:].split("\n"):
        if line.startswith("#") and "endTime:" in line:
            header["endTime"] = line.split("endTime:", 1)[1].strip()
    if n_lines == 0:
        raise InputError("empty trace file", path=p)
    start = int(header["startTime"]) if header.get("startTime", "").isdigit() else (first_t or 0)
    end = int(header["endTime"]) if header.get("endTime", "").isdigit() else None
    order = np.argsort(np.asarray(wp_t, dtype=np.int64), kind="stable")
    name = p.name.split(".")[0]
    return MsTrace(
        name=name, path=p, start_ms=start, end_ms=end, header=header, scans=scans,
        waypoint_times_ms=np.asarray(wp_t, dtype=np.int64)[order],
        waypoints_xy=np.asarray(wp_xy, dtype=float).reshape(-1, 2)[order], freqs=freqs,
    )


@dataclass
class MsTraceSet:
    """The traces of one floor (or one file), in start-time order."""

    path: Path
    traces: list[MsTrace]
    floor_info: dict | None = None

    @property
    def freqs(self) -> dict[str, int]:
        """BSSID -> MHz over all traces."""
        out: dict[str, int] = {}
        for t in self.traces:
            out.update(t.freqs)
        return out

    def sources(self) -> list[Path]:
        """The trace files read."""
        return [t.path for t in self.traces]

    def to_fingerprints(self, *, fresh_within_s: float | None = 2.0, floor: int = -1, **_: Any) -> FingerprintTable:
        """Every scan with a waypoint-interpolated position; only readings last seen within the window."""
        rows: list[dict[str, float]] = []
        pos: list[np.ndarray] = []
        times: list[float] = []
        surveys: list[int] = []
        devices: list[str] = []
        ssids: dict[str, str] = {}
        dropped = {"outside_waypoints": 0, "no_fresh_reading": 0}
        for k, tr in enumerate(self.traces):
            if not tr.scans:
                continue
            st = np.array([s.time for s in tr.scans]) * 1000.0
            xy = tr.positions_at(st)
            for s, p in zip(tr.scans, xy):
                if not np.isfinite(p[0]):
                    dropped["outside_waypoints"] += 1
                    continue
                d = {}
                for r in s.readings:
                    if fresh_within_s is not None and r.last_seen is not None and s.time - r.last_seen > fresh_within_s:
                        continue
                    d[r.bssid] = r.rssi
                    if r.ssid:
                        ssids[r.bssid] = r.ssid
                if not d:
                    dropped["no_fresh_reading"] += 1
                    continue
                rows.append(d)
                pos.append(p)
                times.append(s.time)
                surveys.append(k)
                devices.append(s.device)
        bssids = sorted({b for d in rows for b in d})
        col = {b: j for j, b in enumerate(bssids)}
        rssi = np.full((len(rows), len(bssids)), np.nan, dtype=np.float32)
        for i, d in enumerate(rows):
            for b, v in d.items():
                rssi[i, col[b]] = v
        n = len(rows)
        positions = np.zeros((n, 3))
        if n:
            positions[:, :2] = np.asarray(pos)
        return FingerprintTable(
            bssids=bssids, rssi=rssi, positions=positions,
            floors=np.full(n, floor, dtype=np.int64), buildings=np.full(n, -1, dtype=np.int64),
            times=np.asarray(times, dtype=float), ids=np.arange(n, dtype=np.int64),
            survey_ids=np.asarray(surveys, dtype=np.int64), devices=devices, ssids=ssids,
            meta={"trace_names": [t.name for t in self.traces], "dropped": dropped, "fresh_within_s": fresh_within_s},
        )


class MsTraceReader:
    """Reader for MS Indoor 2020 traces: one file, or a floor folder with ``path_data_files/``."""

    name = "ms-trace"

    def sniff(self, path: Path) -> bool:
        """A .txt/.txt.gz trace or a folder holding ``path_data_files``."""
        p = Path(path)
        if p.is_dir():
            return (p / "path_data_files").is_dir()
        return p.is_file() and (p.name.endswith(".txt.gz") or p.name.endswith(".txt"))

    def files(self, path: Path) -> list[Path]:
        """The trace files under ``path``."""
        p = Path(path)
        if p.is_dir():
            d = p / "path_data_files" if (p / "path_data_files").is_dir() else p
            files = sorted(q for q in d.iterdir() if q.name.endswith(".txt") or q.name.endswith(".txt.gz"))
            if not files:
                raise InputError("no .txt or .txt.gz traces in the folder", path=d)
            return files
        if not p.exists():
            raise InputError("no such file or folder", path=p)
        return [p]

    def read(self, path: Path, *, progress: Any = None, **_: Any) -> MsTraceSet:
        """Parse every trace (``progress(i, n)`` after each), sorted by start time."""
        p = Path(path)
        files = self.files(p)
        traces = []
        for i, f in enumerate(files):
            traces.append(parse_trace(f))
            if progress is not None:
                progress(i + 1, len(files))
        traces.sort(key=lambda t: (t.start_ms, t.name))
        info = None
        fi = (p / "floor_info.json") if p.is_dir() else None
        if fi is not None and fi.is_file():
            import json

            try:
                info = json.loads(fi.read_text())
            except json.JSONDecodeError:
                info = None
        return MsTraceSet(path=p, traces=traces, floor_info=info)
