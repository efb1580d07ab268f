"""CLI command: simulate (a multi-day synthetic scenario in both apps' formats, or its realism check)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import typer
from rich.table import Table

from dungeon.cli.common import (
    JsonOpt, ProgressCallback, Settings, console, out, print_json, progress_bars, with_settings,
)
from dungeon.errors import ConfigError
from dungeon.simulate.building import BuildingParams
from dungeon.simulate.radio import RadioParams
from dungeon.simulate.scenario import ScenarioParams
from dungeon.simulate.walker import WalkParams

if TYPE_CHECKING:
    from dungeon.workflows.realism import RealismResult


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
    @with_settings
    def simulate(
        out_dir: Optional[Path] = typer.Option(None, "--out", help="Folder to write dayNN/ folders into."),
        scenario: dict = Settings(ScenarioParams, {
            "seed": "--seed", "days": "--days", "minutes": "--minutes", "test_minutes": "--test-minutes",
            "later_walks": "--later-walks", "phone_days": "--phone-days", "phone_format": "--phone-format",
            "phone_log": "--phone-log/--no-phone-log", "lidar_app": "--lidar-app"}),
        building: dict = Settings(BuildingParams, {"width": "--width", "depth": "--depth", "floors": "--floors"}),
        corridors_x: Optional[int] = typer.Option(
            None, "--corridors-x", help="Corridors running along x (default: 2, fewer if the footprint is small)."),
        corridors_y: Optional[int] = typer.Option(
            None, "--corridors-y", help="Corridors running along y (default: 3, fewer if the footprint is small)."),
        shape: dict = Settings(BuildingParams, {"symmetric": "--symmetric"}),
        walk: dict = Settings(WalkParams, {"fps": "--fps", "arkit.relocalize": "--relocalize/--no-relocalize",
                                           "arkit.limited": "--limited-tracking/--no-limited-tracking"}),
        drops: bool = typer.Option(True, "--drop-frames/--no-drop-frames",
                                   help="simulate missing camera records (single ones and bursts)"),
        zone: dict = Settings(ScenarioParams, {"tz": "--tz"}),
        radio: dict = Settings(RadioParams, {"shared_history": "--shared-history/--no-shared-history"}),
        short_rows: bool = typer.Option(False, "--short-rows", help="Write 12-value rows (Android SDK < 33 phones)."),
        realism: bool = typer.Option(False, "--realism", help="Print simulated vs real statistics instead (no files)."),
        json_out: bool = JsonOpt,
    ) -> None:
        """Write a synthetic multi-day scenario: WiFi CSV + LiDAR recording (MultiScan, 3D Scanner App or Stray Scanner) + truth/ per day."""
        seed = scenario["seed"]
        if realism:
            _realism(seed, json_out)
            return
        if out_dir is None:
            raise ConfigError("--out is required (or use --realism)", field="out")
        from dungeon.simulate.scenario import simulate_scenario

        plan = BuildingParams.fitting(**building, **shape, corridors_x=corridors_x, corridors_y=corridors_y, seed=seed)
        walking = WalkParams().replace(**walk, floors=tuple(range(building["floors"])), **({} if drops else {
            "arkit.drop_prob": 0.0, "arkit.drop_bursts_per_min": 0.0}))
        t0 = time.perf_counter()
        with progress_bars() as p:
            sc = simulate_scenario(
                out_dir, **scenario | {"days": parse_days(scenario["days"]),
                                       "phone_days": parse_days(scenario["phone_days"]) if scenario["phone_days"] else ()},
                building=plan, walk=walking, radio=radio,
                tz=zone["tz"], full_width=not short_rows, progress=ProgressCallback(p, cumulative=False),
            )
        secs = time.perf_counter() - t0
        rows = [
            {"day": d.day, "folder": str(d.folder), "wifi_csv": d.wifi_csv.name, "recording": d.recording.name,
             "frames": d.frames, "scans": d.scans}
            for d in sc.days
        ] + [{"day": d.day, "folder": str(d.folder), "phone_log": d.log.name, "format": d.format, "scans": d.scans}
             for d in sc.phone_days]
        if json_out:
            print_json({"out": str(out_dir), "seed": seed, "seconds": secs, "days": rows})
            return
        t = Table(title=f"simulated scenario in {out_dir} (seed {seed}, {secs:.0f} s)")
        for c in ("day", "frames", "scans", "WiFi CSV", f"{scenario['lidar_app']} recording"):
            t.add_column(c, justify="right" if c in ("day", "frames", "scans") else "left")
        for r in rows:
            if "phone_log" in r:
                t.add_row(str(r["day"]), "-", str(r["scans"]), f"phone only: {r['phone_log']} ({r['format']})", "-")
                continue
            t.add_row(str(r["day"]), str(r["frames"]), str(r["scans"]), r["wifi_csv"], r["recording"])
        out.print(t)


def _realism(seed: int, json_out: bool) -> None:
    from dungeon.config import shared_data_dir
    from dungeon.workflows.realism import compare

    with console.status("simulating a 30-minute survey and test walks (WiFi only), and a 1-minute LiDAR survey..."):
        res = compare(shared_data_dir(), seeds=(seed, seed + 1, seed + 2, seed + 3), lidar=True)
    if json_out:
        print_json(res.to_dict())
        return
    for t in realism_tables(res):
        out.print(t)


def realism_tables(res: "RealismResult") -> list[Table]:
    """Rich tables of the realism check."""
    from dungeon.workflows.realism import DIFFERENCES

    sim, real = res.simulated, res.real
    t = Table(title="WiFi statistics: simulated (Equad-like floor, 30-min survey) vs real Equad-01")
    t.add_column("statistic")
    t.add_column("simulated", justify="right")
    t.add_column("real", justify="right")

    def row(name: str, key: str, fmt: str = "{:.2f}") -> None:
        t.add_row(name, fmt.format(getattr(sim, key)), fmt.format(getattr(real, key)) if real else "-")

    row("APs per scan, median (one SSID)", "aps_per_scan_median", "{:.1f}")
    row("APs per scan, 10th pct", "aps_per_scan_p10", "{:.1f}")
    row("APs per scan, 90th pct", "aps_per_scan_p90", "{:.1f}")
    row("RSSI median (dBm)", "rssi_median", "{:.1f}")
    row("repeated cached rows (share)", "repeat_share")
    row("1-NN W=30 s hold-out, median (m)", "w30_median")
    row("1-NN W=30 s hold-out, mean (m)", "w30_mean")
    t.add_row("1-NN W=30 s, median, walking 1.2 m/s (simulator default)", f"{res.w30_median_default_walk:.2f}", "-")
    h = Table(title="RSSI histogram (share per 5 dB bin)")
    h.add_column("bin (dBm)")
    h.add_column("simulated", justify="right")
    h.add_column("real", justify="right")
    bins = res.bins_dbm
    for i in range(len(bins) - 1):
        if sim.rssi_hist[i] == 0 and (not real or real.rssi_hist[i] == 0):
            continue
        h.add_row(f"{bins[i]}..{bins[i + 1]}", f"{sim.rssi_hist[i]:.3f}", f"{real.rssi_hist[i]:.3f}" if real else "-")
    d = Table(title="1-NN 3-D error of later test walks vs the day-0 survey (m)")
    for c in ("day", "sim median", "paper median", "sim mean", "paper mean", "sim p75", "rows in surveyed area"):
        d.add_column(c, justify="right")
    for day, s in res.per_day.items():
        d.add_row(str(day), f"{s['median']:.2f}", f"{res.paper_median_m.get(int(day), float('nan')):.2f}",
                  f"{s['mean']:.2f}", f"{res.paper_mean_m.get(int(day), float('nan')):.2f}", f"{s['p75']:.2f}",
                  f"{s.get('surveyed_share', float('nan')):.0%}")
    tables = [t, h, d]
    if res.lidar is not None:
        tables.append(_lidar_table(res.lidar))
    notes = Table(title="where the simulation differs", show_header=False)
    notes.add_column("")
    for n in DIFFERENCES:
        notes.add_row("- " + n)
    return [*tables, notes]


def _lidar_table(lid) -> Table:
    """Simulated vs real depth (confidence 2, 0.2-4.5 m)."""
    t = Table(title=f"LiDAR depth: simulated ({lid.simulated_fps:g} Hz survey) vs the real 3D Scanner App walk")
    t.add_column("statistic")
    t.add_column("simulated", justify="right")
    t.add_column("real", justify="right")
    sim, real = lid.simulated, lid.real
    rows = [("frame-to-frame reprojection error, median (cm)", "reprojection_median_m", 100, "{:.2f}"),
            ("frame-to-frame reprojection error, p90 (cm)", "reprojection_p90_m", 100, "{:.2f}"),
            ("baseline between the frames, median (m)", "baseline_median_m", 1, "{:.2f}"),
            ("confidence 2, share of a frame (5th pct)", "confident_share_p5", 100, "{:.0f} %"),
            ("confidence 2, share of a frame (median)", "confident_share_median", 100, "{:.0f} %"),
            ("confidence 2, share of a frame (95th pct)", "confident_share_p95", 100, "{:.0f} %")]
    for name, key, scale, fmt in rows:
        t.add_row(name, fmt.format(getattr(sim, key) * scale),
                  fmt.format(getattr(real, key) * scale) if real is not None else "-")
    return t
