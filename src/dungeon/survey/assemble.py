"""Survey assembly: a WiFi capture and a MultiScan recording become paired fingerprints.

Steps: put both streams on the camera clock (``--clock-offset`` or estimated), keep fresh
readings, optionally filter SSIDs, aggregate into windows (default 1 s), interpolate the camera
position at each window's time (refusing gaps longer than ``max_gap_s``), and record for every
fingerprint a bound on its pairing error in seconds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np

from dungeon.config import Config, setting
from dungeon.errors import InputError
from dungeon.recordings.lidar import LidarRecording
from dungeon.recordings.wifi_csv import WifiCapture
from dungeon.survey.baseline import ExactSecondJoin, _stats, exact_second_join
from dungeon.survey.clock import ClockEstimate, check_overlap, estimate_offset
from dungeon.survey.pairing import interpolate, smoothed_speed
from dungeon.survey.windows import aggregate, filter_ssids
from dungeon.types import FingerprintTable, Scan, arkit_to_site


@dataclass(frozen=True)
class SurveyOptions(Config):
    """Pairing of a WiFi capture with a MultiScan recording (`dungeon ingest`)."""

    clock_offset_s: float | None = setting(
        None, help="Seconds added to phone times to get iPad times (default: estimate).", optional=True)
    window_s: float = setting(1.0, help="Aggregation window in seconds (0 = one fingerprint a scan).", ge=0)
    max_gap_s: float = setting(0.5, help="Refuse to interpolate across camera gaps longer than this (s).", gt=0)
    ssids: Sequence[str] | None = setting(None, help="Keep only these networks (default: all).", optional=True)
    offset_search_s: float = setting(5.0, help="Search +-this many seconds when estimating the offset.", gt=0)
    start_search_s: float = setting(
        30.0, help="Search +-this many seconds when the LiDAR recording's start was given by hand (--lidar-start).",
        gt=0)


@dataclass(frozen=True)
class PairingStats:
    """How a survey's scans got positions: counts, and the pairing error bound (s, m) of those paired."""

    wifi_ticks: int
    fresh_scans: int
    windows: int
    paired: int
    paired_fraction: float
    outside_trajectory: int  # windows outside the camera's time range
    refused_gap: int  # windows across a camera gap longer than max_gap_s
    max_gap_s: float
    bound_s_median: float | None
    bound_s_p95: float | None
    bound_s_max: float | None
    bound_m_median: float | None
    bound_m_p95: float | None
    bound_m_max: float | None

    def as_dict(self) -> dict:
        """JSON-ready (flat keys, as stored in a survey's meta)."""
        return asdict(self)


@dataclass
class Survey:
    """The paired fingerprints (site-frame axes, z up) and everything needed to judge them."""

    table: FingerprintTable
    pair_errors_s: np.ndarray
    clock: ClockEstimate
    stats: PairingStats
    baseline: ExactSecondJoin
    freqs: dict[str, int] = field(default_factory=dict)
    start_utc: float = float("nan")
    end_utc: float = float("nan")


def assemble(capture: WifiCapture, rec: LidarRecording, options: SurveyOptions | None = None) -> Survey:
    """Pair the capture's fresh scans with the recording's camera positions."""
    o = options or SurveyOptions()
    traj = rec.trajectory
    cam = (rec.start_utc, rec.end_utc)
    wifi = (capture.start_utc, capture.end_utc)
    check_overlap(wifi, cam, offset_s=o.clock_offset_s or 0.0, wifi_path=capture.path)
    scans = filter_ssids(capture.scans, o.ssids)
    if not scans:
        raise InputError(
            f"no fresh readings{' of SSID ' + ', '.join(o.ssids) if o.ssids else ''} in the capture",
            path=capture.path, field="SSID" if o.ssids else None,
        )
    if o.clock_offset_s is not None:
        clock = ClockEstimate(float(o.clock_offset_s), "given", 0.0)
    else:
        # a start given by hand is good to tens of seconds; the recording's own clock to a few
        search = o.start_search_s if rec.clock_info.get("method") == "given_start" else o.offset_search_s
        clock = estimate_offset(scans, traj, search_s=search)
        clock.uncertainty_s = min(clock.uncertainty_s, search) if np.isfinite(clock.uncertainty_s) else search
    shifted = [Scan(time=s.time + clock.offset_s, readings=tuple(
        r.__class__(r.bssid, r.rssi, r.ssid, r.freq, None if r.last_seen is None else r.last_seen + clock.offset_s)
        for r in s.readings), device=s.device) for s in scans]
    windows = aggregate(shifted, o.window_s)
    t = np.array([w.time for w in windows])
    ip = interpolate(traj, t, max_gap_s=o.max_gap_s)
    speed = smoothed_speed(traj, t)
    cam_unc = float(rec.clock_info.get("uncertainty_s", 0.0))
    if not np.isfinite(cam_unc):
        cam_unc = 1.0
    spread = np.array([w.spread_s for w in windows])
    # an estimated offset absorbs the phone's boot-time bias and the camera anchoring; a given one does not
    clock_unc = clock.uncertainty_s if clock.method == "estimated" else (
        clock.uncertainty_s + capture.boot_offset_uncertainty_s + cam_unc)
    bound = spread + np.where(np.isfinite(ip.gap_s), ip.gap_s / 2, 0) + clock_unc
    keep = ip.ok
    ssid_of = {r.bssid: r.ssid for s in scans for r in s.readings if r.ssid}
    bssids = sorted({b for w, k in zip(windows, keep) if k for b in w.rssi})
    col = {b: j for j, b in enumerate(bssids)}
    kept = [w for w, k in zip(windows, keep) if k]
    rssi = np.full((len(kept), len(bssids)), np.nan, dtype=np.float32)
    for i, w in enumerate(kept):
        for b, v in w.rssi.items():
            rssi[i, col[b]] = v
    n = len(kept)
    table = FingerprintTable(
        bssids=bssids, rssi=rssi, positions=arkit_to_site(ip.positions[keep]).reshape(-1, 3),
        floors=np.full(n, -1, dtype=np.int64), buildings=np.full(n, -1, dtype=np.int64),
        times=t[keep], ids=np.arange(n, dtype=np.int64), survey_ids=np.zeros(n, dtype=np.int64),
        devices=[capture.device] * n, ssids=ssid_of,
        meta={"clock": "camera", "window_s": o.window_s},
    )
    err_m = bound * np.nan_to_num(speed, nan=0.0)
    stats = PairingStats(
        wifi_ticks=int(capture.rows["ticks"]), fresh_scans=len(scans), windows=len(windows), paired=int(keep.sum()),
        paired_fraction=float(keep.mean()) if len(keep) else 0.0, outside_trajectory=int(ip.outside),
        refused_gap=int(ip.across_gap), max_gap_s=float(o.max_gap_s),
        **_stats("bound_s", bound[keep]), **_stats("bound_m", err_m[keep]),
    )
    baseline = exact_second_join(capture, rec, offset_s=clock.offset_s)
    return Survey(
        table=table, pair_errors_s=bound[keep], clock=clock, stats=stats, baseline=baseline,
        freqs=dict(capture.freqs), start_utc=max(wifi[0] + clock.offset_s, cam[0]), end_utc=min(wifi[1] + clock.offset_s, cam[1]),
    )
