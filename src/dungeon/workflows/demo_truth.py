"""The simulator's truth expressed in the demo's site frame (day 0's ARKit frame, z up).

Reads a simulated day's ``truth/`` folder (``transform.json``, ``clock.json``, ``poses.npz``,
``scans.npz``, written by :func:`dungeon.simulate.scenario.simulate_scenario`) and scores the
pipeline's estimates against it.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dungeon.errors import InputError, NotFoundError
from dungeon.simulate.scenario import Scenario
from dungeon.types import ARKIT_TO_SITE, arkit_to_site

#: 4x4 form of :func:`dungeon.types.arkit_to_site`
S4 = np.eye(4)
S4[:3, :3] = ARKIT_TO_SITE


def arkit_to_building(scenario: Scenario, day: int) -> np.ndarray:
    """The true 4x4 from day ``day``'s ARKit frame to the building frame."""
    return np.asarray(json.loads((scenario.day(day).truth / "transform.json").read_text())["arkit_to_building"])


def true_own_to_site(scenario: Scenario, day: int) -> np.ndarray:
    """True 4x4 from day ``day``'s own frame (its ARKit frame, z up) to the site frame (day 0's)."""
    return (S4 @ np.linalg.inv(arkit_to_building(scenario, 0)) @ arkit_to_building(scenario, day)
            @ np.linalg.inv(S4))


def ate_m(estimate: np.ndarray, truth: np.ndarray) -> float:
    """Absolute trajectory error: RMSE after the best rigid (rotation + translation) alignment."""
    a = np.asarray(estimate, float) - np.mean(estimate, axis=0)
    b = np.asarray(truth, float) - np.mean(truth, axis=0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return float(np.sqrt(((a @ r.T - b) ** 2).sum(axis=1).mean()))


@dataclass(frozen=True)
class MapError:
    """A map's trajectory against a simulated day's truth: ATE of the reported and the corrected poses."""

    raw_ate_m: float
    corrected_ate_m: float
    frames: int  # frames paired
    paired_by: str  # 'device clock' (uptime_ns in both) | 'row order' (a map written without uptime_ns)

    @property
    def ratio(self) -> float:
        """Corrected over raw ATE."""
        return self.corrected_ate_m / self.raw_ate_m if self.raw_ate_m > 0 else float("nan")

    def as_dict(self) -> dict:
        """Plain-JSON form (with the ratio)."""
        return asdict(self) | {"ratio": self.ratio}


def map_error(map_dir: str | Path, truth_dir: str | Path) -> MapError:
    """Score a `dungeon map` folder against the ``truth/`` folder of the simulated day it mapped.

    Rows are paired by the device clock (``uptime_ns`` in both ``poses.npz``), exactly: the map's
    timestamps are the recording's clock anchored to UTC (to a few hundredths of a second), the
    truth's ``poses.npz`` ``times_ns`` true UTC, off the iPad clock by ``clock.json``'s offset.
    """
    mp, tp = Path(map_dir) / "poses.npz", Path(truth_dir) / "poses.npz"
    for f in (mp, tp):
        if not f.is_file():
            raise NotFoundError("expected a poses.npz (a `dungeon map` folder and a simulated day's truth/)", path=f)
    m, t = np.load(mp), np.load(tp)
    if "uptime_ns" in m.files:
        _, i, j = np.intersect1d(np.asarray(m["uptime_ns"], np.int64), np.asarray(t["uptime_ns"], np.int64),
                                 return_indices=True)
        how = "device clock"
    elif len(m["camera_to_world"]) == len(t["true_c2w"]):
        i = j = np.arange(len(t["true_c2w"]))
        how = "row order"
    else:
        raise InputError(f"{mp} has no uptime_ns and {len(m['camera_to_world'])} rows for the truth's "
                         f"{len(t['true_c2w'])}: cannot pair its frames", path=mp, field="uptime_ns")
    if len(i) < 3:
        raise InputError(f"only {len(i)} frames of {mp} found in the truth: not a map of this day", path=mp,
                         field="uptime_ns")
    truth = np.asarray(t["true_c2w"])[j, :3, 3]
    return MapError(ate_m(np.asarray(m["reported"])[i, :3, 3], truth),
                    ate_m(np.asarray(m["camera_to_world"])[i, :3, 3], truth), int(len(i)), how)


def phone_minus_true_s(scenario: Scenario, day: int) -> float:
    """How far the phone's clock ran ahead of true time on day ``day`` (s)."""
    return float(json.loads((scenario.day(day).truth / "clock.json").read_text())["phone_clock_minus_true_s"])


def clock_error_s(scenario: Scenario, day: int, offset_s: float, tz: str, camera_start_utc: float | None = None) -> float:
    """An ingest's phone-to-camera offset minus the true one (s) for day ``day``.

    The true offset is the camera's clock minus the phone's less the WiFi reader's bias on the
    phone's boot time (its estimate minus the true boot), which the offset absorbs. The camera's
    clock is the iPad's (``clock.json``), or, for a recording placed in time by a given start
    (``camera_start_utc``, its first frame's UTC), that start's error against the true start.
    """
    from dungeon.recordings.base import get_reader

    dd = scenario.day(day)
    clock = json.loads((dd.truth / "clock.json").read_text())
    boot_bias = get_reader("wifi-csv").read(dd.wifi_csv, tz=tz).boot_offset_s - clock["phone_boot_epoch_s"]
    camera = (clock["ipad_clock_minus_true_s"] if camera_start_utc is None
              else camera_start_utc - clock["recording_start_true_epoch_s"])
    return float(offset_s - (camera - clock["phone_clock_minus_true_s"] - boot_bias))


def building_to_site(scenario: Scenario, pos_building: np.ndarray) -> np.ndarray:
    """Building-frame positions in the site frame."""
    T0 = arkit_to_building(scenario, 0)
    return arkit_to_site((np.asarray(pos_building, float) - T0[:3, 3]) @ T0[:3, :3])


def truth_in_site(scenario: Scenario, day: int, times_phone: np.ndarray) -> np.ndarray:
    """True positions (site frame) of a day's scans given their phone-clock times."""
    dd = scenario.day(day)
    clock = json.loads((dd.truth / "clock.json").read_text())
    poses = np.load(dd.truth / "poses.npz")
    t = poses["times_ns"] / 1e9
    tt = np.clip(np.asarray(times_phone) - clock["phone_clock_minus_true_s"], t[0], t[-1])
    pb = np.stack([np.interp(tt, t, poses["pos_building"][:, k]) for k in range(3)], 1)
    return building_to_site(scenario, pb)


def true_scan_positions(scenario: Scenario, day: int, scans: list[dict], approx_true_s: np.ndarray,
                        window_s: float = 15.0) -> np.ndarray:
    """Site-frame positions where the simulator generated each scan's RSSI (``truth/scans.npz``).

    Each query is matched to the simulated fresh scan within ``window_s`` of its approximate
    true time whose readings are nearest (exact for a one-scan fingerprint); NaN when none.
    This is the truth that includes the pairing error of the ingest (clock offset, scan timing).
    The position is where the scan's RSSI was generated (``pos_building_rssi``: its 2.4 GHz and
    5 GHz sweeps, 1.65 s and 0.7 s before the scan ends), not the scan's end, which lies about
    1.5 s further along the walk (scenarios written before that field: the scan's end).
    """
    z = np.load(scenario.day(day).truth / "scans.npz")
    col = {str(b): j for j, b in enumerate(z["bssids"])}
    sim = np.nan_to_num(np.asarray(z["rssi"], float), nan=-100.0)
    t_sim = np.asarray(z["times"], float)
    site = building_to_site(scenario, z["pos_building_rssi"] if "pos_building_rssi" in z.files else z["pos_building"])
    out = np.full((len(scans), 3), np.nan)
    for i, (scan, t) in enumerate(zip(scans, np.asarray(approx_true_s, float))):
        cand = np.flatnonzero(np.abs(t_sim - t) < window_s)
        if not len(cand):
            continue
        v = np.full(sim.shape[1], -100.0)
        for b, r in scan.items():
            if b in col:
                v[col[b]] = r
        out[i] = site[cand[np.argmin(np.abs(sim[cand] - v).mean(axis=1))]]
    return out


def phone_truth_in_site(scenario: Scenario, day: int, times_phone: np.ndarray) -> np.ndarray:
    """True site-frame positions of a phone-only walk's scans (``phoneNN/truth``) at their phone-clock
    times: where the nearest simulated scan's RSSI was generated (NaN beyond 1 s of any)."""
    pd = scenario.phone_day(day)
    clock = json.loads((pd.truth / "clock.json").read_text())
    z = np.load(pd.truth / "scans.npz")
    t_sim = np.asarray(z["times"], float)
    t = np.asarray(times_phone, float) - clock["phone_clock_minus_true_s"]
    j = np.clip(np.searchsorted(t_sim, t), 1, len(t_sim) - 1)
    j = np.where(np.abs(t - t_sim[j - 1]) <= np.abs(t_sim[j] - t), j - 1, j)
    out = building_to_site(scenario, z["pos_building_rssi"])[j]
    out[np.abs(t_sim[j] - t) > 1.0] = np.nan
    return out
