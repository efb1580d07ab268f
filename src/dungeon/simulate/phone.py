"""Phone-only walks on later days (no LiDAR): WiFi scans + IMU in a phone app's real format.

:func:`dungeon.simulate.scenario.simulate_phone_walk` walks the building like a test walk
(``wifi_walk``: the same radio of that day) and :func:`write_phone_day` writes it, with the phone IMU
model of :mod:`dungeon.simulate.imu`, as one log in ``out/phoneNN/``:

- ``getsensordata`` (FORMATS.md 2c): ``%`` header with ``Date of creation`` in the scenario's time
  zone, ``ACCE``/``GYRO``/``MAGN``/``AHRS`` rows (AppTimestamp seconds from the log's start with a
  millisecond of jitter, SensorTimestamp seconds since the phone's boot), ``WIFI`` lines per scan
  (one AppTimestamp, each AP's SensorTimeStamp when it was heard), and ``POSI`` marks every 7-11 s
  (latitude/longitude of the true position: building frame -> East-North-Up by the building's
  ``north_deg`` -> WGS-84 around ``GEO_ORIGIN``, inverted here without the readers);
- ``ms-trace``: one MS Indoor 2020 trace (``TYPE_WIFI``, ``TYPE_WAYPOINT`` in building metres, the
  four IMU row types).

``truth/scans.npz`` holds each fresh scan's true time, building-frame position and RSSI (as a
LiDAR day's), ``truth/clock.json`` the phone's clock offset.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

import numpy as np

from dungeon.config import DEFAULT_TZ
from dungeon.errors import ConfigError
from dungeon.simulate.imu import ROW_TYPES, PhoneImu, phone_imu

#: where the simulated building's origin lies (WGS-84 lat, lon deg): an arbitrary campus
GEO_ORIGIN = (40.51255, -3.34868)
PHONE_FORMATS = ("getsensordata", "ms-trace")
_A, _E2 = 6378137.0, 6.69437999014e-3


@dataclass
class PhoneDay:
    """What one simulated phone-only day wrote."""

    day: int
    folder: Path
    log: Path
    truth: Path
    scans: int
    format: str


def _ecef(lat: float, lon: float) -> np.ndarray:
    la, lo = math.radians(lat), math.radians(lon)
    n = _A / math.sqrt(1 - _E2 * math.sin(la) ** 2)
    return np.array([n * math.cos(la) * math.cos(lo), n * math.cos(la) * math.sin(lo), n * (1 - _E2) * math.sin(la)])


def enu_to_latlon(enu: np.ndarray, origin: tuple[float, float] = GEO_ORIGIN) -> np.ndarray:
    """(n, 2) WGS-84 lat, lon (deg) of East-North (-Up 0) metres around ``origin`` (Bowring's iteration)."""
    la, lo = math.radians(origin[0]), math.radians(origin[1])
    e, nn = np.asarray(enu, float)[:, 0], np.asarray(enu, float)[:, 1]
    x0 = _ecef(*origin)
    x = x0[0] - math.sin(lo) * e - math.sin(la) * math.cos(lo) * nn
    y = x0[1] + math.cos(lo) * e - math.sin(la) * math.sin(lo) * nn
    z = x0[2] + math.cos(la) * nn
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1 - _E2))
    for _ in range(6):
        n = _A / np.sqrt(1 - _E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1 - _E2 * n / (n + h)))
    return np.column_stack([np.degrees(lat), np.degrees(lon)])


def building_to_enu(xy: np.ndarray, north_deg: float) -> np.ndarray:
    """Building-frame x, y (its y axis ``north_deg`` east of north) as east, north metres."""
    n = math.radians(north_deg)
    xy = np.asarray(xy, float)
    return np.column_stack([math.cos(n) * xy[:, 0] + math.sin(n) * xy[:, 1],
                            -math.sin(n) * xy[:, 0] + math.cos(n) * xy[:, 1]])


def mark_times(t0: float, t1: float, rng: np.random.Generator) -> np.ndarray:
    """POSI mark times: the start, then every 7-11 s, and the end."""
    out, t = [t0], t0 + rng.uniform(7.0, 11.0)
    while t < t1 - 3.0:
        out.append(t)
        t += rng.uniform(7.0, 11.0)
    out.append(t1)
    return np.asarray(out)


def _date_of_creation(epoch: float, tz: str) -> str:
    local = datetime.fromtimestamp(epoch, ZoneInfo(tz))
    off = local.utcoffset().total_seconds() / 60.0  # type: ignore[union-attr]
    sign = "+" if off >= 0 else "-"
    hh, mm = divmod(int(abs(off)), 60)
    return local.strftime(f"%a %b %d %H:%M:%S GMT{sign}{hh:02d}:{mm:02d} %Y")


def write_getsensordata(path: Path, *, log_start: float, phone_off: float, phone_boot: float, imu: PhoneImu,
                        scan_times: np.ndarray, rssi: np.ndarray, bssids: list[str], ssids: list[str],
                        freqs: np.ndarray, dwell: np.ndarray, marks_t: np.ndarray, marks_latlon: np.ndarray,
                        floor: int, rng: np.random.Generator, tz: str = DEFAULT_TZ,
                        model: str = "DungeonAssistant simulated phone") -> Path:
    """Write one GetSensorData log (true times in; the phone's clock runs ``phone_off`` ahead).

    ``log_start``: the phone-clock epoch of the ``Date of creation`` (whole seconds)."""
    app = lambda t: t + phone_off - log_start  # noqa: E731 - true UTC -> AppTimestamp
    lines = ["% LogFile created by the 'GetSensorData' App for Android.",
             f"% Date of creation: {_date_of_creation(log_start, tz)}",
             "% Developed by LOPSI research group at CAR-CSIC, Spain (simulated by DungeonAssistant)",
             "% Version of GetSensorData: 2.21 (simulated)",
             f"% Phone used: {model}",
             "% ACCE: 'ACCE;AppTimestamp(s);SensorTimestamp(s);Acc_X(m/s^2);Acc_Y(m/s^2);Acc_Z(m/s^2);Accuracy(integer)'",
             "% GYRO: 'GYRO;AppTimestamp(s);SensorTimestamp(s);Gyr_X(rad/s);Gyr_Y(rad/s);Gyr_Z(rad/s);Accuracy(integer)'",
             "% MAGN: 'MAGN;AppTimestamp(s);SensorTimestamp(s);Mag_X(uT);;Mag_Y(uT);Mag_Z(uT);Accuracy(integer)'",
             "% AHRS: 'AHRS;AppTimestamp(s);SensorTimestamp(s);PitchX(deg);RollY(deg);YawZ(deg);Quat(2);Quat(3);Quat(4);Accuracy(int)'",
             "% WIFI: 'WIFI;AppTimestamp(s);SensorTimeStamp(s);Name_SSID;MAC_BSSID;Frequency;RSS(dBm)'",
             "% POSI: 'POSI;Timestamp(s);Counter;Latitude(degrees);Longitude(degrees);floor ID(0,1,2..4);Building ID(0,1,2..3)'",
             "% "]
    events: list[tuple[float, int, str]] = []  # (true time, order, line)
    n = len(imu.times)
    jitter = rng.uniform(0.0, 0.002, n)
    sensor = imu.times - phone_boot
    w = np.sqrt(np.clip(1.0 - (imu.rotation_vector ** 2).sum(1), 0.0, 1.0))
    q = imu.rotation_vector
    pitch = np.degrees(np.arcsin(np.clip(2 * (w * q[:, 0] - q[:, 1] * q[:, 2]), -1, 1)))
    roll = np.degrees(np.arctan2(2 * (w * q[:, 1] + q[:, 0] * q[:, 2]), 1 - 2 * (q[:, 0] ** 2 + q[:, 1] ** 2)))
    yaw = np.degrees(np.arctan2(2 * (w * q[:, 2] + q[:, 0] * q[:, 1]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)))
    for i in range(n):
        t, a, s = float(imu.times[i]), app(float(imu.times[i])) + jitter[i], float(sensor[i])
        for k, (rec, b) in enumerate((("ACCE", imu.accelerometer), ("GYRO", imu.gyroscope), ("MAGN", imu.magnetic_field))):
            x, y, z = b[i].tolist()
            events.append((t, k, f"{rec};{a:.3f};{s:.3f};{x:.5f};{y:.5f};{z:.5f};3"))
        x, y, z = q[i].tolist()
        events.append((t, 3, f"AHRS;{a:.3f};{s:.3f};{pitch[i]:.4f};{roll[i]:.4f};{yaw[i]:.4f};{x:.6f};{y:.6f};{z:.6f};3"))
    for k, st in enumerate(np.asarray(scan_times, float).tolist()):
        a = app(st)
        for r in np.flatnonzero(~np.isnan(rssi[k])).tolist():
            heard = st - float(dwell[r]) - phone_boot
            events.append((st, 4, f"WIFI;{a:.3f};{heard:.3f};{ssids[r]};{bssids[r]};{int(freqs[r])};{rssi[k, r]:.0f}"))
    for c, (t, (lat, lon)) in enumerate(zip(np.asarray(marks_t, float).tolist(), np.asarray(marks_latlon).tolist())):
        events.append((t, 5, f"POSI;{app(t):.3f};{c + 1};{lat:.9f};{lon:.9f};{floor};0"))
    events.sort(key=lambda e: (e[0], e[1]))
    tmp = path.with_name(path.name + ".part")
    tmp.write_text("\n".join(lines + [e[2] for e in events]) + "\n")
    os.replace(tmp, path)
    return path


def write_ms_trace(path: Path, *, phone_off: float, imu: PhoneImu, scan_times: np.ndarray, rssi: np.ndarray,
                   bssids: list[str], ssids: list[str], freqs: np.ndarray, dwell: np.ndarray, marks_t: np.ndarray,
                   marks_xy: np.ndarray, model: str = "simulated") -> Path:
    """Write one MS Indoor 2020 trace (unix ms of the phone's clock): WiFi, waypoints and IMU rows."""
    ms = lambda t: int(round((t + phone_off) * 1000.0))  # noqa: E731
    events: list[tuple[float, int, str]] = []
    for i, t in enumerate(imu.times.tolist()):
        for k, (name, b) in enumerate(zip(ROW_TYPES, (imu.accelerometer, imu.magnetic_field, imu.gyroscope,
                                                       imu.rotation_vector))):
            x, y, z = b[i].tolist()
            events.append((t, k, f"{ms(t)}\t{name}\t{x:.7g}\t{y:.7g}\t{z:.7g}\t3"))
    for k, st in enumerate(np.asarray(scan_times, float).tolist()):
        for r in np.flatnonzero(~np.isnan(rssi[k])).tolist():
            events.append((st, 4, f"{ms(st)}\tTYPE_WIFI\t{ssids[r]}\t{bssids[r]}\t{rssi[k, r]:.0f}\t{int(freqs[r])}\t"
                                  f"{ms(st - float(dwell[r]))}"))
    for t, (x, y) in zip(np.asarray(marks_t, float).tolist(), np.asarray(marks_xy).tolist()):
        events.append((t, 5, f"{ms(t)}\tTYPE_WAYPOINT\t{x:.4f}\t{y:.4f}"))
    events.sort(key=lambda e: (e[0], e[1]))
    t0, t1 = ms(events[0][0]), ms(events[-1][0])
    head = [f"#\tstartTime:{t0}", "#\tSiteID:simulated\tFloorName:simulated",
            f"#\tBrand:DungeonAssistant\tModel:{model}\tAndroidName:simulated\tAPILevel:33"]
    tmp = path.with_name(path.name + ".part")
    tmp.write_text("\n".join(head + [e[2] for e in events] + [f"#\tendTime:{t1}"]) + "\n")
    os.replace(tmp, path)
    return path


def write_walk_log(folder: Path, day: int, w: Any, imu: PhoneImu, seed: int, north: float, keep: np.ndarray, *,
                   fmt: str = "getsensordata", tz: str = DEFAULT_TZ) -> tuple[Path, np.ndarray, np.ndarray, float]:
    """One walk's phone log in ``folder``: its scans ``keep``, IMU and POSI marks; (path, mark times,
    marks in building metres, the log's start on the phone clock)."""
    st, rssi = w.scan_times[keep], w.rssi[keep]
    mt = mark_times(float(imu.times[0]), float(imu.times[-1]), np.random.default_rng([seed, day, 22]))
    mxy = np.column_stack([np.interp(mt, w.frame_times, w.walk.pos_b[:, k]) for k in range(2)])
    log_start = math.floor(float(min(imu.times[0], st[0] if len(st) else imu.times[0])) + w.phone_off) - 1.0
    radio = w.radio
    stamp = datetime.fromtimestamp(log_start, timezone.utc).strftime("%Y%m%d_%H%M%S")
    if fmt == "getsensordata":
        log = write_getsensordata(
            folder / f"logfile_{stamp}.txt", log_start=log_start, phone_off=w.phone_off, phone_boot=w.phone_boot,
            imu=imu, scan_times=st, rssi=rssi, bssids=radio.bssids, ssids=radio.ssids, freqs=radio.freqs,
            dwell=w.dwell, marks_t=mt, marks_latlon=enu_to_latlon(building_to_enu(mxy, north)),
            floor=int(w.walk.floor), rng=np.random.default_rng([seed, day, 23]), tz=tz)
    else:
        log = write_ms_trace(folder / f"trace_{stamp}.txt", phone_off=w.phone_off, imu=imu, scan_times=st, rssi=rssi,
                             bssids=radio.bssids, ssids=radio.ssids, freqs=radio.freqs, dwell=w.dwell,
                             marks_t=mt, marks_xy=mxy)
    return log, mt, mxy, log_start


def write_phone_day(out: Path, day: int, building: Any, w: Any, seed: int, *, fmt: str = "getsensordata",
                    tz: str = DEFAULT_TZ) -> PhoneDay:
    """Write one phone-only walk of day ``day`` (``w``: its :class:`dungeon.simulate.scenario.WifiWalk`)."""
    if fmt not in PHONE_FORMATS:
        raise ConfigError(f"phone format {fmt!r}: expected one of {', '.join(PHONE_FORMATS)}", field="phone_format")
    folder = out / f"phone{day:02d}"
    if folder.exists():
        shutil.rmtree(folder)
    truth = folder / "truth"
    truth.mkdir(parents=True)
    north = float(np.random.default_rng([seed, 8]).uniform(0.0, 360.0))  # the building's, as the LiDAR days'
    imu = phone_imu(w.frame_times, w.walk.pos_b, np.random.default_rng([seed, day, 7]), north_deg=north)
    keep = (w.scan_times >= imu.times[0]) & (w.scan_times <= imu.times[-1])  # the phone records while walking
    log, mt, mxy, log_start = write_walk_log(folder, day, w, imu, seed, north, keep, fmt=fmt, tz=tz)
    st, rssi, radio = w.scan_times[keep], w.rssi[keep], w.radio
    spos = w.scan_pos[keep]
    rpos = w.rssi_pos[keep] if w.rssi_pos is not None else spos
    np.savez_compressed(truth / "scans.npz", times=st, pos_building=spos, pos_building_rssi=rpos, rssi=rssi,
                        bssids=np.array(radio.bssids), marks_times=mt, marks_building=mxy)
    clock = {"phone_clock_minus_true_s": w.phone_off, "phone_boot_epoch_s": w.phone_boot, "log_start_phone_s": log_start,
             "north_deg": north, "geo_origin_latlon": list(GEO_ORIGIN), "timezone": tz, "format": fmt}
    tmp = truth / "clock.json.part"
    tmp.write_text(json.dumps(clock, indent=1))
    os.replace(tmp, truth / "clock.json")
    return PhoneDay(day, folder, log, truth, len(st), fmt)
