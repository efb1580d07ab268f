"""Small synthetic recordings in the two apps' real formats, written by the ingest tests.

A walker goes around a rectangular loop (and back, so revisits run both ways); the iPad writes a
MultiScan folder (camera records with ``timestamp_unix``, optional depth/confidence streams as raw
DEFLATE), the phone a WiFiSignalCapturer CSV with cached repeats, both clocks offset.
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np

HEADER17 = (
    "write_time,SSID,BSSID,level,time,capabilities,centerFreq0,centerFreq1,channelWidth,freq,"
    "operatorFriendlyName,venue,WiFiSSID,ApMldMacAdrs,WiFiStandard,ApMloLinkId,AffiliatedMloLinks"
)
HEADER12 = ",".join(HEADER17.split(",")[:12])
START_UTC = 1701919514.0  # 2023-12-06 22:25:14 America/New_York
REC_ID = "20231206T222514-0500_2D50E931-A486-4EDE-A859-2982CCB91A95"


@dataclass
class Walk:
    """Ground truth of one synthetic walk (camera clock, ARKit frame y up)."""

    times: np.ndarray  # camera UTC s per frame
    positions: np.ndarray  # (N, 3) ARKit
    aps: np.ndarray  # (A, 3) ARKit
    bssids: list[str]
    offset_s: float  # camera = phone + offset
    subsecond: float  # true fractional part of the first frame's UTC time

    def position_at(self, t: float | np.ndarray) -> np.ndarray:
        """Exact position at camera time t."""
        t = np.atleast_1d(t)
        return np.stack([np.interp(t, self.times, self.positions[:, k]) for k in range(3)], axis=1)


def loop_path(s: np.ndarray) -> np.ndarray:
    """Distance along a 12 x 8 m rectangle (then walked back) -> ARKit xyz (y up, y = 1.3)."""
    per = 40.0
    s = np.mod(s, 2 * per)
    s = np.where(s > per, 2 * per - s, s)  # back the same way
    x = np.select([s < 12, s < 20, s < 32], [s, 12 + 0 * s, 32 - s], 0 * s)
    z = np.select([s < 12, s < 20, s < 32], [0 * s, -(s - 12), -8 + 0 * s], -(40 - s))
    return np.stack([x, np.full_like(s, 1.3), z], axis=1)


def make_walk(duration_s: float = 90.0, fps: float = 20.0, offset_s: float = 0.7, subsecond: float = 0.37,
              seed: int = 0, n_aps: int = 8) -> Walk:
    """A walk at 1 m/s along the loop with APs around it."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * fps)
    t = START_UTC + subsecond + np.arange(n) / fps + rng.uniform(0, 0.2 / fps, n)
    pos = loop_path(t - t[0])
    aps = np.column_stack([rng.uniform(-2, 14, n_aps), np.full(n_aps, 2.5), rng.uniform(-10, 2, n_aps)])
    bssids = [f"04:bd:88:1c:{i // 256:02x}:{i % 256:02x}" for i in range(n_aps)]
    return Walk(t, pos, aps, bssids, offset_s, subsecond)


def write_multiscan(folder: Path, walk: Walk, *, depth: bool = True, rec_id: str = REC_ID,
                    unix: bool = True, depth_extra_bytes: int = 0, lines: list[str] | None = None) -> Path:
    """A MultiScan recording folder for ``walk``; returns the folder."""
    folder.mkdir(parents=True, exist_ok=True)
    n = len(walk.times)
    uptime0 = 280670466266040
    up = uptime0 + np.round((walk.times - walk.times[0]) * 1e9).astype(np.int64)
    fx = 1613.7
    out = []
    for i in range(n):
        yaw = 0.3 * i / n
        r = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
        m = np.eye(4)
        m[:3, :3] = r
        m[:3, 3] = walk.positions[i]
        rec = {
            "timestamp": int(up[i]),
            "intrinsics": [fx, 0, 0, 0, fx, 0, 941.4, 727.0, 1],
            "transform": m.T.reshape(-1).tolist(),  # column-major
            "euler_angles": [0.0, yaw, 0.0],
            "exposure_duration": 16666666,
        }
        if unix:
            rec["timestamp_unix"] = int(math.floor(walk.times[i]))
        out.append(json.dumps(rec))
    if lines is not None:
        out = lines
    (folder / f"{rec_id}.jsonl").write_text("\n".join(out) + "\n")
    meta = {
        "device": {"id": rec_id.split("_")[1], "type": "iPad13,4", "name": "test iPad"},
        "depth_unit": "m",
        "streams": [
            {"id": "color_back_1", "resolution": [1440, 1920], "encoding": "h264", "number_of_frames": n},
            {"id": "depth_back_1", "resolution": [192, 256], "encoding": "float16_zlib", "number_of_frames": n},
            {"id": "confidence_map", "resolution": [192, 256], "encoding": "uint8_zlib", "number_of_frames": n},
            {"id": "camera_info_color_back_1", "encoding": "jsonl", "number_of_frames": n},
        ],
    }
    (folder / f"{rec_id}.json").write_text(json.dumps(meta))
    if depth:
        write_streams(folder, rec_id, n, extra_bytes=depth_extra_bytes)
    return folder


def depth_frame(i: int) -> np.ndarray:
    """The test depth image of frame i (a ramp plus the frame index)."""
    yy, xx = np.mgrid[0:192, 0:256]
    return (1.0 + 0.01 * xx + 0.005 * yy + 0.001 * i).astype("<f2")


def write_streams(folder: Path, rec_id: str, n: int, *, extra_bytes: int = 0) -> None:
    """Depth (float16) and confidence (uint8) streams, each one raw DEFLATE stream."""
    cd = zlib.compressobj(6, zlib.DEFLATED, -15)
    cc = zlib.compressobj(6, zlib.DEFLATED, -15)
    with open(folder / f"{rec_id}.depth.zlib", "wb") as fd, open(folder / f"{rec_id}.confidence.zlib", "wb") as fc:
        for i in range(n):
            fd.write(cd.compress(depth_frame(i).tobytes()))
            fc.write(cc.compress(conf_frame(i).tobytes()))
        if extra_bytes:
            fd.write(cd.compress(b"\0" * extra_bytes))
        fd.write(cd.flush())
        fc.write(cc.flush())


def rssi_at(walk: Walk, p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """dBm of every AP at ARKit point p (log-distance model with noise)."""
    d = np.linalg.norm(walk.aps - p, axis=1)
    return np.clip(np.round(-35 - 25 * np.log10(np.maximum(d, 0.5)) + rng.normal(0, 1.5, len(d))), -99, -20)


def write_wifi(path: Path, walk: Walk, *, width: int = 17, tz: str = "America/New_York", scan_every_s: float = 2.0,
               seed: int = 1, boot_utc_phone: float = START_UTC - 5000.0, ssid: str | tuple[str, ...] = "AirPennNet",
               extra_ssid_comma: bool = False, clock_shift_s: float = 0.0) -> Path:
    """A WiFiSignalCapturer CSV of ``walk``: ticks every ~1.05 s writing the previous scan's results.
    ``ssid``: every AP's network, or a tuple: AP j belongs to ``ssid[j % len(ssid)]``."""
    names = (ssid,) if isinstance(ssid, str) else tuple(ssid)
    rng = np.random.default_rng(seed)
    zi = ZoneInfo(tz)
    t0, t1 = walk.times[0] - walk.offset_s, walk.times[-1] - walk.offset_s  # phone clock
    scans = []  # (phone time of each AP's sighting, levels)
    s = t0 + 0.3
    while s < t1:
        cam = s + walk.offset_s
        lv = rssi_at(walk, walk.position_at(cam)[0], rng)
        seen = s + rng.uniform(-0.05, 0.05, len(lv))
        heard = lv > -95
        scans.append((seen, lv, heard))
        s += scan_every_s + rng.uniform(0.0, 0.35)
    rows = [HEADER17 + "," if width == 17 else HEADER12 + ","]
    tick = t0 + 0.5
    k = -1
    while tick < t1:
        while k + 1 < len(scans) and scans[k + 1][0].max() + 0.2 < tick:
            k += 1
        if k >= 0 and int(tick * 1000) % 21000 > 50:
            seen, lv, heard = scans[k]
            wt = datetime.fromtimestamp(math.floor(tick + clock_shift_s), tz=zi).strftime("%Y-%m-%d %H:%M:%S")
            for j in np.flatnonzero(heard):
                us = int(round((seen[j] - boot_utc_phone) * 1e6))
                name = names[j % len(names)] + (",x" if extra_ssid_comma and j == 0 else "")
                base = [wt, name, walk.bssids[j], str(int(lv[j])), str(us), "[WPA2-EAP-CCMP][ESS]", "0", "0", "1",
                        "5180" if j % 2 else "2437", "", ""]
                if width == 17:
                    base += ["", "", "4", "-1", "[a, b]" if j == 1 else "[]"]
                rows.append(",".join(base) + ",")
        tick += 1.05
    path.write_text("\n".join(rows) + "\n")
    return path


def conf_frame(i: int) -> np.ndarray:
    """The test confidence image of frame i (values 0..2)."""
    return ((np.arange(192 * 256) + i) % 3).astype(np.uint8).reshape(192, 256)
