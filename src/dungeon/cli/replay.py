"""CLI command: ``dungeon replay`` (recorded walks through the trackers, scored against the truth)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer

from dungeon.cli.common import JsonOpt, ProgressCallback, out, print_json, progress_bars, setting_option
from dungeon.errors import ConfigError
from dungeon.tracking.replay import ReplayConfig

FORMATS = ("ms-trace", "getsensordata")
ROWS = (("per_scan", "per scan (localizer)"), ("tracked_wifi_only", "tracked, WiFi only (Kalman)"),
        ("tracked", "tracked (motion + walls + WiFi)"), ("tracked_smoothed", "tracked, fixed-lag smoothed"),
        ("smoothed", "smoothed (whole walk, offline)"))


def replay(
    floor_dir: Path = typer.Argument(..., help="A floor folder (MS Indoor 2020: site1/F1 with path_data_files/)."),
    fmt: str = typer.Option("ms-trace", "--format", help="Layout of FLOOR_DIR: ms-trace, or getsensordata (a folder of GetSensorData logs)."),
    test_every: int = setting_option(ReplayConfig, "test_every", "--test-every"),
    fresh_within: float = setting_option(ReplayConfig, "fresh_within_s", "--fresh-within"),
    smoother_lag: Optional[float] = typer.Option(None, "--smoother-lag",
                                                 help="Also score a fixed-lag smoothed track with this lag (s)."),
    walls: bool = typer.Option(True, "--walls/--no-walls", help="Stop the particles at the floor's walls."),
    motion: bool = typer.Option(True, "--motion/--no-motion", help="Feed the walks' IMU to the tracker."),
    calibrate: bool = typer.Option(True, "--calibrate/--no-calibrate",
                                   help="Learn step length and heading offset from the database walks."),
    validate: bool = typer.Option(False, "--validate",
                                  help="Replay the database walks split among themselves (test walks unread): "
                                       "the figures to choose settings by."),
    report: Optional[Path] = typer.Option(None, "--report", help="Write the table, CDF and each walk's drawing here."),
    as_json: bool = JsonOpt,
) -> None:
    """Replay a floor's test walks scan by scan (with their IMU) through the trackers; Table 1 of each."""
    from dungeon.tracking.replay import replay_ms_floor

    if fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}", field="format")
    cfg = ReplayConfig.from_overrides({
        "test_every": test_every, "fresh_within_s": fresh_within, "smoother_lag_s": smoother_lag,
        "use_walls": walls, "use_motion": motion, "calibrate": calibrate,
    })
    with progress_bars() as bars:
        if as_json:
            bars.stop()
        result = replay_ms_floor(floor_dir, cfg, progress=None if as_json else ProgressCallback(bars),
                                 validation=validate, fmt=fmt)
    summary = result.summary()
    if report is not None:
        from dungeon.tracking.report import write_replay_report

        write_replay_report(report, result, floor_dir)
        summary["report"] = str(report)
    if as_json:
        print_json(summary)
        return
    _print(summary, f"{floor_dir} ({'validation on the database walks' if validate else 'test walks'})")


def _print(s: dict[str, Any], title: str) -> None:
    from rich.table import Table

    t = Table(title=f"{title}: {s['walks']} walks, {s['scans']} scans",
              caption=f"walls: {s['walls'] or 'none'}; answered by the particles: "
                      f"{100 * s['tracked_by_particles']:.0f} % of scans; smoothed 68 % radius covers "
                      f"{100 * s.get('smoothed_coverage', float('nan')):.0f} % of scans; calibration: {s['calibration']}")
    t.add_column("estimator")
    for col in ("mean 2d", "median 2d", "p75 2d", "max 2d", "mean 3d", "x per scan"):
        t.add_column(col, justify="right")
    base = s["per_scan"]["mean_2d"]
    for key, label in ROWS:
        if key not in s:
            continue
        m = s[key]
        ratio = m["mean_2d"] / base if base else float("nan")
        t.add_row(label, *(f"{m[k]:.2f}" for k in ("mean_2d", "median_2d", "p75_2d", "max_2d", "mean_3d")),
                  f"{ratio:.2f}")
    out.print(t)


def register(app: typer.Typer) -> None:
    """Add this module's commands to `app`."""
    app.command("replay")(replay)
