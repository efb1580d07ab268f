"""Realism check: simulated statistics next to the real Equad-01 table and the paper's Table 1.

Compared: access points heard per scan (one SSID, as the original kept), the RSSI histogram,
the share of consecutive one-second rows that repeat the previous cached scan, the 1-NN error of
the day-0 survey against itself with a 30 s hold-out window (the README's Equad-01 protocol), and
the 1-NN error of later days' test walks against the day-0 survey (paper Table 1).
No depth is rendered: the radio and walk are the same as :func:`simulate_scenario` writes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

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


def _hist(v: np.ndarray) -> list[float]:
    h, _ = np.histogram(v, bins=BINS)
    return (h / max(1, h.sum())).round(4).tolist()


def _w30(rssi: np.ndarray, pos: np.ndarray, t: np.ndarray, window: float = 30.0) -> dict:
    heard = ~np.all(np.isnan(rssi), 1)
    rssi, pos, t = rssi[heard], pos[heard], t[heard]
    near = np.abs(t[:, None] - t[None]) <= window
    nn = one_nn(rssi, rssi, exclude=near)
    e = np.linalg.norm(pos[nn] - pos, axis=1)
    return {"median": float(np.median(e)), "mean": float(e.mean())}


def real_stats(shared: Path) -> Stats:
    """Statistics of the real Equad-01 table (``../shared/data/dungeonassistant``)."""
    import pandas as pd

    path = Path(shared) / "dungeonassistant" / "equad01_dataset.csv"
    d = pd.read_csv(path)
    X = d.iloc[:, 4:].to_numpy(float)
    pos = d.iloc[:, :3].to_numpy(float)
    t = (pd.to_datetime(d["write_time"]) - pd.Timestamp("1970-01-01")).dt.total_seconds().to_numpy()
    n = (~np.isnan(X)).sum(1)
    v = X[~np.isnan(X)]
    Xf = np.nan_to_num(X, nan=1.0)
    rep = float(np.mean(np.all(Xf[1:] == Xf[:-1], axis=1)))
    keep = ~np.isnan(t) & (n > 0)
    return Stats(
        aps_per_scan=_pct(n[n > 0]), rssi_hist=_hist(v), rssi_median=float(np.median(v)), repeat_share=rep,
        w30=_w30(X[keep], pos[keep], t[keep]),
    )


def _pct(n: np.ndarray) -> dict:
    return {"p10": float(np.percentile(n, 10)), "median": float(np.median(n)), "p90": float(np.percentile(n, 90)),
            "mean": float(np.mean(n))}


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

    b = make_building(BuildingParams(**{"seed": seed, **(building or {})}))
    rm = make_radio_map(b, RadioParams(**(radio or {})), seed=seed)
    wp = WalkParams(**{"fps": 5.0, **(walk or {})})
    t0 = 1701919514.0
    w = wifi_walk(b, rm, seed, 0, minutes, wp, t0)
    cols = np.array([s == ssid for s in w.radio.ssids])
    X = w.rssi[:, cols]
    n = (~np.isnan(X)).sum(1)
    v = X[~np.isnan(X)]
    ticks = tick_schedule(w.w0, w.w1, np.random.default_rng([seed, 0, 5]))
    idx = np.searchsorted(w.scan_times, ticks, side="right") - 1
    seconds = np.floor(ticks)
    # consecutive one-second rows (missing seconds dropped, as in the dataset) repeating a scan
    rep = float(np.mean(idx[1:] == idx[:-1]))
    st = Stats(aps_per_scan=_pct(n[n > 0]), rssi_hist=_hist(v), rssi_median=float(np.median(v)),
               repeat_share=rep, w30=_w30(X, w.scan_pos, w.scan_times))
    del seconds
    db_bssids = [bs for bs, c in zip(w.radio.bssids, cols) if c]
    db = X
    db_pos = w.scan_pos
    if db_positions == "reported":  # the survey's fingerprints carry ARKit drift, as without post-closure
        T = w.walk.arkit_to_building
        rep = w.walk.reported_c2w[:, :3, 3] @ T[:3, :3].T + T[:3, 3]
        tt = np.clip(w.scan_times, w.frame_times[0], w.frame_times[-1])
        db_pos = np.stack([np.interp(tt, w.frame_times, rep[:, k]) for k in range(3)], 1)
    for d in days:
        wd = wifi_walk(b, rm, seed, int(d), test_minutes, wp, day_start(t0, seed, int(d)))
        col = {bs: j for j, bs in enumerate(wd.radio.bssids)}
        q = np.full((len(wd.rssi), len(db_bssids)), np.nan)
        for j, bs in enumerate(db_bssids):
            if bs in col:
                q[:, j] = wd.rssi[:, col[bs]]
        heard = ~np.all(np.isnan(q), 1)
        nn = one_nn(db, q[heard])
        e = np.linalg.norm(db_pos[nn] - wd.scan_pos[heard], axis=1)
        st.per_day[int(d)] = error_stats(e)
    return st


#: An Equad-01-like floor for the comparison (the real one spans about 100 m x 80 m).
EQUAD_LIKE = {"width": 100.0, "depth": 80.0, "corridors_x": 3, "corridors_y": 4}


def compare(shared: Path | None, seeds: Iterable[int] = (7, 8, 9, 10), minutes: float = 30.0, **kw) -> dict:
    """Real vs simulated statistics as one JSON-ready dict (real part omitted if no data).

    The simulated figures are averaged over ``seeds`` (one building, survey and test walks each)
    on an Equad-like 100 m x 80 m floor with a 30-minute survey.
    """
    kw.setdefault("building", EQUAD_LIKE)
    runs = [sim_stats(seed=s, minutes=minutes, **kw) for s in seeds]
    days = sorted(runs[0].per_day)
    sim = {
        "seeds": list(seeds),
        "aps_per_scan_median": float(np.mean([r.aps_per_scan["median"] for r in runs])),
        "aps_per_scan_p10": float(np.mean([r.aps_per_scan["p10"] for r in runs])),
        "aps_per_scan_p90": float(np.mean([r.aps_per_scan["p90"] for r in runs])),
        "rssi_median": float(np.mean([r.rssi_median for r in runs])),
        "rssi_hist": np.mean([r.rssi_hist for r in runs], 0).round(4).tolist(),
        "repeat_share": float(np.mean([r.repeat_share for r in runs])),
        "w30_median": float(np.mean([r.w30["median"] for r in runs])),
        "w30_mean": float(np.mean([r.w30["mean"] for r in runs])),
        "per_day": {d: {k: float(np.mean([r.per_day[d][k] for r in runs])) for k in runs[0].per_day[d]} for d in days},
    }
    slow = sim_stats(seed=next(iter(seeds)), minutes=minutes, days=(), walk={"speed": 0.47}, building=kw["building"])
    sim["w30_median_at_0.47_m_s"] = slow.w30["median"]
    out: dict = {"simulated": sim, "paper_median_m": PAPER_MEDIAN, "paper_mean_m": PAPER_MEAN, "bins_dbm": BINS.tolist()}
    if shared is not None and (Path(shared) / "dungeonassistant" / "equad01_dataset.csv").is_file():
        r = real_stats(Path(shared))
        out["real"] = {
            "aps_per_scan_median": r.aps_per_scan["median"], "aps_per_scan_p10": r.aps_per_scan["p10"],
            "aps_per_scan_p90": r.aps_per_scan["p90"], "rssi_median": r.rssi_median, "rssi_hist": r.rssi_hist,
            "repeat_share": r.repeat_share, "w30_median": r.w30["median"], "w30_mean": r.w30["mean"],
        }
    return out


DIFFERENCES = [
    "the simulated day-0 field is more distinctive than the real one: even walking at Equad-01's "
    "0.47 m/s the W=30 s hold-out gives ~2.3 m against the real 5.7 m (positions here are exact, "
    "the real table has ARKit drift and +-1 s pairing; real multipath, AP load balancing and band "
    "steering are not modelled; APs are spread evenly along corridors)",
    "at the default 1.2 m/s the survey passes each corridor several times, which makes the hold-out "
    "easier still",
    "slightly fewer APs per scan than the real table (about 13 vs 15, one SSID) and a few more "
    "readings near the -95..-90 dBm floor",
    "the day-to-day change is a tuned model (tx drift, power steps, APs removed/moved, a growing "
    "furniture/people field), fitted to the paper's Table 1 medians rather than measured; the "
    "day-10 tail is heavier than the paper's (mean and p75 above the paper's)",
    "per-day errors here use true positions on both sides (no ARKit drift, no registration error), "
    "which is why days 1-2 sit below the paper's 3.3 m; the demo adds the drift of raw ARKit poses",
]


def realism_table(res: dict) -> list:
    """Rich tables of :func:`compare`'s result."""
    from rich.table import Table

    sim, real = res["simulated"], res.get("real", {})
    t = Table(title="WiFi statistics: simulated (Equad-like floor, 30-min survey) vs real Equad-01")
    t.add_column("statistic")
    t.add_column("simulated", justify="right")
    t.add_column("real", justify="right")

    def row(name: str, key: str, fmt: str = "{:.2f}") -> None:
        t.add_row(name, fmt.format(sim[key]), fmt.format(real[key]) if key in real else "-")

    row("APs per scan, median (one SSID)", "aps_per_scan_median", "{:.1f}")
    row("APs per scan, 10th pct", "aps_per_scan_p10", "{:.1f}")
    row("APs per scan, 90th pct", "aps_per_scan_p90", "{:.1f}")
    row("RSSI median (dBm)", "rssi_median", "{:.1f}")
    row("repeated cached rows (share)", "repeat_share")
    row("1-NN W=30 s hold-out, median (m)", "w30_median")
    row("1-NN W=30 s hold-out, mean (m)", "w30_mean")
    t.add_row("1-NN W=30 s, median, walking 0.47 m/s like Equad-01", f"{sim['w30_median_at_0.47_m_s']:.2f}",
              f"{real['w30_median']:.2f}" if real else "-")
    h = Table(title="RSSI histogram (share per 5 dB bin)")
    h.add_column("bin (dBm)")
    h.add_column("simulated", justify="right")
    h.add_column("real", justify="right")
    bins = res["bins_dbm"]
    for i in range(len(bins) - 1):
        if sim["rssi_hist"][i] == 0 and (not real or real["rssi_hist"][i] == 0):
            continue
        h.add_row(f"{bins[i]}..{bins[i + 1]}", f"{sim['rssi_hist'][i]:.3f}", f"{real['rssi_hist'][i]:.3f}" if real else "-")
    d = Table(title="1-NN 3-D error of later test walks vs the day-0 survey (m)")
    for c in ("day", "sim median", "paper median", "sim mean", "paper mean", "sim p75"):
        d.add_column(c, justify="right")
    for day, s in sim["per_day"].items():
        d.add_row(str(day), f"{s['median']:.2f}", f"{res['paper_median_m'].get(int(day), float('nan')):.2f}",
                  f"{s['mean']:.2f}", f"{res['paper_mean_m'].get(int(day), float('nan')):.2f}", f"{s['p75']:.2f}")
    notes = Table(title="where the simulation differs", show_header=False)
    notes.add_column("")
    for n in DIFFERENCES:
        notes.add_row("- " + n)
    return [t, h, d, notes]
