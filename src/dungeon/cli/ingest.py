"""CLI commands: ingest (WiFi capture + LiDAR recording of any app), import (tables), info, export."""

from __future__ import annotations

import time
from datetime import datetime, timezone
from pathlib import Path
from typing import List, Optional

import typer
from rich.table import Table

from dungeon.cli.common import (
    DataDirOpt, JsonOpt, ProgressCallback, Settings, SiteOpt, VersionOpt, config_from_options, console, fmt_value, out,
    print_json, progress_bars, setting_option, with_settings,
)
from dungeon.config import DEFAULT_TZ
from dungeon.errors import ConfigError, InputError
from dungeon.survey.assemble import SurveyOptions


def _utc(t: Optional[float]) -> str:
    if t is None:
        return ""
    return datetime.fromtimestamp(t, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S")


def register(app: typer.Typer) -> None:
    """Add this module's commands to `app`."""

    @app.command("ingest")
    @with_settings
    def ingest(
        wifi: Optional[Path] = typer.Option(
            None, "--wifi", help="The phone's WiFi: a WiFiSignalCapturer CSV (WiFiCapture_*.csv) or a GetSensorData log."),
        lidar: Optional[Path] = typer.Option(
            None, "--lidar", help="LiDAR recording folder: MultiScan, 3D Scanner App ('All Data' export) or Stray "
            "Scanner; the app is detected from the files."),
        multiscan: Optional[Path] = typer.Option(None, "--multiscan", help="MultiScan recording folder (= --lidar)."),
        lidar_start: Optional[str] = typer.Option(
            None, "--lidar-start", help="When the LiDAR recording started, e.g. 2023-12-06T22:25:14-05:00 (ISO 8601; "
            "without an offset: local time in --tz; or epoch seconds). Required for apps that record no date "
            "(Stray Scanner, 3D Scanner App without a location fix); refined by the clock estimate."),
        tz: Optional[str] = typer.Option(None, "--tz", help=f"The phone's time zone (IANA name, e.g. {DEFAULT_TZ})."),
        walk: Optional[List[Path]] = typer.Option(
            None, "--walk", help="A phone-only walk (MS trace or GetSensorData log; repeat for more): placed on the "
                                 "site by the smoother and stored as a phone survey, instead of --wifi/--lidar."),
        walk_format: Optional[str] = typer.Option(None, "--walk-format",
                                                  help="Format of the --walk files: ms-trace or getsensordata (default: guessed)."),
        site: str = SiteOpt,
        data_dir: Optional[Path] = DataDirOpt,
        pairing: dict = Settings(SurveyOptions, {
            "clock_offset_s": "--clock-offset", "window_s": "--window", "max_gap_s": "--max-gap"}),
        ssid: Optional[List[str]] = setting_option(SurveyOptions, "ssids", "--ssid"),  # repeated: a list
        search: dict = Settings(SurveyOptions, {"offset_search_s": "--offset-search", "start_search_s": "--start-search"}),
        check_depth: bool = typer.Option(True, "--check-depth/--no-check-depth", help="Decode the depth streams once to check them."),
        name: Optional[str] = typer.Option(None, "--name", help="Survey name (default: the recording id)."),
        allow_duplicate: bool = typer.Option(False, "--allow-duplicate", help="Store even if these files were imported before."),
        map_dir: Optional[Path] = typer.Option(
            None, "--map", help="`dungeon map` folder of this recording: fingerprints use its drift-corrected trajectory."),
        trajectory: Optional[Path] = typer.Option(
            None, "--trajectory", help="A corrected trajectory.jsonl of this recording (epoch ns, ARKit-frame location)."),
        json_out: bool = JsonOpt,
    ) -> None:
        """A WiFi capture + a LiDAR recording (MultiScan, 3D Scanner App, Stray Scanner) -> a survey of fingerprints in a site (or --walk: phone-only walks)."""
        from dungeon.survey.clock import parse_start
        from dungeon.workflows.surveys import ingest_survey

        if walk:
            from dungeon.cli.walks import ingest_walks_command

            if wifi is not None or multiscan is not None or lidar is not None:
                raise ConfigError("--walk is a phone-only survey: leave out --wifi and --lidar", field="walk")
            ingest_walks_command(walk, walk_format, data_dir, site, name, allow_duplicate, json_out)
            return
        for value, flag in ((wifi, "--wifi"), (lidar or multiscan, "--lidar"), (tz, "--tz")):
            if value is None:
                raise ConfigError(f"{flag} is needed (or --walk FILE for a phone-only survey)", field=flag.lstrip("-"))

        if map_dir is not None and trajectory is not None:
            raise ConfigError("give --map or --trajectory, not both", field="trajectory")
        if lidar is not None and multiscan is not None:
            raise ConfigError("give the LiDAR recording folder with --lidar (or --multiscan), once", field="lidar")
        start = None if lidar_start is None else parse_start(lidar_start, tz)
        t0 = time.perf_counter()
        opts = config_from_options(SurveyOptions, **pairing, **search, ssids=ssid or None)
        with progress_bars() as p:
            res = ingest_survey(wifi, lidar or multiscan, data_dir, site, tz=tz, options=opts, check_depth=check_depth,
                                progress=ProgressCallback(p), trajectory=map_dir if map_dir is not None else trajectory,
                                name=name, allow_duplicate=allow_duplicate, lidar_start=start,
                                lidar_format="multiscan" if multiscan is not None else None)
        d = res.as_dict() | {"seconds": time.perf_counter() - t0}
        if json_out:
            print_json(d)
            return
        st, bl, ck = res.pairing, res.exact_second_join, res.clock
        t = Table(title=f"survey {res.survey_ids[0]} in site {site!r} ({res.frame} frame)")
        t.add_column("")
        t.add_column("this product", justify="right")
        t.add_column("original exact-second join", justify="right")
        t.add_row("rows / scans", f"{st.paired} of {st.windows} windows ({st.fresh_scans} fresh scans)",
                  f"{bl.rows_joined} of {bl.ticks} ticks")
        t.add_row("pairing error median (s)", fmt_value(st.bound_s_median), fmt_value(bl.error_s_median))
        t.add_row("pairing error max (s)", fmt_value(st.bound_s_max), fmt_value(bl.error_s_max))
        t.add_row("pairing error median (m)", fmt_value(st.bound_m_median), fmt_value(bl.error_m_median))
        t.add_row("pairing error max (m)", fmt_value(st.bound_m_max), fmt_value(bl.error_m_max))
        out.print(t)
        tr = res.trajectory
        if tr:
            out.print(f"positions from the corrected trajectory {tr['path']} (moved {tr['shift_m_median']:.2f} m median, "
                      f"{tr['shift_m_max']:.2f} m max from the reported poses)", highlight=False)
        for w in res.warnings:
            console.print(f"[yellow]warning:[/] {w}", highlight=False)
        placed = {"given_start": "--lidar-start", "gps_time": "its location fixes' gpsTime",
                  "timestamp_unix_ticks": "its timestamp_unix", "recording_id": "its recording id"}
        how = res.lidar_clock.get("method", "")
        out.print(f"{res.lidar_app} recording placed in time by {placed.get(how, how)}; "
                  f"clock offset {ck.offset_s:+.2f} s ({ck.method}, +-{fmt_value(ck.uncertainty_s)} s)"
                  f"{' ' + ck.note if ck.note else ''}", highlight=False)
        out.print(f"{res.fingerprints} fingerprints, {res.access_points} access points; "
                  f"{st.outside_trajectory} windows outside the camera range, {st.refused_gap} across gaps")
        if res.version is None:
            out.print("[yellow]not published:[/] a later survey is in its own frame until `dungeon align` registers it")
        else:
            out.print(f"published version {res.version}")

    @app.command("import")
    def import_(
        path: Path = typer.Argument(..., help="File or folder to import."),
        fmt: Optional[str] = typer.Option(None, "--format", help="dungeon-csv, ms-trace, uji, uji-longterm (default: guess)."),
        site: str = SiteOpt,
        data_dir: Optional[Path] = DataDirOpt,
        tz: Optional[str] = typer.Option(None, "--tz", help=f"Time zone of local times in the file (dungeon-csv default {DEFAULT_TZ})."),
        fresh_within: float = typer.Option(2.0, "--fresh-within", help="ms-trace: keep readings last seen within this many seconds."),
        name: Optional[str] = typer.Option(None, "--name", help="Survey name (default: the file name)."),
        allow_duplicate: bool = typer.Option(False, "--allow-duplicate", help="Store even if this file was imported before."),
        json_out: bool = JsonOpt,
    ) -> None:
        """Import a fingerprint table (original dataset.csv, MS Indoor traces, UJI) into a site."""
        from dungeon.recordings.base import guess_format
        from dungeon.survey.ingest import import_table

        t0 = time.perf_counter()
        f = fmt or guess_format(path)
        opts = {"fresh_within_s": fresh_within} if f == "ms-trace" else {}
        with progress_bars() as p:
            res = import_table(path, f, data_dir, site, tz=tz, allow_duplicate=allow_duplicate, name=name,
                               progress=ProgressCallback(p), **opts)
        d = res.as_dict() | {"seconds": time.perf_counter() - t0}
        if json_out:
            print_json(d)
            return
        dropped = res.dropped or {}
        if any(dropped.values()):
            console.print("[yellow]warning:[/] skipped " + ", ".join(f"{v} scans ({k.replace('_', ' ')})" for k, v in dropped.items() if v),
                          highlight=False)
        out.print(f"imported {res.fingerprints} fingerprints, {res.access_points} access points from {path} ({f}) "
                  f"as {len(res.survey_ids)} survey(s) into site {site!r}; published version {res.version} "
                  f"({d['seconds']:.1f} s)")

    @app.command("info")
    def info(
        site: str = SiteOpt,
        data_dir: Optional[Path] = DataDirOpt,
        version: Optional[int] = VersionOpt,
        top: int = typer.Option(15, "--top", help="Access points listed in the table (all in --json)."),
        localizer: bool = typer.Option(False, "--localizer", help="Also fit the self-tuned localizer on the version and report what it chose and its internal error."),
        json_out: bool = JsonOpt,
    ) -> None:
        """Surveys, versions, fingerprints, access points, spatial extent and per-AP coverage of a site."""
        from dungeon.survey.ingest import site_info

        d = site_info(data_dir, site, version=version)
        chosen = None
        if localizer:  # loc15: what the self-tuned default chooses for this site
            from dungeon.fingerprints.store import SiteStore
            from dungeon.localize.tuned import default_localizer

            with SiteStore.open(data_dir, site, readonly=True) as st:
                table = st.load_table(version)
            chosen = default_localizer().fit(table).report()
        if json_out:
            print_json(d.as_dict() | ({"localizer": chosen} if chosen is not None else {}))
            return
        out.print(f"site [bold]{site}[/]: version {d.version}, {d.fingerprints} fingerprints, "
                  f"{d.access_points} access points ({d.stored_fingerprints} fingerprints stored)")
        if d.extent:
            lo, hi = d.extent.min, d.extent.max
            out.print("extent (site frame, m): " + ", ".join(f"{a} {l:.1f}..{h:.1f}" for a, l, h in zip("xyz", lo, hi)))
        t = Table(title="surveys")
        for c in ("id", "name", "format", "frame", "start (UTC)", "fingerprints", "in version"):
            t.add_column(c)
        for s in d.surveys[:40]:
            t.add_row(str(s.id), s.name, s.format, s.frame, _utc(s.start_utc), str(s.fingerprints), str(s.in_version))
        if len(d.surveys) > 40:
            t.add_row("...", f"{len(d.surveys) - 40} more", "", "", "", "", "")
        out.print(t)
        v = Table(title="versions")
        for c in ("id", "parent", "fingerprints", "note", "current"):
            v.add_column(c)
        for x in d.versions:
            v.add_row(str(x["id"]), str(x["parent_id"] or ""), str(x["fingerprints"]), x["note"], "*" if x["current"] else "")
        out.print(v)
        a = Table(title=f"access points (top {top} by coverage)")
        for c in ("bssid", "ssid", "MHz", "fingerprints", "coverage", "dBm min..max"):
            a.add_column(c)
        for r in d.ap_coverage[:top]:
            a.add_row(r["bssid"], r["ssid"], str(r["freq"] or ""), str(r["fingerprints"]), f"{100 * r['coverage']:.0f} %",
                      f"{r['rssi_min']:.0f}..{r['rssi_max']:.0f}")
        out.print(a)
        if chosen is not None:
            r = chosen
            out.print(f"localizer (self-tuned, {r.get('scheme')} validation): {' + '.join(r.get('chosen', []))}; "
                      f"internal mean {r.get('internal_mean_m')} m (plain 1-NN {r.get('internal_1nn_mean_m')} m), "
                      f"floor classifier {r.get('floor_classifier', 'vote')}")

    @app.command("export")
    def export(
        site: str = SiteOpt,
        data_dir: Optional[Path] = DataDirOpt,
        fmt: str = typer.Option("dungeon-csv", "--format", help="dungeon-csv (the original dataset.csv), csv or parquet."),
        output: Path = typer.Option(..., "-o", "--output", help="File to write."),
        parents: bool = typer.Option(False, "--parents", help="Create the output's missing folders."),
        version: Optional[int] = VersionOpt,
        survey: Optional[int] = typer.Option(None, "--survey", help="Only this survey's fingerprints (published or not)."),
        fill: Optional[str] = typer.Option(
            None, "--fill", help="dBm for APs not heard; 'none' leaves cells empty (default: empty for dungeon-csv, -100 otherwise)."),
        tz: Optional[str] = typer.Option(None, "--tz", help=f"dungeon-csv write_time zone (default: the survey's, else {DEFAULT_TZ})."),
        json_out: bool = JsonOpt,
    ) -> None:
        """Export a site's fingerprints to the original dataset.csv layout, CSV or Parquet."""
        from dungeon.fingerprints.export import EXPORT_FORMATS, export_table
        from dungeon.fingerprints.store import SiteStore

        if fmt not in EXPORT_FORMATS:
            raise ConfigError(f"unknown export format {fmt!r}: expected one of {', '.join(EXPORT_FORMATS)}", field="format")
        if output.is_dir():
            raise InputError("the output is a folder: give a file name", path=output, field="output")
        if not output.parent.is_dir():
            if not parents:
                raise InputError(f"the output folder {output.parent} does not exist (create it, or pass --parents)",
                                 path=output, field="output")
            output.parent.mkdir(parents=True, exist_ok=True)
        if fill is None:
            fill_v = None if fmt == "dungeon-csv" else -100.0
        elif fill.lower() in ("none", "nan", ""):
            fill_v = None
        else:
            try:
                fill_v = float(fill)
            except ValueError:
                raise ConfigError(f"--fill {fill!r}: expected dBm or 'none'", field="fill") from None
        with SiteStore.open(data_dir, site, readonly=True) as store:
            table = store.load_table(version, survey_id=survey)
            zones = {s["timezone"] for s in store.surveys() if s["timezone"]}
        zone_name = tz or (zones.pop() if len(zones) == 1 else DEFAULT_TZ)
        export_table(table, output, fmt, tz=zone_name, fill=fill_v)
        d = {"path": str(output), "format": fmt, "fingerprints": len(table), "access_points": len(table.bssids)}
        if json_out:
            print_json(d)
        else:
            out.print(f"wrote {len(table)} fingerprints x {len(table.bssids)} access points to {output} ({fmt})")
