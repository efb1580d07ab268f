"""CLI command: demo (the whole pipeline on a simulated building, Table 1 per day)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional

import typer
from rich.console import Console
from rich.table import Table

from dungeon.cli.common import JsonOpt, RichReporter, Settings, config_from_options, out, print_json, with_settings
from dungeon.cli.simulate import parse_days
from dungeon.errors import DungeonError
from dungeon.mapping.pipeline import MapConfig
from dungeon.workflows.demo import DemoConfig

if TYPE_CHECKING:
    from dungeon.workflows.demo import DemoResult


def register(app: typer.Typer) -> None:
    """Add this module's commands to `app`."""

    @app.command("demo")
    @with_settings
    def demo(
        out_dir: Optional[Path] = typer.Option(None, "--out", help="Work folder (default: a fresh temporary folder)."),
        settings: dict = Settings(DemoConfig, {
            "seed": "--seed", "days": "--days", "minutes": "--minutes", "test_minutes": "--test-minutes", "fps": "--fps",
            "later_walks": "--later-walks",
            "lidar": "--lidar/--no-lidar", "cloud": "--cloud", "min_fitness": "--min-fitness",
            "map_voxel_m": "--map-voxel", "phone_refresh": "--phone-refresh/--no-phone-refresh",
            "phone_day": "--phone-day", "phone_minutes": "--phone-minutes", "phone_format": "--phone-format",
            "lidar_app": "--lidar-app"}),
        mapping: dict = Settings(MapConfig, {
            "fragment.window_s": "--window", "fragment.step_s": "--step", "workers": "--workers"}),
        json_out: bool = JsonOpt,
    ) -> None:
        """Simulate a scenario, map and ingest day 0, align and localize every later day, print Table 1."""
        from dungeon.workflows.demo import default_align_params, default_map_config, run_demo

        config = config_from_options(DemoConfig, **settings | {"days": tuple(parse_days(settings["days"]))})
        workers = mapping.pop("workers")
        map_config = params = None
        if config.lidar:
            map_config = default_map_config(config.map_voxel_m, workers).replace(**mapping)
            params = default_align_params(config.min_fitness)
        with RichReporter(quiet=json_out) as reporter:
            res = run_demo(out_dir, config, reporter=reporter, map_config=map_config, align_params=params)
        if json_out:
            print_json(res.to_dict())
        else:
            print_result(res, out)
        if not res.ok:
            why = "; ".join(f"{s.stage}: {s.detail}" for s in res.core_failures()) or "no later day was evaluated"
            raise DungeonError(f"demo failed in the WiFi evaluation ({why})")


def _f(v: Any, nd: int = 2) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def print_result(res: "DemoResult", console: Console) -> None:
    """Print the stage status, the mapping and alignment errors and the paper's Table 1 per day."""
    st = Table(title="demo stages")
    st.add_column("stage")
    st.add_column("status")
    st.add_column("seconds / detail")
    colour = {"ok": "green", "skipped": "yellow", "failed": "red"}
    for s in res.stages:
        detail = str(s.seconds if s.seconds is not None else "") if s.status == "ok" else (s.detail or "")
        st.add_row(s.stage, f"[{colour.get(s.status, 'white')}]{s.status}[/]", detail)
    console.print(st)
    m = res.mapping
    if m is not None:
        t = Table(title="LiDAR mapping of day 0 (against the simulator's true trajectory)")
        t.add_column("")
        t.add_column("raw ARKit poses", justify="right")
        t.add_column("corrected (dungeon map)", justify="right")
        t.add_row("trajectory ATE (m, RMSE after rigid fit)", _f(m.ate_raw_m, 3), _f(m.ate_corrected_m, 3))
        if m.fingerprint_error_raw_m is not None:
            t.add_row("fingerprint position error (m, median)", _f(m.fingerprint_error_raw_m, 3),
                      _f(m.fingerprint_error_corrected_m, 3))
        t.caption = (f"{m.frames_used} of {m.frames} frames, {m.fragments} fragments, "
                     f"{m.loops_accepted}/{m.loop_candidates} loops kept, {m.seconds} s")
        console.print(t)
    if res.alignment:
        t = Table(title="alignment of later days into the site frame (against truth/transform.json)")
        for c in ("day", "rotation err (deg)", "translation err (m)", "fitness", "RMSE (m)", "decided by",
                  "clock offset (s, err)", "fingerprints vs truth (m, median)"):
            t.add_column(c, justify="right")
        for day, a in res.alignment.items():
            clock = "-" if a.clock_offset_s is None else (
                f"{a.clock_offset_s:+.2f} {a.clock_method} ({_f(a.clock_error_s)})")
            t.add_row(str(day), _f(a.rotation_error_deg), _f(a.translation_error_m), _f(a.fitness, 3),
                      _f(a.rmse_m, 3), a.decided_by, clock, _f(a.fingerprint_error_m))
        console.print(t)
    for day, cfgs in res.table1.items():
        t = Table(title=f"Table 1, day {day}: 3-D error against the day-0 survey (m)",
                  caption=f"reference positions: {res.reference.get(day, '')}")
        t.add_column("localizer")
        t.add_column("n", justify="right")
        for c in ("Mean", "Std", "Median", "Max", "Min", "25th", "75th"):
            t.add_column(c, justify="right")
        for name, score in cfgs.items():
            s = score.stats
            t.add_row(name, str(s["n"]), *[_f(s[k + "_3d"]) for k in ("mean", "std", "median", "max", "min", "p25", "p75")])
        console.print(t)
    if res.tracking:
        t = Table(title="tracking each later day's walk (2-D error against the true positions, m)",
                  caption="per scan: the default localizer; fused: phone IMU steps + the fixes (+ the site's LiDAR walls "
                          "when it has a floor plan); "
                          "Kalman: the fixes alone")
        for c in ("day", "scans", "per scan mean", "fused mean", "Kalman mean", "fused median", "fused / per scan",
                  "answered by particles"):
            t.add_column(c, justify="right")
        for day, tr in res.tracking.items():
            t.add_row(str(day), str(tr.scans), _f(tr.per_scan["mean_2d"]), _f(tr.tracked["mean_2d"]),
                      _f(tr.tracked_wifi_only["mean_2d"]), _f(tr.tracked["median_2d"]), _f(tr.fused_over_per_scan()),
                      f"{100 * tr.tracked_by_particles:.0f} %")
        console.print(t)
    pr = res.phone_refresh
    if pr is not None:
        console.print(f"phone refresh: the day-{pr.day} phone-only walk ({pr.format}, {pr.scans} scans) placed by the "
                      f"smoother with a median 68 % radius of {_f(pr.sigma_median_m)} m (true error mean "
                      f"{_f(pr.placement_error_mean_m)} m, median {_f(pr.placement_error_median_m)} m); version "
                      f"{pr.version}: +{pr.added} estimated fingerprints, {pr.superseded} superseded, "
                      f"{pr.adopted_aps} APs adopted, {pr.retired_aps} retired. Table 1's 'default + phone refresh' "
                      "row localizes the last day against it.", highlight=False)
    if res.report:
        console.print(f"report: {res.report}")
    console.print(f"work folder: {res.work} ({res.seconds} s)")
    if res.html_report:
        console.print(f"HTML report: {res.html_report}")
