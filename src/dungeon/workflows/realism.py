"""Realism check: the simulator's WiFi statistics next to the real Equad-01 table and the paper's Table 1.

The simulated side is :func:`dungeon.simulate.realism.sim_stats` (averaged over seeds); the real
side reads ``dungeonassistant/equad01_dataset.csv`` with the product's own reader and computes the
same statistics. ``dungeon simulate --realism`` prints :meth:`RealismResult.to_dict` (``--json``)
or its tables.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from dungeon.mapping.quality import DepthConsistency, depth_consistency
from dungeon.simulate.realism import (
    BINS, EQUAD_LIKE, EQUAD_WALK, PAPER_MEAN, PAPER_MEDIAN, Stats, holdout_w30, percentiles, rssi_hist, sim_stats,
)

#: the real table, under the shared data folder
EQUAD01_CSV = Path("dungeonassistant") / "equad01_dataset.csv"
#: the real LiDAR walk (3D Scanner App), under the shared data folder
REAL_LIDAR_WALK = Path("lidar_3dscannerapp") / "renaissance_corridor01"

#: where the simulation differs from the real table (printed under the comparison)
DIFFERENCES = [
    "both tables are built the same way: one row per ~1 s write tick repeating the last completed scan, "
    "its position joined by the second (phone vs iPad clock), the survey walked at Equad-01's measured "
    "0.47 m/s into and out of 40 % of the rooms it passes (the real survey is one tour with short detours); "
    "but the simulated positions are exact where the real ones carry residual ARKit drift",
    "at the simulator's default 1.2 m/s along the corridors only, the survey passes each corridor several "
    "times, which makes the hold-out easier (w30_median_at_1.2_m_s)",
    "the simulated survey covers only part of the corridor grid: later test walks (corridors only) are "
    "scored on their rows within 3 m of it (share per day reported)",
    "real multipath, AP load balancing and band steering are not modelled; APs are spread along "
    "corridors and in a share of the rooms",
    "the day-to-day change is a tuned model (tx drift, power steps, APs removed/moved, a growing "
    "furniture/people field), fitted to the paper's Table 1 medians rather than measured",
    "per-day errors here use true positions on both sides (no ARKit drift, no registration error); "
    "the demo adds the drift of raw ARKit poses"]


@dataclass(frozen=True)
class TableSummary:
    """The compared statistics of one WiFi table (simulated: averaged over seeds)."""

    aps_per_scan_median: float
    aps_per_scan_p10: float
    aps_per_scan_p90: float
    rssi_median: float
    rssi_hist: list[float]  # share per 5 dB bin of BINS
    repeat_share: float
    w30_median: float
    w30_mean: float


@dataclass(frozen=True)
class RealismResult:
    """Simulated vs real statistics and the paper's Table 1 figures."""

    seeds: list[int]
    simulated: TableSummary
    per_day: dict[int, dict[str, float]]  # day -> 1-NN error statistics of the test walks (m)
    w30_median_slow: float  # the W=30 s hold-out walking at Equad-01's 0.47 m/s (the main comparison)
    real: TableSummary | None  # None without the shared data
    paper_median_m: dict[int, float]
    paper_mean_m: dict[int, float]
    bins_dbm: list[int]
    w30_median_default_walk: float = float("nan")  # ... walking at the simulator's default 1.2 m/s
    lidar: LidarRealism | None = None  # simulated vs real depth (None when not asked)

    def to_dict(self) -> dict[str, Any]:
        """The JSON record of ``dungeon simulate --realism --json`` (keys are a stable interface)."""
        sim = {"seeds": list(self.seeds), **asdict(self.simulated), "per_day": self.per_day,
               "w30_median_at_0.47_m_s": self.w30_median_slow,
               "w30_median_at_1.2_m_s": self.w30_median_default_walk}
        out: dict[str, Any] = {"simulated": sim, "paper_median_m": self.paper_median_m,
                               "paper_mean_m": self.paper_mean_m, "bins_dbm": self.bins_dbm}
        if self.real is not None:
            out["real"] = asdict(self.real)
        if self.lidar is not None:
            out["lidar"] = self.lidar.to_dict()
        return out


@dataclass(frozen=True)
class LidarRealism:
    """Simulated depth next to the real 3D Scanner App walk's (``dungeon.mapping.quality.depth_consistency``)."""

    simulated: DepthConsistency
    real: DepthConsistency | None  # None without the shared data
    simulated_fps: float

    def to_dict(self) -> dict[str, Any]:
        """JSON record (``lidar`` in ``dungeon simulate --realism --json``)."""
        return {"simulated": self.simulated.as_dict(), "real": None if self.real is None else self.real.as_dict(),
                "simulated_fps": self.simulated_fps}


def lidar_compare(shared: Path | None, seed: int = 7, minutes: float = 1.0, fps: float = 5.0) -> LidarRealism:
    """The depth of a short simulated survey (``fps`` camera records a second, as the real walk's 5 Hz)
    against the real walk's: reprojection error of confident depth between nearby frames, and how
    much of a frame is confident. The simulated recording is written to a temporary folder and read
    back with the product's reader."""
    import tempfile

    from dungeon.recordings.lidar import read_lidar
    from dungeon.simulate.scenario import simulate_scenario

    with tempfile.TemporaryDirectory(prefix="dungeon-realism-") as tmp:
        sc = simulate_scenario(Path(tmp), seed=seed, days=(0,), minutes=minutes, walk={"fps": fps})
        sim = depth_consistency(read_lidar(sc.days[0].recording))
    real = None
    if shared is not None and (Path(shared) / REAL_LIDAR_WALK).is_dir():
        real = depth_consistency(read_lidar(Path(shared) / REAL_LIDAR_WALK))
    return LidarRealism(sim, real, fps)


def real_stats(shared: Path) -> Stats:
    """Statistics of the real Equad-01 table (``<shared>/dungeonassistant/equad01_dataset.csv``)."""
    from dungeon.recordings.dungeon_files import DungeonCsvReader

    d = DungeonCsvReader().read(Path(shared) / EQUAD01_CSV)
    X = d.rssi.astype(np.float64)
    pos, t = d.positions_arkit, d.times
    n = (~np.isnan(X)).sum(1)
    v = X[~np.isnan(X)]
    Xf = np.nan_to_num(X, nan=1.0)
    rep = float(np.mean(np.all(Xf[1:] == Xf[:-1], axis=1)))
    keep = ~np.isnan(t) & (n > 0)
    return Stats(aps_per_scan=percentiles(n[n > 0]), rssi_hist=rssi_hist(v), rssi_median=float(np.median(v)),
                 repeat_share=rep, w30=holdout_w30(X[keep], pos[keep], t[keep]))


def _summary(s: Stats) -> TableSummary:
    return TableSummary(
        aps_per_scan_median=s.aps_per_scan["median"], aps_per_scan_p10=s.aps_per_scan["p10"],
        aps_per_scan_p90=s.aps_per_scan["p90"], rssi_median=s.rssi_median, rssi_hist=s.rssi_hist,
        repeat_share=s.repeat_share, w30_median=s.w30["median"], w30_mean=s.w30["mean"])


def compare(shared: Path | None, seeds: Iterable[int] = (7, 8, 9, 10), minutes: float = 30.0,
            lidar: bool = False, **kw: Any) -> RealismResult:
    """Real vs simulated statistics (real part None if the shared data is missing).

    The simulated figures are averaged over ``seeds`` (one building, survey and test walks each)
    on an Equad-like 100 m x 80 m floor with a 30-minute survey; ``kw`` goes to ``sim_stats``.
    ``lidar``: also compare simulated depth with the real LiDAR walk (:func:`lidar_compare`).
    """
    seeds = list(seeds)
    kw.setdefault("building", EQUAD_LIKE)
    kw.setdefault("walk", dict(EQUAD_WALK))  # walk like the real survey (0.47 m/s, measured from its table)
    runs = [sim_stats(seed=s, minutes=minutes, **kw) for s in seeds]

    def mean(get) -> float:
        return float(np.mean([get(r) for r in runs]))

    sim = TableSummary(
        aps_per_scan_median=mean(lambda r: r.aps_per_scan["median"]),
        aps_per_scan_p10=mean(lambda r: r.aps_per_scan["p10"]),
        aps_per_scan_p90=mean(lambda r: r.aps_per_scan["p90"]),
        rssi_median=mean(lambda r: r.rssi_median),
        rssi_hist=np.mean([r.rssi_hist for r in runs], 0).round(4).tolist(),
        repeat_share=mean(lambda r: r.repeat_share),
        w30_median=mean(lambda r: r.w30["median"]), w30_mean=mean(lambda r: r.w30["mean"]))
    per_day = {d: {k: mean(lambda r, d=d, k=k: r.per_day[d][k]) for k in runs[0].per_day[d]}
               for d in sorted(runs[0].per_day)}
    fast = sim_stats(seed=seeds[0], minutes=minutes, days=(), building=kw["building"], radio=kw.get("radio"))
    real = None
    if shared is not None and (Path(shared) / EQUAD01_CSV).is_file():
        real = _summary(real_stats(Path(shared)))
    return RealismResult(seeds=seeds, simulated=sim, per_day=per_day, w30_median_slow=sim.w30_median, real=real,
                         paper_median_m=PAPER_MEDIAN, paper_mean_m=PAPER_MEAN, bins_dbm=BINS.tolist(),
                         w30_median_default_walk=fast.w30["median"],
                         lidar=lidar_compare(shared, seed=seeds[0]) if lidar else None)
