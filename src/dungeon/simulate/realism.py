"""The simulator's own WiFi statistics, for the realism check (``dungeon.workflows.realism``).

Computed: access points heard per scan (one SSID, as the original kept), the RSSI histogram,
the share of consecutive one-second rows that repeat the previous cached scan, the 1-NN error of
the day-0 survey against itself with a 30 s hold-out window (the README's Equad-01 protocol), and
the 1-NN error of later days' test walks (corridors only) against the day-0 survey (paper Table 1), on
their rows within :data:`SURVEYED_M` of the survey.
No depth is rendered: the radio and walk are the same as :func:`simulate_scenario` writes.
The comparison with the real Equad-01 table is :mod:`dungeon.workflows.realism`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from dungeon.simulate.building import BuildingParams, make_building
from dungeon.simulate.radio import RadioParams, make_radio_map
from dungeon.simulate.walker import WalkParams

#: The paper's Table 1 medians (m) by day, and the README's Equad-01 W = 30 s figure.
PAPER_MEDIAN = {1: 3.48, 2: 3.24, 10: 11.02}
PAPER_MEAN = {1: 4.06, 2: 4.28, 10: 12.05}
EQUAD_W30 = {"median": 5.70, "mean": 6.59}
BINS = np.arange(-100, -19, 5)


@dataclass
class Stats:
    """Summary statistics of one WiFi table (real or simulated)."""

    aps_per_scan: dict
    rssi_hist: list[float]  # share per 5 dB bin from -100 dBm
    rssi_median: float
    repeat_share: float
    w30: dict
    per_day: dict = field(default_factory=dict)  # day -> error stats (m)


def one_nn(db: np.ndarray, q: np.ndarray, fill: float = -100.0, exclude: np.ndarray | None = None) -> np.ndarray:
    """Index of the nearest database row (Euclidean on dBm, NaN -> fill) for every query."""
    a = np.nan_to_num(db, nan=fill).astype(np.float64)
    b = np.nan_to_num(q, nan=fill).astype(np.float64)
    d = (b**2).sum(1)[:, None] + (a**2).sum(1)[None] - 2 * b @ a.T
    if exclude is not None:
        d[exclude] = np.inf
    return np.argmin(d, axis=1)


def error_stats(e: np.ndarray) -> dict:
    """The paper's Table 1 statistics."""
    e = np.asarray(e, float)
    return {
        "n": int(len(e)),
        "mean": float(e.mean()),
        "std": float(e.std()),
        "median": float(np.median(e)),
        "max": float(e.max()),
        "min": float(e.min()),
        "p25": float(np.percentile(e, 25)),
        "p75": float(np.percentile(e, 75)),
    }


def rssi_hist(v: np.ndarray) -> list[float]:
    """Share of readings per 5 dB bin of :data:`BINS`."""
    h, _ = np.histogram(v, bins=BINS)
    return (h / max(1, h.sum())).round(4).tolist()


def holdout_w30(rssi: np.ndarray, pos: np.ndarray, t: np.ndarray, window: float = 30.0) -> dict:
    """1-NN error of a table against itself, rows within ``window`` s of the query held out."""
    heard = ~np.all(np.isnan(rssi), 1)
    rssi, pos, t = rssi[heard], pos[heard], t[heard]
    near = np.abs(t[:, None] - t[None]) <= window
    nn = one_nn(rssi, rssi, exclude=near)
    e = np.linalg.norm(pos[nn] - pos, axis=1)
    return {"median": float(np.median(e)), "mean": float(e.mean())}


def percentiles(n: np.ndarray) -> dict:
    """10th, 50th, 90th percentile and mean."""
    return {"p10": float(np.percentile(n, 10)), "median": float(np.median(n)), "p90": float(np.percentile(n, 90)),
            "mean": float(np.mean(n))}


@dataclass(frozen=True)
class Rows:
    """A simulated walk as the original's one-second table: cached scans at write ticks, positions joined by second."""

    rssi: np.ndarray  # (K, A) the last completed scan at each tick (NaN = not heard)
    pos: np.ndarray  # (K, 3) true position where the original's join puts the row (building frame)
    t: np.ndarray  # (K,) tick time (true UTC s)
    pose_t: np.ndarray  # (K,) true time of the joined position
    scan: np.ndarray  # (K,) index of the fresh scan each row repeats


def table_rows(w: Any, cols: np.ndarray, seed: int, day: int) -> Rows:
    """The rows of the original's ``dataset.csv`` for a simulated walk (FORMATS.md section 3).

    The app writes the last completed scan at every ~1 s tick; the original joined each row's
    write_time second (phone clock) with the iPad's trajectory second, so a row's position is where
    the surveyor was at that tick, shifted by the phone-iPad clock difference, while its readings
    were taken up to a few seconds before (caching and the channel sweep).
    """
    from dungeon.simulate.writers import tick_schedule

    ticks = tick_schedule(w.w0, w.w1, np.random.default_rng([seed, day, 5]))
    idx = np.searchsorted(w.scan_times, ticks, side="right") - 1
    ok = idx >= 0
    ticks, idx = ticks[ok], idx[ok]
    pose_t = np.clip(ticks + (w.phone_off - w.ipad_off), w.frame_times[0], w.frame_times[-1])
    pos = np.stack([np.interp(pose_t, w.frame_times, w.walk.pos_b[:, k]) for k in range(3)], 1)
    return Rows(w.rssi[idx][:, cols], pos, ticks, pose_t, idx)


def sim_stats(
    seed: int = 7,
    minutes: float = 30.0,
    days: Iterable[int] = (1, 2, 10),
    test_minutes: float = 5.0,
    building: dict | None = None,
    radio: dict | None = None,
    walk: dict | None = None,
    ssid: str = "DungeonNet",
    db_positions: str = "true",
) -> Stats:
    """The same statistics on a simulated survey (day 0) and later test walks."""
    from dungeon.simulate.scenario import day_start, wifi_walk
    from dungeon.simulate.writers import tick_schedule

    b = make_building(BuildingParams.from_overrides({"seed": seed, **(building or {})}))
    rm = make_radio_map(b, RadioParams.from_overrides(radio), seed=seed)
    wp = WalkParams.from_overrides({"fps": 5.0, **(walk or {})})
    t0 = 1701919514.0
    w = wifi_walk(b, rm, seed, 0, minutes, wp, t0)
    cols = np.array([s == ssid for s in w.radio.ssids])
    X = w.rssi[:, cols]
    n = (~np.isnan(X)).sum(1)
    v = X[~np.isnan(X)]
    rows = table_rows(w, cols, seed, 0)
    rep = float(np.mean(rows.scan[1:] == rows.scan[:-1]))
    w30 = holdout_w30(rows.rssi, rows.pos, rows.t)
    fresh = holdout_w30(X, w.scan_pos, w.scan_times)
    st = Stats(aps_per_scan=percentiles(n[n > 0]), rssi_hist=rssi_hist(v), rssi_median=float(np.median(v)),
               repeat_share=rep, w30={**w30, "fresh_scans_median": fresh["median"], "fresh_scans_mean": fresh["mean"]})
    db_bssids = [bs for bs, c in zip(w.radio.bssids, cols) if c]
    db, db_pos = rows.rssi, rows.pos
    if db_positions == "reported":  # the survey's fingerprints carry ARKit drift, as without post-closure
        T = w.walk.arkit_to_building
        rep_b = w.walk.reported_c2w[:, :3, 3] @ T[:3, :3].T + T[:3, 3]
        tt = np.clip(rows.pose_t, w.frame_times[0], w.frame_times[-1])
        db_pos = np.stack([np.interp(tt, w.frame_times, rep_b[:, k]) for k in range(3)], 1)
    twp = wp.replace(room_visits=0.0)  # test walks keep to the corridors
    for d in days:
        wd = wifi_walk(b, rm, seed, int(d), test_minutes, twp, day_start(t0, seed, int(d)))
        col = {bs: j for j, bs in enumerate(wd.radio.bssids)}
        qcols = np.array([bs in set(db_bssids) for bs in wd.radio.bssids])
        qr = table_rows(wd, qcols, seed, int(d))
        q = np.full((len(qr.rssi), len(db_bssids)), np.nan)
        names = [bs for bs, c in zip(wd.radio.bssids, qcols) if c]
        for j, bs in enumerate(db_bssids):
            if bs in col:
                q[:, j] = qr.rssi[:, names.index(bs)]
        heard = ~np.all(np.isnan(q), 1)
        gap = np.linalg.norm(qr.pos[:, None, :2] - rows.pos[None, :, :2], axis=-1).min(1)
        scored = heard & (gap <= SURVEYED_M)
        nn = one_nn(db, q[scored])
        e = np.linalg.norm(db_pos[nn] - qr.pos[scored], axis=1)
        st.per_day[int(d)] = {**error_stats(e), "surveyed_share": float(scored.sum() / max(1, heard.sum()))}
    return st


#: A later walk's rows farther than this from every survey row are outside the surveyed area and not
#: scored in the per-day errors (their share is reported): the paper's test walks stayed inside the
#: surveyed floor, while the simulated survey, walked like the real one, covers only part of the grid.
SURVEYED_M = 3.0
#: An Equad-01-like floor for the comparison (the real one spans about 100 m x 80 m).
EQUAD_LIKE = {"width": 100.0, "depth": 80.0, "corridors_x": 3, "corridors_y": 4}
#: ... walked like the real survey: 925 m in 1956 s of equad01_dataset.csv rows, 0.47 m/s, going into
#: rooms and out again as a LiDAR survey does (the real trajectory is one tour of the floor with short
#: detours; for 94 % of its rows the nearest row outside the +-30 s window is only 30-120 s away, a
#: median 2.2 m, and only 29 % have one within 1 m). A corridor-only walk at that pace passes each
#: corridor about twice (90 % of rows with a row outside the window within 0.5 m), a far easier
#: hold-out than the real one. ``room_visits`` 0.4 sits between the two fits on the calibration seeds
#: 1, 2, 11, 12, 21, 22 (0.3: that median distance 2.1 m, 40 % within 1 m, 30 s displacement 7.8 m; 0.5:
#: 2.7 m, 31 %, 6.3 m; real 2.2 m, 29 %, 6.3 m); chosen on the walk's geometry, not on the 1-NN error.
EQUAD_WALK = {"speed": 0.47, "room_visits": 0.4}
