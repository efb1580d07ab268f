"""Ageing study: how a fixed map decays month by month, and what a small targeted refresh buys.

For every month m of the UJI long-term dataset (protocol of ``../shared/data/README.md``: train on
``m/trn01``, test on ``m/tst01..05``, +100 -> -105 dBm, Euclidean 9-NN, floor = most common floor
of the neighbours, 75th percentile of the 2-D error):

- **fixed**: the month-01 map, never updated;
- **refreshed**: the previous month's refreshed map, plus at most ``budget`` of month m's training
  fingerprints. *Which* are re-collected is chosen by the product before month m's data is looked
  at: the previous month's test scans (a check walk with known positions) are localized against
  the previous refreshed map and pooled per grid cell (:func:`dungeon.freshness.changes.area_errors`).
  Strategy ``decay`` (default) re-walks only cells whose expected error grew by ``min_decay_m``
  since the map was new (month 01's check scans against month 01's map), largest growth first, so
  a map that has not aged costs nothing; ``worst`` spends the budget on the worst cells. The
  re-collected fingerprints supersede older ones within ``policy.radius_m``
  (:func:`dungeon.fingerprints.merge.plan_merge`), and with ``correct`` the per-AP changes they
  reveal (co-located pairs: consistent median shift, disappeared APs) are applied to the kept old
  fingerprints too (:func:`correct_old`); month m's test set is never used to choose;
- **same month**: a full map of month m (``m/trn01``).

``floor_hit_rate`` in the output is the fixed map's (the protocol's ageing figure); the refreshed
and same-month maps' rates are given beside it. Simulated multi-day scenarios run through the same
code (:mod:`dungeon.freshness.simulated`), with days in place of months.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from dataclasses import replace
from typing import TYPE_CHECKING, Callable

import numpy as np

from dungeon.config import Config, nested, setting
from dungeon.errors import InputError, NotFoundError
from dungeon.fingerprints.merge import MergePolicy, plan_merge, stack_tables
from dungeon.freshness.changes import ChangeParams, area_errors
from dungeon.freshness.traffic import ApHealth, ApHealthConfig, apply, densify, learn, only_columns
from dungeon.freshness.locate import errors_2d, knn_locate
from dungeon.types import FingerprintTable

if TYPE_CHECKING:
    from dungeon.localize.tuned import TunedLocalizer

_MONTH_RE = re.compile(r"^\d\d$")
TEST_SETS = (1, 2, 3, 4, 5)


@dataclass(frozen=True)
class RefreshPolicy(MergePolicy):
    """The ageing refresh's merge policy: re-collected fingerprints join the old ones (which take the
    per-AP changes they reveal) instead of superseding them (UJI long-term months 12-15: refreshed
    p75 median 3.34 m superseding within 1 m when a day newer, 3.26 m joining)."""

    radius_m: float = setting(1.0, help="a re-collected fingerprint supersedes older ones within this (m)", ge=0)
    min_age_gap_s: float = setting(1e15, help="only supersede when newer by at least this (s; default: never)", ge=0)


@dataclass(frozen=True)
class AgeingConfig(Config):
    """Knobs of the study; the defaults are the dataset's protocol and a 20 % refresh budget."""

    budget: float = setting(0.2, help="fraction of a month's training fingerprints re-collected", gt=0, le=1)
    k: int = setting(9, help="neighbours of the k-NN (protocol: 9)", ge=1)
    fill: float = setting(-105.0, help="dBm for a missing reading (protocol: -105)", le=0)
    cell_m: float = setting(2.0, help="area size (m) used to choose what to re-collect", gt=0)
    correct: bool = setting(True, help="apply the per-AP shifts the re-collection reveals to the kept old "
                                       "fingerprints (median shift of co-located pairs; disappeared APs removed)")
    min_correction_db: float = setting(2.0, help="smallest per-AP shift (dB) applied by the correction", ge=0)
    strategy: str = setting("decay", help="decay: only areas whose error grew (largest growth first); "
                                          "worst: the worst areas", choices=("decay", "worst"))
    min_decay_m: float = setting(1.0, help="growth of an area's expected error (m) that triggers a refresh", ge=0)
    traffic: bool = setting(True, help="learn per-AP health from unlabelled scans (the previous month's test "
                                       "scans and this month's training scans, positions never read)")
    health: ApHealthConfig = nested(ApHealthConfig, help="what the traffic teaches and what is applied (its k "
                                                         "and fill follow the study's)")
    default_localizer: bool = setting(True, help="also fit the product's default localizer on the fixed and "
                                                 "the refreshed map (the *_default_p75 columns)")
    guard: bool = setting(True, help="validate a refresh on held-back re-collected scans before publishing it")
    policy: MergePolicy = nested(RefreshPolicy, help="merge policy of the refresh")

    def validate(self) -> "AgeingConfig":
        """Bounds of every field (see :class:`dungeon.config.Config`); returns self."""
        super().validate()
        return self


@dataclass
class MonthResult:
    """One month's figures (errors in metres, 2-D, 75th percentile unless named)."""

    month: int
    fixed_p75: float
    fixed_traffic_p75: float  # the month-01 map + what earlier months' unlabelled test scans taught
    refreshed_p75: float
    same_month_p75: float
    refreshed_fraction: float
    floor_hit_rate: float  # of the fixed month-01 map (the protocol's ageing figure)
    refreshed_floor_hit_rate: float
    same_month_floor_hit_rate: float
    fixed_median: float
    refreshed_median: float
    same_month_median: float
    recollected: int  # training fingerprints re-collected this month
    refreshed_map_size: int
    refreshed_from_month: dict = field(default_factory=dict)  # month -> fingerprints in the refreshed map
    test_scans: int = 0
    vanished_aps: int = 0  # APs the traffic found gone (removed from the fixed map)
    refresh_refused: bool = False  # re-collected, but the guard kept the previous map (it would have got worse)
    guard: dict = field(default_factory=dict)  # held-back p75 of the previous and the candidate map
    fixed_default_p75: float | None = None  # the product's default localizer on the fixed map
    refreshed_default_p75: float | None = None  # ... on the refreshed map as served (traffic applied)
    shifted_aps: int = 0  # APs whose level offset the traffic corrected (fixed map)
    moved_aps: int = 0  # APs the traffic found moved (fixed map)
    appeared_aps: int = 0  # APs the traffic hears that the fixed map never did
    traffic_scans: int = 0  # unlabelled scans learnt from (0: no traffic)


@dataclass
class AgeingResult:
    """All months plus the config used."""

    months: list[MonthResult]
    config: AgeingConfig
    source: str = ""
    unit: str = "month"  # what a period is: 'month' (UJI) or 'day' (simulated scenarios)

    def to_dict(self) -> dict:
        """The acceptance JSON: ``{"months": [...], ...}``."""
        return {
            "months": [asdict(m) for m in self.months],
            "unit": self.unit,
            "config": asdict(self.config),
            "source": self.source,
            "total_recollected": int(sum(m.recollected for m in self.months)),
        }


def month_folders(root: str | Path) -> tuple[Path, list[Path]]:
    """The ``db`` folder and its month folders ``NN/``, each checked for the protocol's files."""
    p = Path(root)
    if not p.is_dir():
        raise NotFoundError("folder not found: expected the UJI long-term dataset (its db/ folder)", path=p)
    if (p / "db").is_dir() and not any(_MONTH_RE.match(d.name) for d in p.iterdir() if d.is_dir()):
        p = p / "db"
    months = sorted(d for d in p.iterdir() if d.is_dir() and _MONTH_RE.match(d.name))
    if not months:
        raise InputError("no month folders (01/, 02/, ...) found", path=p)
    for d in months:
        needed = ["trn01rss.csv", "trn01crd.csv"] + [f"tst{i:02d}{t}.csv" for i in TEST_SETS for t in ("rss", "crd")]
        missing = [n for n in needed if not (d / n).is_file()]
        if missing:
            raise InputError(
                f"month {d.name} lacks {', '.join(missing)}: the protocol trains on trn01 and tests on "
                "tst01..05 (rss and crd files each)", path=d)
    if months[0].name != "01" and not (p / "01").is_dir():
        raise InputError("no month 01 folder: the fixed map is month 01's", path=p)
    return p, months


def _with_ids(t: FingerprintTable, month: int) -> FingerprintTable:
    """Ids unique across months: month * 1_000_000 + row; survey id = month."""
    t.ids = month * 1_000_000 + np.arange(len(t), dtype=np.int64)
    t.survey_ids = np.full(len(t), month, dtype=np.int64)
    return t


def area_expected(
    db: FingerprintTable, verification: FingerprintTable, config: AgeingConfig
) -> dict[tuple[int, int, int], float]:
    """(floor, i, j) grid cell -> expected error of ``verification`` scans localized against ``db``."""
    located = knn_locate(db, verification, k=config.k, fill=config.fill)
    res = errors_2d(located, verification)
    ok = np.isfinite(res)
    params = ChangeParams(cell_m=config.cell_m, k=config.k, fill=config.fill)
    areas = area_errors(db, verification.positions[ok], verification.floors[ok], res[ok],
                        (located.floors == verification.floors)[ok], params)
    return {(a.floor, int(round(a.x0 / config.cell_m)), int(round(a.y0 / config.cell_m))): a.expected_m
            for a in areas if a.expected_m is not None}


def choose_refresh(
    current: FingerprintTable,
    verification: FingerprintTable,
    candidates: FingerprintTable,
    budget: float,
    config: AgeingConfig,
    baseline: dict[tuple[int, int, int], float] | None = None,
) -> np.ndarray:
    """Rows of ``candidates`` to re-collect: whole areas in order of need, within ``budget``.

    ``verification`` are scans with known positions taken *before* the refresh (e.g. last month's
    check walk); their residual against ``current`` gives each area's expected error. With
    ``baseline`` (the same per area when the map was new) and strategy ``decay``, only areas whose
    error grew by at least ``config.min_decay_m`` are re-collected, largest growth first (so a map
    that has not aged costs nothing); strategy ``worst`` takes the worst areas whatever their history.
    """
    limit = int(np.floor(budget * len(candidates) + 1e-9))
    if limit <= 0:
        return np.zeros(0, dtype=np.int64)
    now = area_expected(current, verification, config)
    if config.strategy == "decay" and baseline is not None:
        need = {c: e - baseline[c] for c, e in now.items() if c in baseline}
        need = {c: v for c, v in need.items() if v >= config.min_decay_m}
    else:
        need = now
    order = sorted(need, key=lambda c: (-need[c], c))
    cell = np.floor(candidates.positions[:, :2] / config.cell_m).astype(np.int64)
    chosen: list[int] = []
    for f, ci, cj in order:
        room = limit - len(chosen)
        if room <= 0:
            break
        rows = np.flatnonzero((candidates.floors == f) & (cell[:, 0] == ci) & (cell[:, 1] == cj))
        chosen.extend(rows[:room].tolist())
    return np.asarray(sorted(chosen), dtype=np.int64)


def correct_old(old: FingerprintTable, fresh: FingerprintTable, min_db: float = 2.0,
                params: ChangeParams | None = None, min_pairs: int = 10,
                min_agreement: float = 0.8, min_spread_m: float = 5.0) -> FingerprintTable:
    """``old`` with each AP's change (seen by ``fresh``, co-located pairs) applied everywhere.

    An AP's median shift is added to all old readings of it when at least ``min_db`` in size,
    seen in at least ``min_pairs`` pairs of which ``min_agreement`` agree in sign (a transmit
    power change acts on the whole field; a local change does not pass the test); an AP that
    disappeared is removed from the old fingerprints. Moved APs are left alone. Nothing is
    corrected when the fresh fingerprints span less than ``min_spread_m`` (one spot cannot tell a
    global change from a local one).
    """
    from dungeon.freshness.changes import ap_changes

    if len(fresh) == 0 or np.linalg.norm(np.ptp(fresh.positions[:, :2], axis=0)) < min_spread_m:
        return old

    changes, _ = ap_changes(old, fresh, params)
    rssi = old.rssi.copy()
    col = {b: j for j, b in enumerate(old.bssids)}
    for a in changes:
        j = col.get(a.bssid)
        if j is None:
            continue
        if a.status == "disappeared":
            rssi[:, j] = np.nan
        elif (a.status in ("shifted", "stable") and a.shift_db is not None and abs(a.shift_db) >= min_db
              and a.both >= min_pairs and (a.agreement or 0.0) >= min_agreement):
            rssi[:, j] = np.clip(rssi[:, j] + a.shift_db, -120.0, 0.0)
    out = old.subset(np.arange(len(old)))
    out.rssi = rssi
    return out


def _p75(e: np.ndarray) -> float:
    return round(float(np.percentile(e, 75)), 4)


def _evaluate(db: FingerprintTable, test: FingerprintTable, config: AgeingConfig) -> tuple[np.ndarray, float]:
    """2-D errors of the test scans the map can localize (a scan hearing no known AP is left out)."""
    located = knn_locate(db, test, k=config.k, fill=config.fill)
    e = errors_2d(located, test)
    ok = np.isfinite(e)
    if not ok.any():
        raise InputError("no test scan hears an access point of the map")
    return e[ok], float((located.floors == test.floors)[ok].mean())


def guard_refresh(current: FingerprintTable, fresh: FingerprintTable, config: AgeingConfig,
                  build: Callable[[FingerprintTable, FingerprintTable], FingerprintTable],
                  verification: FingerprintTable | None = None,
                  serve: Callable[[FingerprintTable], FingerprintTable] | None = None) -> tuple[bool, dict]:
    """Would refreshing ``current`` with ``fresh`` raise the error? (accepted, figures).

    The re-collected fingerprints are split by area (alternate grid cells): a candidate map is built
    from one half and both maps localize the other half (held back, never in the candidate). With
    too few re-collected scans for two halves, the candidate holds all of them. Both maps also
    localize ``verification`` (the previous check walk) when given. ``serve`` turns a map into what
    is served (e.g. the traffic's lesson applied) before it is scored. The refresh is accepted when
    the candidate's p75 is at most the current map's on every check.
    """
    serve = serve or (lambda t: t)
    cell = np.floor(fresh.positions[:, :2] / config.cell_m).astype(np.int64)
    held = ((cell[:, 0] + cell[:, 1]) % 2) == 1
    checks: list[tuple[str, FingerprintTable, FingerprintTable]] = []
    if held.sum() >= 10 and (~held).sum() >= 10:
        checks.append(("held-back re-collected scans", serve(build(current, fresh.subset(~held))), fresh.subset(held)))
    if verification is not None and len(verification) >= 10:
        checks.append(("previous check walk", serve(build(current, fresh)), verification))
    if not checks:
        return True, {"held_back": 0, "reason": "too few scans to validate"}
    served = serve(current)
    figures: dict = {"checks": []}
    ok = True
    for what, cand, test in checks:
        e_cur, _ = _evaluate(served, test, config)
        e_new, _ = _evaluate(cand, test, config)
        c = {"validated_on": what, "scans": int(len(test)), "current_p75": _p75(e_cur), "candidate_p75": _p75(e_new)}
        figures["checks"].append(c)
        ok = ok and c["candidate_p75"] <= c["current_p75"]
    return ok, figures


def _refresh(current: FingerprintTable, fresh: FingerprintTable, config: AgeingConfig) -> FingerprintTable:
    """``current`` with ``fresh`` merged in (and, with ``correct``, the old fingerprints corrected)."""
    if config.correct:
        current = correct_old(current, fresh, config.min_correction_db)
    plan = plan_merge(current, fresh, config.policy)
    pool = stack_tables([current, fresh])
    return pool.subset(np.isin(pool.ids, plan["members"]))


def unlabelled(table: FingerprintTable) -> FingerprintTable:
    """A copy of ``table`` without its positions and floors (traffic: what users' phones send)."""
    out = table.subset(np.arange(len(table)))
    out.positions = np.full_like(np.asarray(out.positions, float), np.nan)
    out.floors = np.full(len(out), -1, np.int64)
    return out


def learn_and_serve(db: FingerprintTable, traffic: FingerprintTable | None, recent: FingerprintTable | None,
                    config: AgeingConfig) -> tuple[FingerprintTable, ApHealth]:
    """``db`` as served after the traffic's lesson: vanished APs dropped, offsets applied, then
    (with ``health.densify``) the traffic scans added at the positions the cleaned map gives them."""
    if traffic is None or not config.traffic:
        return db, ApHealth()
    cfg = replace(config.health, k=config.k, fill=config.fill)
    health = learn(db, traffic, cfg, recent)
    served = apply(db, health)
    if cfg.densify:
        served = densify(served, traffic, cfg)
    return served, health


def default_localizer_fit(db: FingerprintTable) -> "TunedLocalizer":
    """The product's default localizer fitted on ``db``, answering every scan (no "far" unknowns:
    the protocol scores every test scan)."""
    from dungeon.localize.tuned import default_localizer  # noqa: PLC0415 - heavy, only when asked

    return default_localizer(unknown_far=False).fit(db)


def _default_p75_of(localizer: "TunedLocalizer", test: FingerprintTable) -> float:
    """p75 2-D error of a fitted localizer on ``test`` (scans hearing no map AP left out, as in 9-NN)."""
    a = localizer.predict_arrays(test)
    e = np.linalg.norm(np.asarray(a["positions"])[:, :2] - test.positions[:, :2], axis=1)
    e = e[np.isfinite(e)]
    if not len(e):
        raise InputError("no test scan hears an access point of the map")
    return _p75(e)


def run_ageing(
    periods: dict[int, tuple[FingerprintTable, FingerprintTable]],
    config: AgeingConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[MonthResult]:
    """The study over ``{period: (training table, test table)}`` (same AP columns, periods ascending).

    The first period's training table is the fixed map. Period numbers go in ``month``. The
    traffic of month m is the test scans of month m - 1 and the training scans of month m, both
    stripped of their positions (:func:`unlabelled`); the month's own training scans decide which
    APs vanished. The refreshed map holds only the APs the fixed map heard (an AP heard only by the
    re-collected rows would pull every query that hears it towards them); re-collected
    fingerprints are merged with the kept old ones, which take the per-AP changes they reveal.
    """
    config = (config or AgeingConfig()).validate()
    keys = sorted(periods)
    if not keys:
        raise InputError("no periods to study")
    train = {m: _with_ids(periods[m][0], m) for m in keys}
    test = {m: periods[m][1] for m in keys}
    first = keys[0]
    fixed = train[first]
    adopted = fixed.heard_columns()
    refreshed = fixed
    # each area's expected error when the map was new: the first period's check scans
    baseline = area_expected(fixed, test[first], config) if config.strategy == "decay" else None
    fixed_default = None
    out: list[MonthResult] = []
    for n, m in enumerate(keys):
        chosen = np.zeros(0, dtype=np.int64)
        refused, figures = False, {}
        traffic = recent = None
        if m != first:
            prev = keys[n - 1]
            recent = unlabelled(train[m])
            traffic = stack_tables([unlabelled(test[prev]), recent])
            chosen = choose_refresh(refreshed, test[prev], train[m], config.budget, config, baseline)
            if len(chosen):
                fresh = only_columns(train[m].subset(chosen), adopted)
                ok = True
                if config.guard:
                    ok, figures = guard_refresh(
                        refreshed, fresh, config, lambda c, f: _refresh(c, f, config), test[prev],
                        serve=lambda t: learn_and_serve(t, traffic, recent, config)[0])
                if ok:
                    refreshed = _refresh(refreshed, fresh, config)
                else:
                    refused = True
        fixed_traffic, health = learn_and_serve(fixed, traffic, recent, config)
        served, _ = learn_and_serve(refreshed, traffic, recent, config)
        e_fixed, fh_fixed = _evaluate(fixed, test[m], config)
        e_traffic, _ = _evaluate(fixed_traffic, test[m], config)
        e_ref, fh_ref = _evaluate(served, test[m], config)
        e_same, fh_same = _evaluate(train[m], test[m], config)
        defaults: dict = {}
        if config.default_localizer:
            fixed_default = fixed_default or default_localizer_fit(fixed)
            defaults = dict(fixed_default_p75=_default_p75_of(fixed_default, test[m]),
                            refreshed_default_p75=_default_p75_of(default_localizer_fit(served), test[m]))
        src, cnt = np.unique(refreshed.survey_ids, return_counts=True)
        out.append(MonthResult(
            month=m, fixed_p75=_p75(e_fixed), fixed_traffic_p75=_p75(e_traffic), refreshed_p75=_p75(e_ref),
            same_month_p75=_p75(e_same),
            refreshed_fraction=round(len(chosen) / len(train[m]), 4), floor_hit_rate=round(fh_fixed, 4),
            refreshed_floor_hit_rate=round(fh_ref, 4), same_month_floor_hit_rate=round(fh_same, 4),
            fixed_median=round(float(np.median(e_fixed)), 4), refreshed_median=round(float(np.median(e_ref)), 4),
            same_month_median=round(float(np.median(e_same)), 4), recollected=int(len(chosen)),
            refreshed_map_size=int(len(refreshed)),
            refreshed_from_month={str(int(s)): int(c) for s, c in zip(src, cnt)}, test_scans=int(len(test[m])),
            vanished_aps=len(health.vanished), refresh_refused=refused, guard=figures,
            shifted_aps=len(health.shifted), moved_aps=len(health.moved), appeared_aps=len(health.appeared),
            traffic_scans=health.scans, **defaults,
        ))
        if progress:
            progress(n + 1, len(keys))
    return out


def uji_periods(root: str | Path) -> tuple[Path, dict[int, tuple[FingerprintTable, FingerprintTable]]]:
    """Month -> (trn01, tst01..05) of the UJI long-term dataset under ``root`` (files checked first)."""
    from dungeon.recordings.base import get_reader

    db_root, folders = month_folders(root)
    months = [int(d.name) for d in folders]
    data = get_reader("uji-longterm").read(db_root, months=months)
    return db_root, {m: (data.train(m, numbers=[1]), data.test(m, numbers=list(TEST_SETS))) for m in months}


def ageing_study(
    root: str | Path,
    config: AgeingConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> AgeingResult:
    """Run the study on every month folder under ``root`` (UJI long-term layout) or a simulated scenario."""
    config = (config or AgeingConfig()).validate()
    from dungeon.freshness.simulated import is_scenario, scenario_periods

    if is_scenario(root):
        periods = scenario_periods(root)
        return AgeingResult(run_ageing(periods, config, progress), config, source=str(root), unit="day")
    db_root, periods = uji_periods(root)
    return AgeingResult(run_ageing(periods, config, progress), config, source=str(db_root))


def plot_ageing(result: AgeingResult, path: str | Path) -> Path:
    """The three p75 curves over the months (and the refreshed fraction) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ms = [r.month for r in result.months]
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(ms, [r.fixed_p75 for r in result.months], "o-", label=f"fixed first-{result.unit} map")
    ax.plot(ms, [r.refreshed_p75 for r in result.months], "s-",
            label=f"refreshed (≤{result.config.budget:.0%} re-collected a {result.unit})")
    ax.plot(ms, [r.same_month_p75 for r in result.months], "^-", label=f"full same-{result.unit} map")
    ax.set_ylabel("75th percentile 2-D error (m)")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Fingerprint ageing")
    ax2.bar(ms, [100 * r.refreshed_fraction for r in result.months], color="tab:orange")
    ax2.set_ylabel("re-collected (%)")
    ax2.set_xlabel(result.unit)
    ax2.set_xticks(ms)
    fig.tight_layout()
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p
