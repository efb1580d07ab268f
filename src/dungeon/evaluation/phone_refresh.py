"""The phone-refresh protocol: how much of a re-survey's gain do phone-only walks recover?

On a floor of walks with true positions (MS Indoor 2020 traces), in start-time order:

- the first ``map_share`` of the walks are the **surveyed map** (their true positions);
- the next ``phone_share`` are **phone-only walks**: placed by :func:`dungeon.tracking.place.place_walk`
  (the default localizer fitted on the map, the map walks' motion calibration, the floor's walls);
  their waypoints are read only to score the placement afterwards;
- the rest are the **test** walks (fresh readings only, as ``dungeon evaluate --walks``).

The test error of the default localizer fitted on the map alone (``base``), on the map plus the
phone walks' scans at their true positions (``with_true``), and at their smoothed positions joined
by :func:`dungeon.fingerprints.estimated.join_estimated` (``with_estimated``);
``gain_recovered = (base - with_estimated) / (base - with_true)``. ``placement`` scores the placed
scans (``mean_2d``, the 68 % radius's ``coverage``) beside the map's localizer on the same scans
(``per_scan_mean_2d``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dungeon.config import Config, nested, setting
from dungeon.errors import ConfigError, InputError, WalkRefused
from dungeon.evaluation.metrics import summarize
from dungeon.evaluation.run import evaluate_tables
from dungeon.fingerprints.estimated import EstimatedPolicy, estimated_keep, join_estimated
from dungeon.fingerprints.merge import stack_tables

Progress = Callable[[str, int, int], None] | None


@dataclass(frozen=True)
class PhoneRefreshConfig(Config):
    """The phone-refresh protocol's split and the placement and join it measures."""

    map_share: float = setting(0.5, help="share of the walks (first by start time) that are the surveyed map",
                               gt=0, lt=1)
    phone_share: float = setting(0.3, help="share of the walks (next by start time) placed as phone-only walks",
                                 gt=0, lt=1)
    fresh_within_s: float = setting(2.0, help="readings last seen longer ago than this (s) are dropped", gt=0)
    join: EstimatedPolicy = nested(EstimatedPolicy)
    rounds: int = setting(1, help="placement rounds (tracking.place.place_walks): the walks placed surely "
                          "enough join the map, the others are placed again against it", ge=1)

    def validate(self) -> None:
        """The map and phone shares leave test walks."""
        super().validate()
        if not self.map_share + self.phone_share < 1:
            raise ConfigError("map_share + phone_share must be below 1 (the rest are the test walks)",
                              field="phone_share")


@dataclass
class PhoneRefreshResult:
    """One floor's figures (see the module docstring)."""

    floor: str
    walks: dict[str, int]
    base: dict[str, Any]
    with_true: dict[str, Any]
    with_estimated: dict[str, Any]
    placement: dict[str, Any]
    refused: dict[str, int] = field(default_factory=dict)

    @property
    def gain_recovered(self) -> float:
        """(base - with_estimated) / (base - with_true); NaN when the true walks gain nothing."""
        gain = self.base["mean_2d"] - self.with_true["mean_2d"]
        return (self.base["mean_2d"] - self.with_estimated["mean_2d"]) / gain if gain > 0 else math.nan

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures."""
        return {"floor": self.floor, "walks": self.walks, "base": self.base, "with_true": self.with_true,
                "with_estimated": self.with_estimated, "placement": self.placement,
                "gain_recovered": self.gain_recovered, "refused": self.refused}


def _split(n: int, cfg: PhoneRefreshConfig) -> tuple[int, int]:
    a = int(round(n * cfg.map_share))
    b = a + int(round(n * cfg.phone_share))
    return a, b


def run_phone_refresh(folder: str | Path, config: PhoneRefreshConfig | None = None, *,
                      progress: Progress = None, max_walks: int | None = None,
                      validation: bool = False) -> PhoneRefreshResult:
    """The protocol on one MS floor folder (``max_walks``: only the first walks by start time, for tests;
    ``validation``: the map walks alone, split again the same way, for choosing settings: the phone
    and test walks are not read)."""
    from dungeon.recordings.ms_trace import MsTraceReader, MsTraceSet
    from dungeon.tracking.calibrate import calibrate
    from dungeon.tracking.fused import FusedConfig
    from dungeon.tracking.place import PlaceConfig, place_walks, scans_table
    from dungeon.tracking.replay import WalkInput, calibration_walk, default_localizer, ms_walk_input
    from dungeon.tracking.walls import load_ms_floor

    cfg = config or PhoneRefreshConfig()
    folder = Path(folder)
    reader = MsTraceReader()
    if not reader.sniff(folder):
        raise InputError("expected an MS floor folder with path_data_files/ (e.g. site1/F1)", path=folder)
    say = progress or (lambda *_: None)
    say("reading traces", 0, 1)
    traces = reader.read(folder).traces[:max_walks]
    a, b = _split(len(traces), cfg)
    if validation:
        traces = traces[:a]
        a, b = _split(len(traces), cfg)
    map_tr, phone_tr, test_tr = traces[:a], traces[a:b], traces[b:]
    if not map_tr or not phone_tr or not test_tr:
        raise InputError(f"{len(traces)} walks give {len(map_tr)} map, {len(phone_tr)} phone and {len(test_tr)} "
                         "test walks: expected at least one of each", path=folder)
    fresh = cfg.fresh_within_s
    map_table = MsTraceSet(folder, map_tr).to_fingerprints(fresh_within_s=fresh)
    test_table = MsTraceSet(folder, test_tr).to_fingerprints(fresh_within_s=fresh)
    say("fitting the map's localizer", 0, 1)
    loc = default_localizer().fit(map_table)
    base = evaluate_tables(loc, None, test_table, fit=False).metrics
    calib = calibrate([w for w in map(calibration_walk, map_tr) if w is not None], FusedConfig())
    place_cfg = PlaceConfig(tracker=calib.apply(FusedConfig()), join=cfg.join, rounds=cfg.rounds)
    walls = load_ms_floor(folder)
    true_parts, est_parts, radii, truth, placed_xy, per_scan_xy = [], [], [], [], [], []
    phones, walks, firsts = [], [], []
    for tr in phone_tr:
        walk = ms_walk_input(folder, tr, fresh, True)
        if not len(walk.times):
            continue
        true_parts.append(scans_table(walk.scans, walk.truth, walk.times))
        walks.append(walk)
        phones.append(WalkInput(walk.name, walk.times, np.full_like(walk.truth, np.nan), walk.scans, walk.motions))
        firsts.append([loc.predict_one(s) for s in walk.scans])
    results = place_walks(phones, map_table, lambda t: default_localizer().fit(t), walls, place_cfg,
                          localizer=loc, estimates=firsts, progress=say)
    refused: dict[str, int] = {}
    for walk, estimates, placed in zip(walks, firsts, results):
        if isinstance(placed, WalkRefused):
            refused[placed.reason] = refused.get(placed.reason, 0) + 1
            continue
        ok = placed.placed
        est_parts.append(placed.table())
        radii.append(placed.uncertainty_m[ok])
        truth.append(walk.truth[ok])
        placed_xy.append(placed.positions[ok])
        per_scan_xy.append(np.array([e.position for e in estimates])[ok])
    say("placing the phone walks", len(phone_tr), len(phone_tr))
    say("refitting with the phone walks", 0, 1)
    with_true = evaluate_tables(default_localizer(), stack_tables([map_table, *true_parts]), test_table).metrics
    placement: dict[str, Any] = {"scans": 0, "mean_2d": math.nan, "per_scan_mean_2d": math.nan,
                                 "coverage": math.nan, "joined": 0}
    estimated_map = map_table
    if est_parts:
        radius = np.concatenate(radii)
        est = stack_tables(est_parts)
        estimated_map = join_estimated(map_table, est, radius, cfg.join)
        joined = estimated_keep(radius, cfg.join)
        t, p, q = np.vstack(truth), np.vstack(placed_xy), np.vstack(per_scan_xy)
        err = np.linalg.norm(p[:, :2] - t[:, :2], axis=1)
        placement = {"scans": int(len(err)), "mean_2d": summarize(p, t)["mean_2d"],
                     "per_scan_mean_2d": summarize(q, t)["mean_2d"],
                     "coverage": float(np.mean(err <= radius)),
                     "joined": int(joined.sum()),
                     "joined_mean_2d": float(np.mean(err[joined])) if joined.any() else math.nan}
    with_estimated = evaluate_tables(default_localizer(), estimated_map, test_table).metrics
    return PhoneRefreshResult(folder.name, {"map": len(map_tr), "phone": len(phone_tr), "test": len(test_tr)},
                              _short(base), _short(with_true), _short(with_estimated), placement, refused)


def _short(metrics: dict[str, Any]) -> dict[str, Any]:
    """The Table 1 figures of an evaluation (without the localizer's tuning report)."""
    return {k: v for k, v in metrics.items() if k not in ("tuning", "config")}


def pooled(results: list[PhoneRefreshResult]) -> dict[str, Any]:
    """Scan-weighted means over floors and the pooled gain recovered."""
    def mean(attr: str) -> float:
        rows = [getattr(r, attr) for r in results]
        n = sum(x["n"] for x in rows)
        return sum(x["mean_2d"] * x["n"] for x in rows) / n if n else math.nan

    base, true, est = mean("base"), mean("with_true"), mean("with_estimated")
    return {"base": {"mean_2d": base}, "with_true": {"mean_2d": true}, "with_estimated": {"mean_2d": est},
            "gain_recovered": (base - est) / (base - true) if base > true else math.nan}
