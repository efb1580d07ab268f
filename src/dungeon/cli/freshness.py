"""CLI commands: keeping a site fresh (health, ageing, merge, versions, rollback)."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from dungeon.cli.common import DataDirOpt, JsonOpt, SiteOpt, console, out, print_json, fmt_value, setting_option
from dungeon.freshness.changes import ChangeParams


def _run_folder(base: Path) -> Path:
    """A fresh timestamped folder under ``base`` with a ``latest`` link pointing at it."""
    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
    d = base / stamp
    n = 1
    while d.exists():
        n += 1
        d = base / f"{stamp}-{n}"
    d.mkdir(parents=True)
    link = base / "latest"
    try:
        if link.is_symlink() or link.exists():
            link.unlink()
        os.symlink(d.name, link)
    except OSError:
        pass
    return d


def d_config(cfg: object) -> dict:
    """A dataclass config as a JSON-ready dict."""
    from dataclasses import asdict

    return asdict(cfg)


def health(
    site: str = SiteOpt,
    data_dir: Optional[str] = DataDirOpt,
    survey: Optional[int] = typer.Option(None, "--survey", help="Survey id to check (default: the newest re-survey)."),
    report: Optional[Path] = typer.Option(None, "--report", help="Report folder (default: reports/health/<site>/<time>, with a 'latest' link)."),
    cell: float = setting_option(ChangeParams, "cell_m", "--cell"),
    radius: float = setting_option(ChangeParams, "radius_m", "--radius"),
    shift_db: float = setting_option(ChangeParams, "shift_db", "--shift-db"),
    top: int = typer.Option(10, "--top", help="Areas listed in the terminal table."),
    as_json: bool = JsonOpt,
) -> None:
    """Changed APs, expected error per area (heatmap) and where to re-survey first."""
    from dungeon.fingerprints.store import SiteStore
    from dungeon.freshness.health import site_health, write_report

    params = ChangeParams(radius_m=radius, cell_m=cell, shift_db=shift_db)
    with SiteStore.open(data_dir, site, readonly=True) as store:
        rep, how = site_health(store, survey, params)
        folder = report if report is not None else _run_folder(Path("reports") / "health" / site)
        files = write_report(rep, store, folder, top=top)
    d = rep.to_dict()
    d["report"] = {k: str(v) for k, v in files.items()}
    if as_json:
        print_json(d)
        return
    s = rep.summary
    out.print(f"[bold]Site {site}[/]: {s['mode']} against version {s.get('version')}"
              + (f", survey {s['survey']}" if "survey" in s else "")
              + f" — {s['scans']} scans, median {fmt_value(s['median_m'])} m, p75 {fmt_value(s['p75_m'])} m,"
              f" floor hit {fmt_value(s['floor_hit_rate'], 3)}")
    for r in s.get("phone_refreshes") or []:
        out.print(f"refreshed by phone walk (survey {r['survey']}, version {r['version']}): {len(r['areas'])} areas, "
                  f"placement 68 % radius median {fmt_value(r['sigma_median_m'])} m, "
                  f"+{len(r['adopted_aps'])} APs adopted, {len(r['retired_aps'])} retired", highlight=False)
    ch = rep.changed_aps()
    t = Table(title=f"Changed access points ({len(ch)})")
    t.add_column("BSSID", no_wrap=True, min_width=17)
    t.add_column("SSID", overflow="fold")
    t.add_column("status", no_wrap=True)
    for c in ("pairs", "both", "shift dB", "old dBm", "new dBm"):
        t.add_column(c, justify="right")
    for a in ch[:50]:
        t.add_row(a.bssid, a.ssid, a.status, str(a.pairs), str(a.both), fmt_value(a.shift_db, 1),
                  fmt_value(a.old_mean_dbm, 1), fmt_value(a.new_mean_dbm, 1))
    out.print(t)
    t = Table(title="Areas to re-survey first")
    t.add_column("rank", justify="right")
    t.add_column("area", no_wrap=True)
    for c in ("scans", "expected m", "p75 m", "age days"):
        t.add_column(c, justify="right")
    for a in rep.ranked_areas()[:top]:
        t.add_row(str(a.rank), a.label, str(a.scans), fmt_value(a.expected_m), fmt_value(a.p75_m), fmt_value(a.age_days, 1))
    out.print(t)
    console.print(f"report: {folder}")


def ageing(
    data: Optional[Path] = typer.Argument(None, help="UJI long-term dataset folder (its root or db/), or a simulated scenario folder."),
    budget: float = typer.Option(0.2, "--budget", help="Fraction of a month's training fingerprints re-collected, in (0, 1]."),
    report: Optional[Path] = typer.Option(None, "--report", help="Report folder (default: reports/ageing/<time>, with a 'latest' link)."),
    radius: float = typer.Option(1.0, "--radius", help="Merge: a new fingerprint supersedes older ones within this (m)."),
    keep_old: bool = typer.Option(True, "--keep-old/--supersede", help="Merge: add re-collected fingerprints to the old ones (default), or let them supersede older ones within --radius when a day newer."),
    cell: float = typer.Option(2.0, "--cell", help="Area size (m) used to choose what to re-collect."),
    correct: bool = typer.Option(True, "--correct/--no-correct", help="Apply the per-AP shifts the re-collection reveals to the kept old fingerprints."),
    strategy: str = typer.Option("decay", "--strategy", help="decay: only areas whose error grew (largest growth first); worst: the worst areas."),
    min_decay: float = typer.Option(1.0, "--min-decay", help="With --strategy decay: growth of an area's expected error (m) that triggers a refresh."),
    k: int = typer.Option(9, "--k", help="Neighbours of the k-NN (protocol: 9)."),
    fill: float = typer.Option(-105.0, "--fill", help="dBm for a missing reading (protocol: -105)."),
    traffic: bool = typer.Option(True, "--traffic/--no-traffic", help="Learn per-AP health from unlabelled scans (the previous month's test scans and this month's training scans, positions never read): vanished APs dropped, level offsets applied, the scans added at their estimated positions (fixed_traffic column; the refreshed map is served the same way)."),
    guard: bool = typer.Option(True, "--guard/--no-guard", help="Validate each refresh on held-back re-collected scans; refuse one that raises the error."),
    simulated: Optional[str] = typer.Option(None, "--simulated", help="Instead of DATA: simulate these days from the radio model, e.g. 0,1,2,10,20."),
    seed: int = typer.Option(7, "--seed", help="Simulator seed (with --simulated)."),
    default: bool = typer.Option(True, "--default/--no-default", help="Also fit the product's default localizer on the fixed and refreshed maps (fixed_default_p75, refreshed_default_p75; slower)."),
    as_json: bool = JsonOpt,
) -> None:
    """Fixed vs refreshed vs same-month map error, month by month (UJI long-term protocol).

    DATA may also be a folder written by `dungeon simulate` (simulate_scenario): periods are days.
    With --simulated the days come from the simulator's radio model directly (no files, seconds).
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from dungeon.freshness.ageing import AgeingConfig, RefreshPolicy, ageing_study, plot_ageing

    cfg = AgeingConfig(budget=budget, cell_m=cell, correct=correct, k=k, fill=fill, strategy=strategy,
                       min_decay_m=min_decay, traffic=traffic, guard=guard, default_localizer=default, policy=RefreshPolicy(
        radius_m=radius, min_age_gap_s=1e15 if keep_old else 86400.0, max_radius_m=max(10.0, radius))).validate()
    from dungeon.errors import ConfigError

    if (data is None) == (simulated is None):
        raise ConfigError("give either DATA (a dataset folder) or --simulated DAYS", field="data")
    days: list[int] = []
    if simulated is not None:
        try:
            days = sorted({int(x) for x in simulated.split(",") if x.strip()})
        except ValueError:
            raise ConfigError(f"--simulated {simulated!r}: expected comma-separated days, e.g. 0,1,2,10",
                              field="simulated") from None
        if len(days) < 2 or days[0] < 0:
            raise ConfigError("--simulated needs at least two non-negative days", field="simulated")
    with Progress(TextColumn("ageing study"), BarColumn(), MofNCompleteColumn(), console=console,
                  transient=True) as bar:
        task = bar.add_task("months", total=None)
        tick = lambda i, n: bar.update(task, completed=i, total=n)  # noqa: E731
        if simulated is not None:
            from dungeon.freshness.ageing import AgeingResult, run_ageing
            from dungeon.freshness.simulated import simulated_periods

            res = AgeingResult(run_ageing(simulated_periods(seed=seed, days=days), cfg, tick), cfg,
                               source=f"simulated seed {seed}", unit="day")
        else:
            res = ageing_study(data, cfg, progress=tick)
    folder = report if report is not None else _run_folder(Path("reports") / "ageing")
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps(
        {"data": str(data) if data else None, "simulated": simulated, "seed": seed, "config": d_config(cfg)}, indent=2))
    d = res.to_dict()
    plot = plot_ageing(res, folder / "ageing.png")
    (folder / "ageing.json").write_text(json.dumps(d, indent=2))
    lines = ["month,fixed_p75,fixed_traffic_p75,refreshed_p75,same_month_p75,fixed_default_p75,refreshed_default_p75,"
             "refreshed_fraction,floor_hit_rate,recollected,refresh_refused"]
    lines += [f"{m.month},{m.fixed_p75},{m.fixed_traffic_p75},{m.refreshed_p75},{m.same_month_p75},"
              f"{'' if m.fixed_default_p75 is None else m.fixed_default_p75},"
              f"{'' if m.refreshed_default_p75 is None else m.refreshed_default_p75},"
              f"{m.refreshed_fraction},{m.floor_hit_rate},{m.recollected},{int(m.refresh_refused)}" for m in res.months]
    (folder / "ageing.csv").write_text("\n".join(lines) + "\n")
    d["report"] = {"folder": str(folder), "plot": str(plot)}
    if as_json:
        print_json(d)
        return
    t = Table(title=f"Ageing ({res.source}): 75th percentile 2-D error (m)")
    for c in (res.unit, "fixed", "fixed + traffic", "refreshed", f"same {res.unit}", "default fixed",
              "default refreshed", "re-collected", "floor hit (fixed)"):
        t.add_column(c, justify="right")
    for m in res.months:
        t.add_row(str(m.month), f"{m.fixed_p75:.2f}", f"{m.fixed_traffic_p75:.2f}", f"{m.refreshed_p75:.2f}",
                  f"{m.same_month_p75:.2f}", fmt_value(m.fixed_default_p75), fmt_value(m.refreshed_default_p75),
                  f"{m.recollected} ({m.refreshed_fraction:.0%})" + (" refused" if m.refresh_refused else ""),
                  f"{m.floor_hit_rate:.3f}")
    out.print(t)
    console.print(f"report: {folder}")


def merge(
    site: str = SiteOpt,
    survey: int = typer.Option(..., "--survey", help="Survey id (in the site frame) to merge."),
    data_dir: Optional[str] = DataDirOpt,
    radius: float = typer.Option(2.0, "--radius", help="Newer fingerprints supersede older ones within this (m)."),
    min_gap_h: float = typer.Option(1.0, "--min-gap-hours", help="Only supersede when newer by at least this."),
    half_life_days: float = typer.Option(90.0, "--half-life-days", help="Time weight half-life recorded for kept fingerprints."),
    as_json: bool = JsonOpt,
) -> None:
    """Merge an aligned survey (or refresh from a phone-only survey) into the site and publish a new version."""
    from dungeon.fingerprints.merge import MergePolicy
    from dungeon.fingerprints.store import SiteStore
    from dungeon.freshness.phone_refresh import merge_any

    policy = MergePolicy(radius_m=radius, min_age_gap_s=min_gap_h * 3600.0, half_life_days=half_life_days,
                         max_radius_m=max(10.0, radius))
    with SiteStore.open(data_dir, site) as store:
        v = merge_any(store, survey, policy)
        info = next(x for x in store.versions() if x["id"] == v)
    info["meta"].pop("superseded_ids", None)
    if as_json:
        print_json({"version": v, "note": info["note"], "fingerprints": info["fingerprints"], "meta": info["meta"]})
        return
    out.print(f"published version {v}: {info['note']} ({info['fingerprints']} fingerprints)")


def versions(site: str = SiteOpt, data_dir: Optional[str] = DataDirOpt, as_json: bool = JsonOpt) -> None:
    """The site's published versions (the current one marked)."""
    from dungeon.fingerprints.store import SiteStore

    with SiteStore.open(data_dir, site, readonly=True) as store:
        vs = store.versions()
    for v in vs:
        v["meta"].pop("superseded_ids", None)
    if as_json:
        print_json({"site": site, "versions": vs})
        return
    t = Table(title=f"Versions of {site}")
    for c in ("id", "current", "parent", "created (UTC)", "fingerprints", "note"):
        t.add_column(c)
    for v in vs:
        t.add_row(str(v["id"]), "*" if v["current"] else "", fmt_value(v["parent_id"]),
                  time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(v["created_at"])), str(v["fingerprints"]), v["note"])
    out.print(t)


def rollback(
    site: str = SiteOpt,
    version: int = typer.Option(..., "--version", help="Version id to serve again."),
    data_dir: Optional[str] = DataDirOpt,
    as_json: bool = JsonOpt,
) -> None:
    """Serve an earlier version again (nothing is deleted)."""
    from dungeon.fingerprints.merge import rollback as do_rollback
    from dungeon.fingerprints.store import SiteStore

    with SiteStore.open(data_dir, site) as store:
        do_rollback(store, version)
    if as_json:
        print_json({"site": site, "current_version": version})
        return
    out.print(f"site {site} now serves version {version}")


def register(app: typer.Typer) -> None:
    """Add this module's commands to `app`."""
    app.command("health")(health)
    app.command("ageing")(ageing)
    app.command("merge")(merge)
    app.command("versions")(versions)
    app.command("rollback")(rollback)
