"""GetSensorData logs (Android, LOPSI group, CAR-CSIC; FORMATS.md 2c) read as walks.

One ``;``-separated text log per walk, ``%`` comment lines first (``Date of creation: ...`` gives
the log's start). A log becomes the walk type the MS trace reader yields
(:class:`~dungeon.recordings.ms_trace.MsTrace`, in a :class:`GsdWalkSet`), so replay, evaluation
and ingest take either:

- **times**: UTC = the ``Date of creation`` (its GMT offset applied) + AppTimestamp;
- **WiFi scans**: the ``WIFI`` lines sharing one AppTimestamp; a reading's ``last_seen`` is that
  AppTimestamp less how much older its SensorTimeStamp is than the scan's newest one (so readings
  the phone cached from an earlier sweep are dropped by the usual freshness window); the scan's
  time is its readings' median ``last_seen``, as the WiFi CSV reader's (where the radio heard them,
  about a second before the app logged the scan);
- **waypoints**: the ``POSI`` marks; latitude/longitude become metres in a **local East-North-Up
  tangent plane** (WGS-84) whose origin is the first mark of the set's earliest log (every log of
  a folder shares it; ``origin=(lat, lon)`` fixes another), x east, y north; the mark's floor ID
  (an integer) is the floor of the scans nearest to it in time;
- **IMU**: ``ACCE``, ``GYRO``, ``MAGN`` and the ``AHRS`` quaternion's x, y, z (``Quat(2..4)``, the
  Android rotation vector) as the MS trace's ``TYPE_ACCELEROMETER``, ``TYPE_GYROSCOPE``,
  ``TYPE_MAGNETIC_FIELD`` and ``TYPE_ROTATION_VECTOR`` rows; sample times are the SensorTimestamps
  moved onto the AppTimestamp clock by their median difference (the sensor's own spacing, the
  app's origin).

A log without inertial rows, without its creation date, or with a malformed line is refused
naming the line. Other record types (``PRES``, ``GNSS``, ``BLE4``, ...) are skipped.
:meth:`GsdWalk.as_capture` gives the log's WiFi as the WiFi side of a LiDAR survey.
"""

from __future__ import annotations

import math
import re
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import numpy as np

from dungeon.errors import InputError
from dungeon.recordings.ms_trace import MsTrace, MsTraceSet
from dungeon.types import FingerprintTable, Reading, Scan

#: GetSensorData record -> the MS trace row type the tracker reads, and the value columns used
IMU_RECORDS: dict[str, tuple[str, slice]] = {
    "ACCE": ("TYPE_ACCELEROMETER", slice(3, 6)),
    "GYRO": ("TYPE_GYROSCOPE", slice(3, 6)),
    "MAGN": ("TYPE_MAGNETIC_FIELD", slice(3, 6)),
    "AHRS": ("TYPE_ROTATION_VECTOR", slice(6, 9)),
}
#: fields a data line needs (record name included)
_MIN_FIELDS = {"ACCE": 6, "GYRO": 6, "MAGN": 6, "AHRS": 9, "WIFI": 7, "POSI": 7}
_RECORD = re.compile(rb"^(ACCE|GYRO|MAGN|AHRS|WIFI|POSI|PRES|GNSS);", re.M)
_DATE = re.compile(r"Date of creation:\s*(.+)$")
_BSSID = re.compile(r"^[0-9A-Za-z:._-]+$")

# WGS-84
_A = 6378137.0
_E2 = 6.69437999014e-3


def ecef(lat_deg: np.ndarray, lon_deg: np.ndarray, h: np.ndarray | float = 0.0) -> np.ndarray:
    """Earth-centred Earth-fixed metres (n, 3) of WGS-84 latitude/longitude (deg) and height (m)."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = _A / np.sqrt(1.0 - _E2 * np.sin(lat) ** 2)
    return np.column_stack([(n + h) * np.cos(lat) * np.cos(lon), (n + h) * np.cos(lat) * np.sin(lon),
                            (n * (1.0 - _E2) + h) * np.sin(lat)])


def to_local_metres(lat_deg: np.ndarray, lon_deg: np.ndarray, origin: tuple[float, float]) -> np.ndarray:
    """(n, 2) east, north metres of WGS-84 points in the tangent plane at ``origin`` (lat, lon deg)."""
    lat0, lon0 = math.radians(origin[0]), math.radians(origin[1])
    d = ecef(np.asarray(lat_deg, float), np.asarray(lon_deg, float)) - ecef(np.array([origin[0]]), np.array([origin[1]]))
    east = -math.sin(lon0) * d[:, 0] + math.cos(lon0) * d[:, 1]
    north = (-math.sin(lat0) * math.cos(lon0) * d[:, 0] - math.sin(lat0) * math.sin(lon0) * d[:, 1]
             + math.cos(lat0) * d[:, 2])
    return np.column_stack([east, north])


def creation_time(text: str, path: Path | None = None, line: int | None = None) -> float:
    """UTC epoch seconds of a ``Date of creation`` value such as ``Wed Jun 14 10:00:58 GMT+02:00 2023``."""
    m = re.fullmatch(r"\w{3} (\w{3}) +(\d{1,2}) (\d{2}):(\d{2}):(\d{2}) (?:GMT|UTC)([+-]\d{2}):?(\d{2})? (\d{4})",
                     text.strip())
    if m is None:
        raise InputError(f"Date of creation {text.strip()!r}: expected e.g. 'Wed Jun 14 10:00:58 GMT+02:00 2023'",
                         path=path, line=line, field="Date of creation")
    mon, day, hh, mm, ss, oh, om, year = m.groups()
    try:
        local = datetime.strptime(f"{year} {mon} {day} {hh}:{mm}:{ss}", "%Y %b %d %H:%M:%S")
    except ValueError:
        raise InputError(f"Date of creation {text.strip()!r}: not a date", path=path, line=line,
                         field="Date of creation") from None
    sign = -1 if oh.startswith("-") else 1
    offset = timedelta(hours=abs(int(oh)), minutes=int(om or 0)) * sign
    return local.replace(tzinfo=timezone(offset)).timestamp()


class GsdWalk(MsTrace):
    """One GetSensorData log as a walk: an :class:`MsTrace` with its marks' floors and lat/lon."""

    def __init__(self, *args: Any, waypoint_floors: np.ndarray, waypoint_latlon: np.ndarray,
                 buildings: list[str], **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.waypoint_floors = waypoint_floors  # (K,) int64
        self.waypoint_latlon = waypoint_latlon  # (K, 2) deg
        self.buildings = buildings  # (K,) the marks' building IDs

    def place(self, origin: tuple[float, float]) -> None:
        """Set the waypoints' metres in the tangent plane at ``origin``."""
        if len(self.waypoint_latlon):
            self.waypoints_xy = to_local_metres(self.waypoint_latlon[:, 0], self.waypoint_latlon[:, 1], origin)

    def floors_at(self, times_ms: np.ndarray) -> np.ndarray:
        """The floor of the mark nearest in time (-1 without marks)."""
        t = np.asarray(times_ms, dtype=float)
        if not len(self.waypoint_times_ms):
            return np.full(len(t), -1, dtype=np.int64)
        wt = self.waypoint_times_ms.astype(float)
        j = np.clip(np.searchsorted(wt, t), 1, max(len(wt) - 1, 1)) if len(wt) > 1 else np.zeros(len(t), np.int64)
        if len(wt) > 1:
            j = np.where(np.abs(t - wt[j - 1]) <= np.abs(wt[j] - t), j - 1, j)
        return self.waypoint_floors[j]

    def as_capture(self) -> Any:
        """The log's WiFi as a :class:`~dungeon.recordings.wifi_csv.WifiCapture` (the WiFi side of a LiDAR
        survey: ``dungeon ingest --wifi LOG``): each scan one tick, times already UTC (the log's GMT
        offset), the creation date's whole second the clock's uncertainty."""
        from dungeon.recordings.wifi_csv import WifiCapture

        scans = list(self.scans)
        return WifiCapture(path=Path(self.path), tz="UTC", width=0, ticks=scans, scans=scans,
                           rows={"ticks": len(scans), "blank_lines": 0, "format": "getsensordata"},
                           boot_offset_s=float("nan"), boot_offset_uncertainty_s=1.0, freqs=dict(self.freqs))

    @property
    def floors(self) -> list[int]:
        """The floors the walker marked, in order of first mark."""
        return list(dict.fromkeys(int(f) for f in self.waypoint_floors))


class GsdWalkSet(MsTraceSet):
    """The logs of one walk or a folder, in start-time order, sharing one local origin."""

    origin: tuple[float, float] | None = None

    def to_fingerprints(self, *, fresh_within_s: float | None = 2.0, floor: int | None = None,
                        **kw: Any) -> FingerprintTable:
        """As :meth:`MsTraceSet.to_fingerprints`, each scan on the floor of its nearest mark."""
        table = super().to_fingerprints(fresh_within_s=fresh_within_s, floor=-1 if floor is None else floor, **kw)
        if floor is None and len(table):
            for k, walk in enumerate(self.traces):
                m = table.survey_ids == k
                if m.any():
                    table.floors[m] = walk.floors_at(table.times[m] * 1000.0)
        table.meta["origin_latlon"] = None if self.origin is None else list(self.origin)
        return table


def _fields(line: str, rec: str, path: Path, lineno: int) -> list[str]:
    parts = line.rstrip("\r\n").split(";")
    need = _MIN_FIELDS[rec]
    if len(parts) < need:
        raise InputError(f"{rec} line has {len(parts) - 1} fields: expected at least {need - 1}", path=path,
                         line=lineno, field=rec)
    return parts


def _number(text: str, path: Path, lineno: int, field: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"{text!r}: expected a number", path=path, line=lineno, field=field) from None
    if not math.isfinite(v):
        raise InputError(f"{text!r}: expected a finite number", path=path, line=lineno, field=field)
    return v


def parse_log(path: str | Path) -> GsdWalk:
    """Parse one log (see the module docstring); waypoints are placed later by the set's origin."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8", errors="replace")
    except OSError as exc:
        raise InputError(f"cannot read the log ({exc.strerror})", path=p) from None
    start: float | None = None
    model: list[str] = []
    imu: dict[str, tuple[list[float], list[float], list[list[float]], int]] = {}
    wifi: dict[float, list[tuple[float, str, str, int | None, float]]] = {}
    wifi_order: list[float] = []
    marks: list[tuple[float, float, float, int, str]] = []
    for lineno, line in enumerate(text.split("\n"), 1):
        if not line.strip():
            continue
        if line.startswith("%"):
            body = line[1:].strip()
            m = _DATE.search(body)
            if m and start is None:
                start = creation_time(m.group(1), p, lineno)
            elif body.lower().startswith(("phone", "model", "manufacturer", "brand")) and ":" in body:
                model.append(body.split(":", 1)[1].strip())
            continue
        rec = line[:4]
        if rec not in _MIN_FIELDS:
            if not re.match(r"^[A-Z0-9]{4};", line):
                raise InputError(f"{line[:30]!r}: expected a record such as ACCE;... or a % comment", path=p,
                                 line=lineno)
            continue
        parts = _fields(line, rec, p, lineno)
        if rec in IMU_RECORDS:
            app = _number(parts[1], p, lineno, f"{rec}.AppTimestamp")
            sensor = _number(parts[2], p, lineno, f"{rec}.SensorTimestamp")
            cols = IMU_RECORDS[rec][1]
            vals = [_number(v, p, lineno, f"{rec}.value") for v in parts[cols]]
            apps, sensors, rows, first = imu.setdefault(rec, ([], [], [], lineno))
            apps.append(app)
            sensors.append(sensor)
            rows.append(vals)
        elif rec == "WIFI":
            app = _number(parts[1], p, lineno, "WIFI.AppTimestamp")
            sensor = _number(parts[2], p, lineno, "WIFI.SensorTimeStamp")
            ssid, bssid = ";".join(parts[3:-3]), parts[-3].strip()
            if not bssid or not _BSSID.match(bssid):
                raise InputError(f"{bssid!r}: expected a BSSID (MAC_BSSID)", path=p, line=lineno, field="WIFI.MAC_BSSID")
            freq_s = parts[-2].strip()
            freq = int(float(freq_s)) if freq_s and freq_s.replace(".", "", 1).isdigit() else None
            rss = _number(parts[-1], p, lineno, "WIFI.RSS")
            if not -120 <= rss <= 0:
                raise InputError(f"{parts[-1].strip()} dBm outside [-120, 0]", path=p, line=lineno, field="WIFI.RSS")
            if app not in wifi:
                if wifi_order and app < wifi_order[-1]:
                    raise InputError("AppTimestamp goes backwards between WiFi scans", path=p, line=lineno,
                                     field="WIFI.AppTimestamp")
                wifi[app] = []
                wifi_order.append(app)
            wifi[app].append((sensor, bssid.lower(), ssid, freq, rss))
        else:  # POSI
            t = _number(parts[1], p, lineno, "POSI.Timestamp")
            lat = _number(parts[3], p, lineno, "POSI.Latitude")
            lon = _number(parts[4], p, lineno, "POSI.Longitude")
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise InputError(f"({lat}, {lon}): expected latitude/longitude in degrees", path=p, line=lineno,
                                 field="POSI")
            try:
                fl = int(float(parts[5]))
            except ValueError:
                raise InputError(f"{parts[5]!r}: expected an integer floor ID", path=p, line=lineno,
                                 field="POSI.floor") from None
            marks.append((t, lat, lon, fl, parts[6].strip()))
    if start is None:
        raise InputError("no '% Date of creation: ...' line: expected a GetSensorData log (it dates the walk)",
                         path=p, line=1)
    if not imu:
        raise InputError("no ACCE, GYRO, MAGN or AHRS line: a walk needs the phone's inertial sensors "
                         "(was the log recorded with them off?)", path=p)
    return _walk(p, start, model, imu, wifi, wifi_order, marks)


def _walk(p: Path, start: float, model: list[str], imu: dict, wifi: dict, wifi_order: list[float],
          marks: list[tuple[float, float, float, int, str]]) -> GsdWalk:
    device = " ".join(model)[:80]
    rows: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for rec, (apps, sensors, vals, _) in imu.items():
        a, s = np.asarray(apps), np.asarray(sensors)
        t = s + float(np.median(a - s))  # the sensor's spacing on the app's clock
        order = np.argsort(t, kind="stable")
        ms = np.round((start + t[order]) * 1000.0).astype(np.int64)
        v = np.asarray(vals, dtype=float)[order]
        rows[IMU_RECORDS[rec][0]] = (ms, np.column_stack([v, np.full(len(v), 3.0)]))
    scans = []
    for app in wifi_order:
        lines = wifi[app]
        newest = max(x[0] for x in lines)
        t = start + app
        readings = tuple(Reading(b, rss, ssid, freq, t - (newest - s)) for s, b, ssid, freq, rss in lines)
        scans.append(Scan(time=float(np.median([r.last_seen for r in readings])), device=device, readings=readings))
    marks.sort(key=lambda m: m[0])
    times = [start + app for app in wifi_order] + [start + m[0] for m in marks]
    end = max([*times, *(float(v[0][-1]) / 1000.0 for v in rows.values())])
    return GsdWalk(
        p.name.rsplit(".", 1)[0], p, int(round(start * 1000)), int(round(end * 1000)),
        {"format": "getsensordata", "Model": device}, scans=scans,
        waypoint_times_ms=np.asarray([round((start + m[0]) * 1000) for m in marks], dtype=np.int64),
        waypoints_xy=np.zeros((len(marks), 2)), freqs={r.bssid: r.freq for s in scans for r in s.readings if r.freq},
        _imu=rows, waypoint_floors=np.asarray([m[3] for m in marks], dtype=np.int64),
        waypoint_latlon=np.asarray([[m[1], m[2]] for m in marks], dtype=float).reshape(-1, 2),
        buildings=[m[4] for m in marks],
    )


def _is_log(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            head = fh.read(16384)
    except OSError:
        return False
    return b"GetSensorData" in head or _RECORD.search(head) is not None


class GetSensorDataReader:
    """Reader for GetSensorData logs: one ``.txt`` log, or a folder of them (one walk each)."""

    name = "getsensordata"

    def sniff(self, path: Path) -> bool:
        """A ``.txt`` whose first bytes name the app or hold its records; a folder of such logs."""
        p = Path(path)
        if p.is_dir():
            logs = sorted(q for q in p.iterdir() if q.suffix.lower() == ".txt")
            return bool(logs) and _is_log(logs[0])
        return p.is_file() and p.suffix.lower() == ".txt" and _is_log(p)

    def files(self, path: Path) -> list[Path]:
        """The logs under ``path``."""
        p = Path(path)
        if p.is_dir():
            logs = sorted(q for q in p.iterdir() if q.suffix.lower() == ".txt" and _is_log(q))
            if not logs:
                raise InputError("no GetSensorData .txt logs in the folder", path=p)
            return logs
        if not p.is_file():
            raise InputError("no such file or folder", path=p)
        return [p]

    def read(self, path: Path, *, origin: tuple[float, float] | None = None, progress: Any = None,
             **_: Any) -> GsdWalkSet:
        """Parse every log, sorted by start time; waypoints in metres around ``origin`` (default: the
        first mark of the earliest log)."""
        files = self.files(Path(path))
        walks = []
        for i, f in enumerate(files):
            walks.append(parse_log(f))
            if progress is not None:
                progress(i + 1, len(files))
        walks.sort(key=lambda w: (w.start_ms, w.name))
        if origin is None:
            first = next((w for w in walks if len(w.waypoint_latlon)), None)
            origin = None if first is None else (float(first.waypoint_latlon[0, 0]), float(first.waypoint_latlon[0, 1]))
        if origin is not None:
            for w in walks:
                w.place(origin)
        out = GsdWalkSet(path=Path(path), traces=walks)
        out.origin = origin
        return out
