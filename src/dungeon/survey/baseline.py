"""The original DungeonAssistant pairing, for comparison: an exact-second string join.

It averaged ``level`` per (BSSID, write_time) over every row (cached repeats included), rounded
camera times (first ``timestamp_unix`` + uptime deltas, no sub-second) to whole seconds, averaged
positions per second, and joined on the second. Here each joined row's error is measured against
our best estimate of when its readings were actually taken (their last-seen times).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from dungeon.recordings.lidar import LidarRecording
from dungeon.recordings.wifi_csv import WifiCapture
from dungeon.survey.pairing import interpolate


@dataclass(frozen=True)
class ExactSecondJoin:
    """How the original app's exact-second join pairs a capture: rows joined and their errors (s, m)."""

    ticks: int
    rows_joined: int
    error_s_median: float | None
    error_s_p95: float | None
    error_s_max: float | None
    error_m_median: float | None
    error_m_p95: float | None
    error_m_max: float | None

    def as_dict(self) -> dict:
        """JSON-ready (flat keys, as stored in a survey's meta)."""
        return asdict(self)


def exact_second_join(capture: WifiCapture, rec: LidarRecording, *, offset_s: float = 0.0) -> ExactSecondJoin:
    """Rows the original join would produce and how far (s, m) each is from its readings' time."""
    sub = float(rec.clock_info.get("subsecond_offset_s", 0.0) or 0.0)
    orig_s = rec.times_ns.astype(np.float64) * 1e-9 - sub  # the original's anchoring
    sec = np.floor(orig_s).astype(np.int64)
    uniq, inv = np.unique(sec, return_inverse=True)
    sums = np.zeros((len(uniq), 3))
    np.add.at(sums, inv, rec.camera_to_world[:, :3, 3])
    counts = np.bincount(inv, minlength=len(uniq))
    mean_pos = sums / counts[:, None]
    by_sec = {int(s): i for i, s in enumerate(uniq)}
    traj = rec.trajectory
    err_s, err_m = [], []
    matched = 0
    for tick in capture.ticks:
        i = by_sec.get(int(round(tick.time)))  # write_time seconds read as camera seconds
        if i is None:
            continue
        matched += 1
        seen = [r.last_seen for r in tick.readings if r.last_seen is not None]
        measured = float(np.median(seen)) + offset_s  # on the camera clock
        assigned = uniq[i] + 0.5 + sub  # the mean time of the frames averaged, true camera clock
        err_s.append(abs(assigned - measured))
        p = interpolate(traj, np.array([measured]), max_gap_s=np.inf).positions[0]
        err_m.append(float(np.linalg.norm(mean_pos[i] - p)) if np.all(np.isfinite(p)) else np.nan)
    return ExactSecondJoin(ticks=len(capture.ticks), rows_joined=matched, **_stats("error_s", np.asarray(err_s)),
                           **_stats("error_m", np.asarray(err_m)))


def _stats(name: str, v: np.ndarray) -> dict:
    v = v[np.isfinite(v)]
    if not v.size:
        return {f"{name}_median": None, f"{name}_p95": None, f"{name}_max": None}
    return {
        f"{name}_median": float(np.median(v)),
        f"{name}_p95": float(np.quantile(v, 0.95)),
        f"{name}_max": float(v.max()),
    }
