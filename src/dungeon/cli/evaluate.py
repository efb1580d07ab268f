"""CLI commands: ``dungeon evaluate`` (Table 1 on a train/test pair) and ``dungeon benchmark``."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer

from dungeon.cli.common import DataDirOpt, JsonOpt, console, out, print_json
from dungeon.errors import ConfigError
from dungeon.recordings.uji import DEFAULT_FLOOR_HEIGHT


def _load_table(path: Path, fmt: Optional[str], floor_height: float, tz: Optional[str]) -> Any:
    from dungeon.recordings.base import get_reader, guess_format

    fmt = fmt or guess_format(path)
    opts: dict[str, Any] = {}
    if tz and fmt in ("dungeon-csv", "wifi-csv"):
        opts["tz"] = tz
    rec = get_reader(fmt).read(path, **opts)
    if fmt in ("uji", "uji-longterm"):
        table = rec.to_fingerprints(floor_height=floor_height)
    else:
        table = rec.to_fingerprints()
    table.meta.setdefault("source", str(path))
    return fmt, table


def make_localizer(paper: bool, k: Optional[int], fill: Optional[float], p: Optional[float],
                   weights: Optional[str], transform: Optional[str], backend: str = "auto",
                   metric: Optional[str] = None) -> Any:
    """--paper, an explicit configuration (plain k-NN on dBm plus the options given), or the
    self-tuned default (no configuration option: chosen per site from the database alone)."""
    from dungeon.localize.knn import KNNLocalizer, paper_localizer
    from dungeon.localize.tuned import default_localizer

    explicit = {"k": k, "fill": fill, "p": p, "weights": weights, "transform": transform, "metric": metric}
    if not paper and all(v is None for v in explicit.values()):
        return default_localizer()
    loc = paper_localizer() if paper else KNNLocalizer()
    loc.set_params(**{n: v for n, v in explicit.items() if v is not None})
    loc.set_params(backend=backend)
    return loc


def evaluate(
    train: Optional[Path] = typer.Option(None, "--train", help="Database file (fingerprint table)."),
    test: Optional[Path] = typer.Option(None, "--test", help="Test file: queries with true positions."),
    walks: Optional[Path] = typer.Option(None, "--walks", help="A floor folder of walks (MS traces, or GetSensorData logs with --format getsensordata): every --test-every-th walk (start-time order) tests, the rest is the database."),
    test_every: int = typer.Option(5, "--test-every", help="With --walks: every n-th walk is a test walk."),
    fmt: Optional[str] = typer.Option(None, "--format", help="Reader format (guessed when omitted), e.g. uji, ms-trace."),
    k: Optional[int] = typer.Option(None, "--k", help="Neighbours (any configuration option: a plain k-NN on dBm instead of the self-tuned default)."),
    fill: Optional[float] = typer.Option(None, "--fill", help="dBm for an AP not heard."),
    p: Optional[float] = typer.Option(None, "--p", help="Minkowski exponent (2 = Euclidean)."),
    metric: Optional[str] = typer.Option(None, "--metric", help="minkowski (with --p) or sorensen."),
    weights: Optional[str] = typer.Option(None, "--weights", help="uniform, distance (inverse signal distance), distance2 or distance4 (its square / fourth power)."),
    transform: Optional[str] = typer.Option(None, "--transform", help="dbm, powed or exponential."),
    paper: bool = typer.Option(False, "--paper", help="The paper's setup: 1-NN, Euclidean, -100 fill, 3-D error."),
    floor_height: float = typer.Option(DEFAULT_FLOOR_HEIGHT, "--floor-height",
                                       help="Metres per floor when floors become z (UJI layouts)."),
    report: Optional[Path] = typer.Option(None, "--report", help="Write table.md/json and plots here."),
    site: Optional[str] = typer.Option(None, "--site", help="Use a stored site's current version as the database."),
    data_dir: Optional[Path] = DataDirOpt,
    tz: Optional[str] = typer.Option(None, "--tz", help="Timezone of local-time formats (dungeon-csv)."),
    backend: str = typer.Option("auto", "--backend", help="auto, sparse or brute (explicit configurations)."),
    phone_refresh: bool = typer.Option(False, "--phone-refresh",
                                       help="With --walks: the phone-refresh protocol (first 50 % of the walks the "
                                            "map, next 30 % placed as phone-only walks, last 20 % the test)."),
    as_json: bool = JsonOpt,
) -> None:
    """Localize every row of TEST against TRAIN (or a site, or a floor of walks) and print Table 1.

    Without configuration options the localizer is the self-tuned default (its choice and internal
    error are in the output under "tuning").
    """
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from dungeon.evaluation.report import write_report
    from dungeon.evaluation.run import check_same_columns, evaluate_tables

    sources = sum(x is not None for x in (train, site, walks))
    if sources != 1:
        raise ConfigError("give exactly one of --train FILE, --site NAME or --walks FLOOR_DIR", field="train")
    if walks is None and test is None:
        raise ConfigError("--test FILE is needed with --train or --site", field="test")
    if walks is not None and test is not None:
        raise ConfigError("--walks splits the floor itself: leave out --test", field="test")
    if walks is not None and fmt not in (None, "ms-trace", "getsensordata"):
        raise ConfigError(f"--walks reads walks (ms-trace or getsensordata): --format {fmt!r} is not supported with it",
                          field="format")
    if phone_refresh:
        if walks is None:
            raise ConfigError("--phone-refresh needs --walks FLOOR_DIR", field="phone-refresh")
        _phone_refresh(walks, as_json)
        return
    if not (floor_height > 0):
        raise ConfigError(f"--floor-height {floor_height}: expected metres > 0", field="floor-height")
    loc = make_localizer(paper, k, fill, p, weights, transform, backend, metric)
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                  console=console, transient=True, disable=not console.is_terminal) as prog:
        task = prog.add_task("reading the database", total=None)
        if walks is not None:
            from dungeon.evaluation.protocols import floor_walks

            db, tst = floor_walks(walks, test_every, fmt or "ms-trace")
        elif site is not None:
            from dungeon.fingerprints.store import SiteStore

            store = SiteStore.open(data_dir, site, readonly=True)
            try:
                db = store.load_table()
            finally:
                store.close()
            test_fmt, tst = _load_table(test, fmt, floor_height, tz)
        else:
            train_fmt, db = _load_table(train, fmt, floor_height, tz)
            prog.update(task, description="reading the test file")
            test_fmt, tst = _load_table(test, fmt or train_fmt, floor_height, tz)
            if train_fmt == "uji" and test_fmt == "uji":
                check_same_columns(db, tst)
        prog.update(task, description=f"fitting {loc.describe()}")
        loc.fit(db)
        prog.update(task, description=f"localizing {len(tst)} queries")
        ev = evaluate_tables(loc, None, tst, fit=False)
    m = dict(ev.metrics)
    m["train"] = str(train) if train else (f"site:{site}" if site else f"walks:{walks} (every {test_every}th walk tests)")
    m["test"] = str(test) if test else f"walks:{walks}"
    m["params"] = loc.get_params()
    m["floor_height"] = floor_height
    m["headline"] = "3d" if paper else "2d"
    if report is not None:
        write_report(report, [m], {m["config"]: ev.errors_3d if paper else ev.errors_2d},
                     ev.times,
                     title=f"{m['test']} against {m['train']}", extra={"params": m["params"]})
        m["report"] = str(report)
    if as_json:
        print_json(m)
        return
    _print_table([m], f"{Path(str(test or walks)).name} ({m['n']} queries) against {m['train']}")
    if "tuning" in m:
        t = m["tuning"]
        console.print(f"self-tuned ({t.get('scheme')} validation, {t.get('n_queries')} queries): "
                      f"{' + '.join(t.get('chosen', []))}; internal mean {t.get('internal_mean_m')} m "
                      f"(plain 1-NN {t.get('internal_1nn_mean_m')} m)")
        console.print(_learnt_line(t))
    if report is not None:
        console.print(f"report written to {report}")


def _phone_refresh(walks: Path, as_json: bool) -> None:
    """``--phone-refresh``: the protocol of :mod:`dungeon.evaluation.phone_refresh` on one floor."""
    from dungeon.cli.common import ProgressCallback, progress_bars
    from dungeon.evaluation.phone_refresh import run_phone_refresh

    with progress_bars() as bars:
        if as_json:
            bars.stop()
        result = run_phone_refresh(walks, progress=None if as_json else ProgressCallback(bars))
    s = result.summary()
    if as_json:
        print_json(s)
        return
    from rich.table import Table

    w = s["walks"]
    t = Table(title=f"{walks} phone refresh: {w['map']} map, {w['phone']} phone, {w['test']} test walks",
              caption=f"gain recovered {_f(s['gain_recovered'])}; refused walks: {s['refused'] or 'none'}")
    t.add_column("test error against")
    t.add_column("mean 2d", justify="right")
    for key, label in (("base", "the map alone"), ("with_true", "map + phone walks at their true positions"),
                       ("with_estimated", "map + phone walks placed by the smoother")):
        t.add_row(label, _f(s[key]["mean_2d"]))
    out.print(t)
    p = s["placement"]
    out.print(f"placement of {p['scans']} phone scans: smoothed {_f(p['mean_2d'])} m, per scan "
              f"{_f(p['per_scan_mean_2d'])} m; 68 % radius covers {_f(p['coverage'])}; {p['joined']} joined")


def _learnt_line(t: dict) -> str:
    """What the self-tuned default learnt from the site (its "tuning" report), one line."""
    parts = [f"member shares {t.get('member_shares')}"]
    if t.get("floor_classifier") == "vote+softmax":
        parts.append(f"floors: classifier share {t.get('floor_classifier_share')} beside the vote of "
                     f"{t.get('floor_vote_k')} neighbours (internal floor hit {t.get('internal_floor_hit_rate')})")
    u = t.get("uncertainty")
    if u:
        parts.append(f"68 % radius: coefficients {u.get('coefficients')} on log spread, nearest signal distance, "
                     f"member disagreement ({u.get('n_calibration')} held-out answers, in-sample coverage "
                     f"{u.get('in_sample_coverage')})")
    return "learnt: " + "; ".join(parts)


def _print_table(rows: list[dict], title: str) -> None:
    """Table 1 layout: statistics down, 3-D and 2-D error (m) across, one pair per configuration."""
    from rich.table import Table

    t = Table(title=title)
    t.add_column("statistic")
    for r in rows:
        t.add_column(f"{r.get('config', '')}\n3-D", justify="right")
        t.add_column("2-D", justify="right")
    for s in ("mean", "std", "median", "max", "min", "p25", "p75"):
        cells = [s + (" (pop.)" if s == "std" else "")]
        for r in rows:
            cells += [_f(r.get(f"{s}_3d")), _f(r.get(f"{s}_2d"))]
        t.add_row(*cells)
    for key, label in (("floor_hit_rate", "floor hit %"), ("building_hit_rate", "building hit %"),
                       ("coverage_measured", "errors inside uncertainty %")):
        cells = [label]
        for r in rows:
            cells += [_p(r.get(key)), ""]
        t.add_row(*cells)
    cells = ["queries (unknown)"]
    for r in rows:
        cells += [f"{r.get('n')} ({r.get('n_unknown', 0)})", ""]
    t.add_row(*cells)
    out.print(t)


def _f(v: Any) -> str:
    return "-" if v is None or v != v else f"{v:.2f}"


def _p(v: Any) -> str:
    return "-" if v is None or v != v else f"{100 * v:.1f}"


def register(app: typer.Typer) -> None:
    """Add this module's commands to `app`."""
    app.command("evaluate")(evaluate)
    app.command("benchmark")(benchmark)


def benchmark(
    only: Optional[str] = typer.Option(None, "--only", help="Comma-separated subset: uji,uji-longterm,ms,equad."),
    shared: Optional[Path] = typer.Option(None, "--data", envvar="DUNGEON_SHARED_DATA",
                                          help="Folder of the public datasets (default ../shared/data)."),
    report: Optional[Path] = typer.Option(None, "--report", help="Write one report folder per protocol here."),
    as_json: bool = JsonOpt,
) -> None:
    """Run the standard protocols on the public datasets and print one table per protocol."""
    import os

    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from dungeon.evaluation import protocols
    from dungeon.evaluation.report import write_report

    names = [n.strip() for n in only.split(",")] if only else list(protocols.PROTOCOLS)
    bad = [n for n in names if n not in protocols.PROTOCOLS]
    if bad:
        raise ConfigError(f"unknown protocol {bad[0]!r}: expected one of {', '.join(protocols.PROTOCOLS)}",
                          field="only")
    if shared is not None:
        os.environ["DUNGEON_SHARED_DATA"] = str(shared)
    results = []
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                  console=console, transient=True) as prog:
        task = prog.add_task("benchmark", total=None)
        for n in names:
            results.append(protocols.PROTOCOLS[n](progress=lambda msg: prog.update(task, description=msg)))
    if report is not None:
        for r in results:
            errors, times = r.series()
            write_report(report / r.name, [dict(row, config=f"{row['split']} | {row['label']}") for row in r.rows],
                         errors, times, title=r.title, extra={"notes": r.notes})
    if as_json:
        print_json({"protocols": [r.to_dict() for r in results]})
        return
    for r in results:
        _print_protocol(r)


def _print_protocol(r: Any) -> None:
    from rich.table import Table

    h = r.headline
    t = Table(title=r.title, caption="; ".join(r.notes) or None)
    for c in ("split", "configuration", "n", f"{h} (m)", "reference", "mean 2-D", "median 2-D",
              "p75 2-D", "mean 3-D", "floor %", "bldg %", "inside u %"):
        t.add_column(c, justify="left" if c in ("split", "configuration") else "right")
    base: dict[str, float] = {}
    for row in r.rows:
        if row["label"] in ("1-NN", "9-NN") and row["split"] not in base:
            base[row["split"]] = row[h]
    for row in r.rows:
        ref = row.get("reference", {}).get(h)
        t.add_row(row["split"], row["label"], str(row["n"]), _f(row[h]), "" if ref is None else f"{ref:.2f}",
                  _f(row["mean_2d"]), _f(row["median_2d"]), _f(row["p75_2d"]), _f(row["mean_3d"]),
                  _p(row["floor_hit_rate"]), _p(row["building_hit_rate"]), _p(row.get("coverage_measured")))
    out.print(t)
