"""CLI commands: simulate (a multi-day synthetic scenario in both apps' formats) and demo."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from dungeon.cli.common import JsonOpt, console, out, print_json, ProgressCallback, progress_bars
from dungeon.errors import ConfigError


def parse_days(text: str) -> list[int]:
    """'0,1,2,10' -> [0, 1, 2, 10] (ConfigError on anything else)."""
    try:
        days = sorted({int(x) for x in text.split(",") if x.strip()})
    except ValueError as exc:
        raise ConfigError(f"--days must be comma-separated whole days like 0,1,2,10, got {text!r}", field="days") from exc
    if not days or days[0] < 0:
        raise ConfigError(f"--days must be non-negative whole days, got {text!r}", field="days")
    return days


def register(app: typer.Typer) -> None:
    """Add this module's commands to `app`."""

    @app.command("simulate")
    def simulate(
        out_dir: Optional[Path] = typer.Option(None, "--out", help="Folder to write dayNN/ folders into."),
        seed: int = typer.Option(7, "--seed", help="Random seed (same seed, same files)."),
        days: str = typer.Option("0,1,2,10", "--days", help="Days to simulate; day 0 is the survey."),
        minutes: float = typer.Option(5.0, "--minutes", help="Length of the day-0 survey walk (minutes)."),
        test_minutes: Optional[float] = typer.Option(None, "--test-minutes", help="Length of later test walks (default: --minutes)."),
        width: float = typer.Option(60.0, "--width", help="Building footprint along x (m, <= 100)."),
        depth: float = typer.Option(40.0, "--depth", help="Building footprint along y (m, <= 120)."),
        floors: int = typer.Option(1, "--floors", help="Number of floors (walks visit each in turn by lift)."),
        corridors_x: Optional[int] = typer.Option(
            None, "--corridors-x", help="Corridors running along x (default: 2, fewer if the footprint is small)."),
        corridors_y: Optional[int] = typer.Option(
            None, "--corridors-y", help="Corridors running along y (default: 3, fewer if the footprint is small)."),
        symmetric: bool = typer.Option(False, "--symmetric", help="A perfectly symmetric building (hard for alignment)."),
        fps: float = typer.Option(10.0, "--fps", help="Camera records per second (the real app: 60)."),
        tz: str = typer.Option("America/New_York", "--tz", help="Time zone of the phone's write_time."),
        short_rows: bool = typer.Option(False, "--short-rows", help="Write 12-value rows (Android SDK < 33 phones)."),
        realism: bool = typer.Option(False, "--realism", help="Print simulated vs real statistics instead (no files)."),
        json_out: bool = JsonOpt,
    ) -> None:
        """Write a synthetic multi-day scenario: WiFi CSV + MultiScan folder + truth/ per day."""
        if realism:
            _realism(seed, json_out)
            return
        if out_dir is None:
            raise ConfigError("--out is required (or use --realism)", field="out")
        from dungeon.simulate.scenario import simulate_scenario

        from dungeon.simulate.building import BuildingParams

        day_list = parse_days(days)
        building = BuildingParams(width=width, depth=depth, floors=floors, symmetric=symmetric)
        if corridors_x is None or corridors_y is None:
            fit = building.fitted()
            corridors_x = fit.corridors_x if corridors_x is None else corridors_x
            corridors_y = fit.corridors_y if corridors_y is None else corridors_y
        t0 = time.perf_counter()
        with progress_bars() as p:
            sc = simulate_scenario(
                out_dir, seed=seed, days=day_list, minutes=minutes, test_minutes=test_minutes,
                building={"width": width, "depth": depth, "floors": floors, "symmetric": symmetric,
                          "corridors_x": corridors_x, "corridors_y": corridors_y},
                walk={"fps": fps, "floors": tuple(range(floors))}, tz=tz, full_width=not short_rows, progress=ProgressCallback(p, cumulative=False),
            )
        secs = time.perf_counter() - t0
        rows = [
            {"day": d.day, "folder": str(d.folder), "wifi_csv": d.wifi_csv.name, "recording": d.recording.name,
             "frames": d.frames, "scans": d.scans}
            for d in sc.days
        ]
        if json_out:
            print_json({"out": str(out_dir), "seed": seed, "seconds": secs, "days": rows})
            return
        t = Table(title=f"simulated scenario in {out_dir} (seed {seed}, {secs:.0f} s)")
        for c in ("day", "frames", "scans", "WiFi CSV", "MultiScan recording"):
            t.add_column(c, justify="right" if c in ("day", "frames", "scans") else "left")
        for r in rows:
            t.add_row(str(r["day"]), str(r["frames"]), str(r["scans"]), r["wifi_csv"], r["recording"])
        out.print(t)

    @app.command("demo")
    def demo(
        out_dir: Optional[Path] = typer.Option(None, "--out", help="Work folder (default: a fresh temporary folder)."),
        seed: int = typer.Option(7, "--seed", help="Random seed of the scenario."),
        days: str = typer.Option("0,1,2,10", "--days", help="Days: 0 is the survey, later days are evaluated."),
        minutes: float = typer.Option(8.0, "--minutes", help="Survey length (minutes)."),
        test_minutes: float = typer.Option(2.0, "--test-minutes", help="Test walk length (minutes)."),
        fps: float = typer.Option(3.0, "--fps", help="Camera records per second."),
        lidar: bool = typer.Option(True, "--lidar/--no-lidar", help="Map day 0 and align later days (--no-lidar: WiFi only)."),
        cloud: str = typer.Option(
            "quick", "--cloud", help="Later days' clouds for alignment: 'quick' (recorded poses) or 'map' (slower)."),
        min_fitness: float = typer.Option(0.3, "--min-fitness", help="Refuse an alignment below this ICP fitness (0-1)."),
        map_voxel: float = typer.Option(0.1, "--map-voxel", help="TSDF / cloud voxel of the day-0 map (m)."),
        window: float = typer.Option(20.0, "--window", help="Mapping fragment window (s)."),
        step: float = typer.Option(10.0, "--step", help="Mapping fragment step (s)."),
        workers: Optional[int] = typer.Option(None, "--workers", help="Mapping process-pool size (default: CPU count)."),
        json_out: bool = JsonOpt,
    ) -> None:
        """Simulate a scenario, map and ingest day 0, align and localize every later day, print Table 1."""
        from dungeon.errors import DungeonError
        from dungeon.simulate.demo import core_failures, print_result, run_demo

        if minutes <= 0 or test_minutes <= 0 or fps <= 0:
            raise ConfigError("--minutes, --test-minutes and --fps must be positive", field="minutes")
        cfg = params = None
        if lidar:
            from dungeon.mapping.pipeline import MapConfig, with_overrides
            from dungeon.mapping.siteclouds import BUILDERS

            if cloud not in BUILDERS:
                raise ConfigError(f"--cloud must be one of {', '.join(BUILDERS)}, got {cloud!r}", field="cloud")
            if workers is not None and workers < 1:
                raise ConfigError("--workers must be at least 1", field="workers")
            cfg = with_overrides(MapConfig(), voxel_m=map_voxel, cloud_voxel_m=map_voxel, site_voxel_m=map_voxel,
                                 window_s=window, step_s=step, workers=workers).check()
            if not 0 < min_fitness <= 1:
                raise ConfigError("--min-fitness must be in (0, 1]", field="min_fitness")
            from dungeon.simulate.demo import default_align_params

            params = default_align_params(min_fitness)
        res = run_demo(out_dir, seed=seed, days=parse_days(days), minutes=minutes, test_minutes=test_minutes,
                       fps=fps, console=console, quiet=json_out, lidar=lidar, map_config=cfg, align_params=params,
                       cloud=cloud)
        if json_out:
            print_json(res)
        else:
            print_result(res, out)
        if not res["ok"]:
            bad = core_failures(res)
            why = "; ".join(f"{s['stage']}: {s['detail']}" for s in bad) or "no later day was evaluated"
            raise DungeonError(f"demo failed in the WiFi evaluation ({why})")


def _realism(seed: int, json_out: bool) -> None:
    from dungeon.config import shared_data_dir
    from dungeon.simulate.realism import compare, realism_table

    with console.status("simulating a 30-minute survey and test walks (WiFi only)..."):
        res = compare(shared_data_dir(), seeds=(seed, seed + 1, seed + 2, seed + 3))
    if json_out:
        print_json(res)
        return
    for t in realism_table(res):
        out.print(t)
