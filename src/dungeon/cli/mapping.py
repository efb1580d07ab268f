"""CLI command: ``dungeon map RECORDING_DIR --out MAPDIR`` (LiDAR mapping of one recording, any app)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from dungeon.cli.common import JsonOpt, Settings, console, out, print_json, with_settings
from dungeon.mapping.pipeline import MapConfig


def _bars(progress: Progress) -> Callable[[str, int], Callable[[int], None]]:
    def start(stage: str, total: int) -> Callable[[int], None]:
        task = progress.add_task(stage, total=max(total, 1))
        return lambda n=1: progress.advance(task, n)

    return start


def timing_label(key: str) -> str:
    """A stage timing's row label: ``breaks_and_scale_s`` -> ``breaks and scale (s)``."""
    return key.removesuffix("_s").replace("_", " ") + " (s)"


def _thickness(q) -> dict:
    """{"reported"|"corrected": {"median", "p90"}} in cm, for the poses that have a figure."""
    if q is None:
        return {}
    return {name: {"median": round(th.median_m * 100, 3), "p90": round(th.p90_m * 100, 3)}
            for name, th in (("reported", q.reported), ("corrected", q.corrected)) if th is not None}


def register(app: typer.Typer) -> None:
    """Add this module's commands to `app`."""

    @app.command("map")
    @with_settings
    def map_cmd(
        recording: Path = typer.Argument(..., help="LiDAR recording folder: MultiScan, or a 3D Scanner App 'All Data' export."),
        out_dir: Path = typer.Option(..., "--out", help="Map folder to write (created if missing)."),
        settings: dict = Settings(MapConfig, {
            "fragment.window_s": "--window", "fragment.step_s": "--step", "fragment.frame_dt_s": "--frame-dt",
            "fragment.voxel_m": "--voxel", "site_voxel_m": "--cloud-voxel", "floorplan_px_per_m": "--px-per-m",
            "loops.loop_radius_m": "--loop-radius", "fragment.depth_jump_m": "--depth-jump-filter",
            "breaks.detect": "--breaks/--no-breaks", "workers": "--workers", "scheduler": "--scheduler",
            "keep_work": "--keep-work"}),
        truth: Optional[Path] = typer.Option(
            None, "--truth", help="A simulated day's truth/ folder: also print the trajectory error (ATE) of the "
            "reported and the corrected poses against it, frames paired by the device clock."),
        as_json: bool = JsonOpt,
    ) -> None:
        """Map a recording: drift-corrected trajectory.jsonl, cloud.ply, floorplan.png (+ .json), map_run.json."""
        from dungeon.mapping.pipeline import map_recording

        # --voxel sets the fragments' TSDF voxel and their cloud's together
        cfg = MapConfig().replace(**settings, **{"fragment.cloud_voxel_m": settings["fragment.voxel_m"]})
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=console, transient=True) as progress:
            res = map_recording(recording, out_dir, cfg, progress=_bars(progress))
        s, t = res.stats, res.timings
        summary = {
            "out": str(res.out), "frames": s.frames, "frames_used": s.frames_used, "fragments": s.fragments,
            "segments": s.segments, "breaks_found": s.breaks_found, "breaks_kept": s.breaks_kept,
            "bridges_verified": s.bridges_verified, "loop_candidates": s.loop_candidates,
            "loops_verified": s.loops_verified, "loops_kept": s.loops_kept,
            "drift_level": [round(s.drift_level_yaw, 2), round(s.drift_level_shift, 2)],
            "odometry_scale": round(s.odometry_scale, 4),
            "kept_reported": s.kept_reported, "cloud_points": s.cloud_points,
            "files": {"trajectory": "trajectory.jsonl", "cloud": "cloud.ply", "floorplan": "floorplan.png",
                      "floorplan_transform": "floorplan.json", "run": "map_run.json"},
            "timings_s": {k: round(v, 2) for k, v in t.items()},
            "wall_thickness_cm": _thickness(s.quality),
            "walls_off_axis_deg": s.floorplan.get("walls_off_axis_deg"),
            "refined": None if s.refine is None else s.refine.refined,
        }
        if truth is not None:
            from dungeon.workflows.demo_truth import map_error

            summary["truth"] = map_error(res.out, truth).as_dict()
        if as_json:
            print_json(summary)
            return
        table = Table(title=f"map of {recording.name}")
        table.add_column("item")
        table.add_column("value", justify="right")
        for k in ("frames", "frames_used", "fragments", "segments", "breaks_found", "breaks_kept",
                  "bridges_verified", "loop_candidates", "loops_verified", "loops_kept", "drift_level", "odometry_scale",
                  "cloud_points"):
            table.add_row(k.replace("_", " "), str(summary[k]))
        for which, th in summary["wall_thickness_cm"].items():
            table.add_row(f"wall thickness, {which} poses (cm)", f"median {th['median']:.2f}, p90 {th['p90']:.2f}")
        if s.refine is not None:
            table.add_row("frames refined to the model", f"{s.refine.refined} of {s.refine.frames} "
                          f"(median {s.refine.median_shift_m * 1000:.1f} mm, {s.refine.median_turn_deg:.2f} deg)")
        if summary["walls_off_axis_deg"] is not None:
            table.add_row("plan walls off axis (deg)", f"{summary['walls_off_axis_deg']:.2f}")
        if s.kept_reported:
            table.add_row("drift", "left as reported (the loops agree with it)")
        for k, v in summary["timings_s"].items():
            table.add_row(timing_label(k), f"{v:.1f}")
        if truth is not None:
            e = summary["truth"]
            table.add_row("ATE vs truth (m)", f"{e['raw_ate_m']:.3f} raw -> {e['corrected_ate_m']:.3f} corrected "
                          f"({e['ratio']:.2f}x, {e['frames']} frames by {e['paired_by']})")
        table.add_row("written to", str(res.out))
        out.print(table)
