"""Clock sync between the phone (WiFi) and the iPad (camera): placing the LiDAR recording in time,
overlap check and offset estimate.

Convention: ``offset_s`` is added to phone times to put them on the camera clock
(``camera_time = phone_time + offset_s``).

A LiDAR recording is placed in time (its camera clock made UTC) by, in order: a start time the
user gives (``--lidar-start``, :func:`parse_start`), else its own wall clock (MultiScan's
``timestamp_unix`` or recording id, a 3D Scanner App export's ``gpsTime``); one with neither
(Stray Scanner, a 3D Scanner App export without a location fix) is refused by
:func:`place_in_time` with what to pass. The offset estimate then refines the placement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Sequence
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np

from dungeon.errors import AlignmentError, ConfigError, InputError
from dungeon.survey.pairing import interpolate
from dungeon.types import Scan, Trajectory

if TYPE_CHECKING:
    from dungeon.recordings.lidar import LidarRecording

#: how the apps are named in messages
APP_NAMES = {"multiscan": "MultiScan", "3dscannerapp": "3D Scanner App", "strayscanner": "Stray Scanner"}
START_EXAMPLE = "2023-12-06T22:25:14-05:00"


def parse_start(text: str, tz: str | None = None) -> float:
    """UTC seconds of a start time: ISO 8601 (``2023-12-06T22:25:14-05:00``, ``...Z``, a space for ``T``;
    without an offset it is local time in ``tz``) or epoch seconds. ConfigError naming ``lidar_start``."""
    t = text.strip()
    try:
        v = float(t)
    except ValueError:
        pass
    else:
        if math.isfinite(v) and v > 0:
            return v
        raise ConfigError(f"--lidar-start {text!r}: expected a positive number of epoch seconds or an ISO time like "
                          f"{START_EXAMPLE}", field="lidar_start")
    try:
        d = datetime.fromisoformat(t.replace("z", "Z"))
    except ValueError:
        raise ConfigError(f"--lidar-start {text!r}: expected an ISO time with its zone like {START_EXAMPLE} "
                          "(or epoch seconds)", field="lidar_start") from None
    if d.tzinfo is None:
        if not tz:
            raise ConfigError(f"--lidar-start {text!r} has no UTC offset and no --tz was given: write it like "
                              f"{START_EXAMPLE}", field="lidar_start")
        try:
            d = d.replace(tzinfo=ZoneInfo(tz))
        except (ZoneInfoNotFoundError, ValueError):
            raise ConfigError(f"unknown time zone {tz!r}", field="tz") from None
    return d.timestamp()


def place_in_time(rec: "LidarRecording", start_utc: float | None) -> "LidarRecording":
    """The recording with UTC camera times: from ``start_utc`` when given, else its own clock.

    A recording with no wall clock of its own and no ``start_utc`` is refused (InputError saying
    to pass ``--lidar-start``); nothing else is changed.
    """
    if start_utc is not None:
        before = rec.clock_info.get("method")
        placed = rec.with_start(float(start_utc), method="given_start", uncertainty_s=0.0,
                                replaced=before if before != "unanchored" else None)
        placed.warnings = [w for w in rec.warnings if "no wall clock" not in w]  # it has one now
        return placed
    if rec.anchored:
        return rec
    app = APP_NAMES.get(rec.app, rec.app)
    raise InputError(
        f"the {app} recording {rec.id!r} has no wall-clock time (its times count from the device's boot), so it "
        f"cannot be paired with the WiFi capture: pass --lidar-start with the moment the recording started, e.g. "
        f"--lidar-start {START_EXAMPLE} (read off the WiFi phone's clock when you pressed record; the clock "
        "estimate refines it by up to --start-search seconds)", path=rec.source_path, field="lidar_start")


def _iso(t: float) -> str:
    return datetime.fromtimestamp(t, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def check_overlap(
    wifi: tuple[float, float], camera: tuple[float, float], *, offset_s: float = 0.0,
    wifi_path: str | Path | None = None, min_overlap_s: float = 1.0,
) -> float:
    """Seconds of overlap of the two time ranges; AlignmentError naming a likely cause when none."""
    w0, w1 = wifi[0] + offset_s, wifi[1] + offset_s
    c0, c1 = camera
    overlap = min(w1, c1) - max(w0, c0)
    if overlap >= min_overlap_s:
        return float(overlap)
    shift = ((c0 + c1) - (w0 + w1)) / 2
    hours = shift / 3600
    hint = ""
    if abs(hours) >= 0.5:
        hint = f" (they are {hours:+.2f} h apart: wrong --tz?)"
    raise AlignmentError(
        f"WiFi capture {_iso(w0)} .. {_iso(w1)} and camera recording {_iso(c0)} .. {_iso(c1)} do not overlap"
        f"{hint}: expected the two devices to record the same walk",
        path=wifi_path, field="tz",
    )


@dataclass
class ClockEstimate:
    """The phone-to-camera offset, how it was obtained, and its uncertainty (s)."""

    offset_s: float
    method: str
    uncertainty_s: float
    curve: list[tuple[float, float]] = field(default_factory=list)
    note: str = ""

    def as_dict(self) -> dict:
        """JSON-ready summary (without the full curve)."""
        return {"offset_s": self.offset_s, "method": self.method, "uncertainty_s": self.uncertainty_s, "note": self.note}


def estimate_offset(
    scans: Sequence[Scan], traj: Trajectory, *, search_s: float = 5.0, step_s: float = 0.1,
    k: int = 3, exclude_s: float = 20.0, fill: float = -100.0, near_m: float = 1.5, min_near_pairs: int = 8,
) -> ClockEstimate:
    """Offset that brings signal-alike scans (far apart in time) together in space.

    For each scan, its ``k`` nearest scans in signal space among those more than ``exclude_s``
    away in time are fixed once; for each candidate offset the positions are re-interpolated
    and the cost is one minus the mean closeness ``exp(-d^2 / 2 near_m^2)`` of these pairs: only
    the pairs that come together (true revisits, walked in other directions) move it, whereas a
    median over every pair followed the geometry of the many signal-alike pairs that are metres
    apart (a realistic radio) and drifted to the edge of the search. The offset counts as
    identified only when at least ``min_near_pairs`` pairs come within ``2 near_m`` at the best
    offset and that offset lies inside the search range; otherwise (a short walk that never
    revisits a place, a flat curve) the wall clocks are trusted: offset 0, method ``assumed``.
    """
    if len(scans) < 10:
        return ClockEstimate(0.0, "assumed", float("inf"), note="too few scans to estimate; assumed 0")
    bssids = sorted({r.bssid for s in scans for r in s.readings})
    col = {b: j for j, b in enumerate(bssids)}
    x = np.full((len(scans), len(bssids)), fill, dtype=np.float32)
    for i, s in enumerate(scans):
        for r in s.readings:
            x[i, col[r.bssid]] = r.rssi
    t = np.array([s.time for s in scans])
    sq = (x.astype(np.float64) ** 2).sum(1)
    d = sq[:, None] + sq[None, :] - 2 * x.astype(np.float64) @ x.T.astype(np.float64)
    d[np.abs(t[:, None] - t[None, :]) < exclude_s] = np.inf
    kk = min(k, len(scans) - 1)
    nn = np.argsort(d, axis=1)[:, :kk]
    valid = np.isfinite(np.take_along_axis(d, nn, axis=1))
    offsets = np.arange(-search_s, search_s + step_s / 2, step_s)
    costs, near = [], []
    for o in offsets:
        p = interpolate(traj, t + o, max_gap_s=np.inf).positions
        dist = np.linalg.norm(p[:, None, :] - p[nn], axis=2)
        m = valid & np.isfinite(dist)
        if m.sum() < 10:
            costs.append(np.nan)
            near.append(0)
            continue
        costs.append(1.0 - float(np.mean(np.exp(-0.5 * (dist[m] / near_m) ** 2))))
        near.append(int((dist[m] < 2 * near_m).sum()))
    c = np.asarray(costs)
    curve = [(float(o), float(v)) for o, v in zip(offsets, c)]
    if np.all(~np.isfinite(c)):
        return ClockEstimate(0.0, "assumed", float("inf"), curve, "no revisits to estimate from; assumed 0")
    best = int(np.nanargmin(c))
    lo, hi = np.nanmin(c), np.nanmax(c)
    # uncertainty: the offsets whose cost is within 5 % of the range above the minimum
    within = offsets[np.isfinite(c) & (c <= lo + 0.05 * (hi - lo))]
    unc = float(max(step_s / 2, (within.max() - within.min()) / 2))
    if near[best] < min_near_pairs:
        return ClockEstimate(0.0, "assumed", float("inf"), curve,
                             f"only {near[best]} signal-alike scan pairs meet within {2 * near_m:g} m (need "
                             f"{min_near_pairs}): no revisits to estimate from; wall clocks trusted (offset 0)")
    edge = min(best, len(offsets) - 1 - best) < 2
    if edge or hi - lo < 0.05 * max(lo, 1e-6) or unc >= search_s * 0.8:
        why = f"best offset at the edge of +-{search_s:g} s" if edge else "cost curve flat"
        return ClockEstimate(0.0, "assumed", float("inf"), curve, f"{why}: offset not identifiable; assumed 0")
    return ClockEstimate(float(offsets[best]), "estimated", unc, curve)
