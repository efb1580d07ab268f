"""The benchmark protocols of ``../shared/data/README.md``, callable from code and the CLI.

Each ``run_*`` returns a :class:`ProtocolResult`: one row per (split, configuration) with the
Table 1 statistics, the reference figure where the README gives one, and the per-query errors
for plots. Configurations are ``(label, factory)`` pairs; the defaults compare the reference
k-NN, each improvement alone, the former fixed best configuration and the self-tuned default
(:func:`dungeon.localize.tuned.default_localizer`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dungeon.evaluation import datasets
from dungeon.evaluation.run import Evaluation, evaluate_tables
from dungeon.localize.knn import KNNLocalizer, best_localizer
from dungeon.localize.tuned import default_localizer

Factory = Callable[[], Any]
Progress = Callable[[str], None] | None

#: Reference figures (README): protocol -> split -> config label -> {metric: value}
REFERENCES: dict[str, dict[str, dict[str, dict[str, float]]]] = {
    "uji": {"validation": {"1-NN": {"mean_2d": 9.85, "building_hit_rate": 0.9955, "floor_hit_rate": 0.8974},
                           "5-NN": {"mean_2d": 8.87, "floor_hit_rate": 0.9010}}},
    "ms": {"F1": {"1-NN": {"mean_2d": 6.83, "median_2d": 5.49}, "5-NN": {"mean_2d": 6.46}},
           "F2": {"1-NN": {"mean_2d": 6.31, "median_2d": 4.95}, "5-NN": {"mean_2d": 5.83}}},
    "equad": {"W=30s": {"1-NN": {"mean_3d": 6.59, "median_3d": 5.70}}},
    "uji-longterm": {},  # 9-NN p75 about 3.4 m every month (no exact figure per month)
}
HEADLINE = {"uji": "mean_2d", "uji-longterm": "p75_2d", "ms": "mean_2d", "equad": "mean_3d"}


@dataclass(slots=True)
class ProtocolResult:
    """Rows of one protocol (each a metrics dict with split/config/reference) and errors."""

    name: str
    title: str
    headline: str
    rows: list[dict[str, Any]] = field(default_factory=list)
    errors: dict[str, np.ndarray] = field(default_factory=dict)
    times: dict[str, np.ndarray] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def add(self, split: str, label: str, ev: Evaluation, reference: dict[str, float] | None = None,
            **extra: Any) -> dict[str, Any]:
        """Record one evaluation."""
        row = {"protocol": self.name, "split": split, "label": label, **ev.metrics, **extra}
        if reference:
            row["reference"] = reference
            row["delta_vs_reference"] = {k: row[k] - v for k, v in reference.items() if k in row}
        self.rows.append(row)
        e = ev.errors_3d if self.headline.endswith("3d") else ev.errors_2d
        self.errors[f"{split} {label}"] = e
        self.times[f"{split} {label}"] = ev.times
        return row

    def series(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Errors and times per curve for plots (long-term: one curve per config and map)."""
        if self.name != "uji-longterm":
            return self.errors, self.times
        errs: dict[str, list] = {}
        tims: dict[str, list] = {}
        for row in self.rows:
            key = f"{row['label']} {row['map']} map"
            name = f"{row['split']} {row['label']}"
            errs.setdefault(key, []).append(self.errors[name])
            tims.setdefault(key, []).append(self.times[name])
        return ({k: np.concatenate(v) for k, v in errs.items()},
                {k: np.concatenate(v) for k, v in tims.items()})

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (rows only)."""
        return {"name": self.name, "title": self.title, "headline": self.headline,
                "rows": self.rows, "notes": self.notes}


def knn(k: int, fill: float, **kw: Any) -> Factory:
    """A factory for a plain k-NN (Euclidean on dBm unless overridden)."""
    return lambda: KNNLocalizer(k=k, fill=fill, **kw)


def improvement_configs(fill: float, k_ref: int = 1) -> list[tuple[str, Factory]]:
    """Reference 1-NN, each improvement alone, and the best configuration."""
    base = {"fill": fill}
    return [
        ("1-NN", knn(1, **base)),
        ("5-NN", knn(5, **base)),
        ("5-NN distance-weighted", knn(5, weights="distance", **base)),
        ("1-NN drop empty rows", knn(1, drop_empty_rows=True, **base)),
        ("1-NN powed", knn(1, transform="powed", **base)),
        ("1-NN exponential", knn(1, transform="exponential", **base)),
        ("best", best_localizer),
        ("default", default_localizer),
    ]


def _say(progress: Progress, msg: str) -> None:
    if progress is not None:
        progress(msg)


def _ref(proto: str, split: str, label: str) -> dict[str, float] | None:
    return REFERENCES.get(proto, {}).get(split, {}).get(label)


# ----------------------------------------------------------------------------- UJIIndoorLoc

def run_uji(root: str | Path | None = None, configs: Sequence[tuple[str, Factory]] | None = None,
            progress: Progress = None) -> ProtocolResult:
    """UJIIndoorLoc: train on trainingData, test on validationData (+100 -> fill), 2-D error."""
    res = ProtocolResult("uji", "UJIIndoorLoc: trainingData -> validationData (1,111 queries)", HEADLINE["uji"])
    _say(progress, "UJIIndoorLoc: reading")
    train, test = datasets.uji_indoorloc(root)
    for label, make in configs or improvement_configs(-105.0):
        _say(progress, f"UJIIndoorLoc: {label}")
        res.add("validation", label, evaluate_tables(make(), train, test), _ref("uji", "validation", label))
    return res


# ----------------------------------------------------------------------------- UJI long-term

def run_uji_longterm(root: str | Path | None = None, configs: Sequence[tuple[str, Factory]] | None = None,
                     months: Sequence[int] | None = None, progress: Progress = None) -> ProtocolResult:
    """Per month: train on trn01, test on tst01-05 (k=9, -105, p75 2-D, floor); plus ageing on month 01."""
    res = ProtocolResult("uji-longterm", "UJI long-term: same-month map and month-01 map (ageing)",
                         HEADLINE["uji-longterm"])
    _say(progress, "UJI long-term: reading")
    lt = datasets.uji_longterm(root)
    months = list(months or lt.months)
    cfgs = configs or [("9-NN", knn(9, -105.0)), ("1-NN", knn(1, -105.0)), ("best", best_localizer),
                       ("default", default_localizer)]
    for label, make in cfgs:
        first = make().fit(lt.train(months[0], numbers=[1]))
        for m in months:
            _say(progress, f"UJI long-term: {label} month {m:02d}")
            test = lt.test(m)
            same = first if m == months[0] else make().fit(lt.train(m, numbers=[1]))
            res.add(f"month {m:02d} same-month map", label, evaluate_tables(same, None, test, fit=False),
                    month=m, map="same-month")
            if m != months[0]:
                res.add(f"month {m:02d} month-{months[0]:02d} map", label,
                        evaluate_tables(first, None, test, fit=False), month=m, map=f"month-{months[0]:02d}")
    res.notes.append("Reference: 9-NN 75th-percentile error about 3.4 m in months 1-10 (month-01 map); "
                     "a same-month map stays near 3.3 m.")
    return res


# ----------------------------------------------------------------------------- MS Indoor 2020

def walk_split(table: Any, test_every: int = 5) -> np.ndarray:
    """Test mask of a floor's walks: traces in start-time order (``survey_ids`` = their index), every
    ``test_every``-th (index % n == n - 1) a test walk, the rest the database (the shared README's
    MS protocol). Used by ``dungeon evaluate --walks`` and ``dungeon replay``."""
    if table.survey_ids is None:
        from dungeon.errors import InputError

        raise InputError("the table has no walk (survey) ids: expected a floor of traces", field="survey_ids")
    n = int(test_every)
    if n < 2:
        from dungeon.errors import ConfigError

        raise ConfigError(f"test_every={test_every!r}: expected an integer >= 2", field="test_every")
    return (np.asarray(table.survey_ids) % n) == n - 1


def ms_split(table: Any) -> np.ndarray:
    """Test mask of the MS benchmark: :func:`walk_split` with every 5th walk a test walk."""
    return walk_split(table, 5)


def floor_walks(folder: str | Path, test_every: int = 5, fmt: str = "ms-trace") -> tuple[Any, Any]:
    """(database, test walks) of a floor folder of walks (:func:`walk_split`): MS-format traces, or
    GetSensorData logs (``fmt="getsensordata"``)."""
    from dungeon.recordings.base import get_reader

    table = get_reader(fmt).read(Path(folder)).to_fingerprints(fresh_within_s=2.0)
    table.meta.setdefault("source", str(folder))
    test = walk_split(table, test_every)
    return table.subset(~test), table.subset(test)


def run_ms(root: str | Path | None = None, floors: Sequence[str] = ("F1", "F2"),
           configs: Sequence[tuple[str, Factory]] | None = None, progress: Progress = None,
           by_day: bool = True) -> ProtocolResult:
    """MS Indoor 2020 site1: split by walk (every 5th path tests); and by day where dates differ."""
    res = ProtocolResult("ms", "MS Indoor 2020 site1: split by walk (every 5th path a test path)",
                         HEADLINE["ms"])
    cfgs = configs or improvement_configs(-100.0)
    for fl in floors:
        _say(progress, f"MS {fl}: reading traces")
        tab = datasets.ms_floor(fl, root)
        test = ms_split(tab)
        for label, make in cfgs:
            _say(progress, f"MS {fl}: {label}")
            res.add(fl, label, evaluate_tables(make(), tab.subset(~test), tab.subset(test)),
                    _ref("ms", fl, label))
        if by_day:
            day = np.floor((tab.times - 0.0) / 86400.0)  # UTC days
            days = np.unique(day)
            if len(days) > 1:
                last = day == days[-1]
                for label, make in cfgs[:1] + cfgs[-1:]:
                    res.add(f"{fl} by day (test = last day, {int(last.sum())} scans)", label,
                            evaluate_tables(make(), tab.subset(~last), tab.subset(last)))
    return res


# ----------------------------------------------------------------------------- Equad-01

def leave_out_window(loc: KNNLocalizer, query_times: np.ndarray, window_s: float) -> Callable[[int], Any]:
    """Exclusion for query i: the fitted rows within +-window_s seconds of its time."""
    t = loc.times_

    def exclude(i: int) -> np.ndarray | None:
        ti = query_times[i]
        if not np.isfinite(ti):
            return None
        return np.abs(t - ti) <= window_s

    return exclude


def run_equad(path: str | Path | None = None, window_s: float = 30.0,
              configs: Sequence[tuple[str, Factory]] | None = None,
              progress: Progress = None) -> ProtocolResult:
    """Equad-01: each row with WiFi is a query against the rows more than window_s away; 3-D error."""
    res = ProtocolResult("equad", f"Equad-01 (one survey): leave out +-{window_s:g} s around each query",
                         HEADLINE["equad"])
    _say(progress, "Equad-01: reading")
    tab = datasets.equad01(path)
    heard = (~np.isnan(tab.rssi)).any(axis=1)
    queries = tab.subset(heard)
    split = f"W={window_s:g}s"
    for label, make in configs or improvement_configs(-100.0):
        _say(progress, f"Equad-01: {label}")
        loc = make().fit(tab)
        ev = evaluate_tables(loc, None, queries, fit=False,
                             exclude=leave_out_window(loc, queries.times, window_s))
        res.add(split, label, ev, _ref("equad", split, label))
    res.notes.append(f"{int((~heard).sum())} rows without WiFi are not queries. The uncertainty is "
                     "calibrated on the same survey with the same +-30 s leave-out, so its coverage "
                     "here is not an independent check.")
    return res


PROTOCOLS: dict[str, Callable[..., ProtocolResult]] = {
    "uji": run_uji, "uji-longterm": run_uji_longterm, "ms": run_ms, "equad": run_equad,
}


def run_all(names: Sequence[str] | None = None, progress: Progress = None) -> list[ProtocolResult]:
    """Run the named protocols (default all four)."""
    return [PROTOCOLS[n](progress=progress) for n in (names or list(PROTOCOLS))]
