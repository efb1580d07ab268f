"""CLI command: ``dungeon map RECORDING_DIR --out MAPDIR`` (LiDAR mapping of one MultiScan recording)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from dungeon.cli.common import JsonOpt, console, out, print_json


def _bars(progress: Progress) -> Callable[[str, int], Callable[[int], None]]:
    def start(stage: str, total: int) -> Callable[[int], None]:
        task = progress.add_task(stage, total=max(total, 1))
        return lambda n=1: progress.advance(task, n)

    return start


def register(app: typer.Typer) -> None:
    """Add this module's commands to `app`."""

    @app.command("map")
    def map_cmd(
        recording: Path = typer.Argument(..., help="MultiScan recording folder."),
        out_dir: Path = typer.Option(..., "--out", help="Map folder to write (created if missing)."),
        window: float = typer.Option(20.0, "--window", help="Fragment window length, seconds."),
        step: float = typer.Option(10.0, "--step", help="Step between fragment windows, seconds."),
        frame_dt: float = typer.Option(0.2, "--frame-dt", help="Use one depth frame every this many seconds."),
        voxel: float = typer.Option(0.05, "--voxel", help="TSDF voxel size, metres."),
        site_voxel: float = typer.Option(0.05, "--cloud-voxel", help="Voxel of the site cloud, metres."),
        px_per_m: float = typer.Option(10.0, "--px-per-m", help="Floor-plan resolution, pixels per metre."),
        loop_radius: float = typer.Option(3.0, "--loop-radius", help="Loop candidates: tracks within this, metres."),
        workers: Optional[int] = typer.Option(None, "--workers", help="Process-pool size (default: CPU count)."),
        scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler address (tcp://host:8786)."),
        keep_work: bool = typer.Option(False, "--keep-work", help="Keep the fragment clouds under MAPDIR/work."),
        as_json: bool = JsonOpt,
    ) -> None:
        """Map a recording: drift-corrected trajectory.jsonl, cloud.ply, floorplan.png (+ .json)."""
        from dungeon.errors import ConfigError
        from dungeon.mapping.pipeline import MapConfig, map_recording, with_overrides

        if workers is not None and workers < 1:
            raise ConfigError("--workers must be at least 1", field="workers")
        cfg = with_overrides(MapConfig(), window_s=window, step_s=step, frame_dt_s=frame_dt, voxel_m=voxel,
                             cloud_voxel_m=voxel, site_voxel_m=site_voxel, floorplan_px_per_m=px_per_m,
                             loop_radius_m=loop_radius, workers=workers, scheduler=scheduler,
                             keep_work=keep_work)
        with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=console, transient=True) as progress:
            res = map_recording(recording, out_dir, cfg, progress=_bars(progress))
        s, t = res.stats, res.timings
        summary = {
            "out": str(res.out), "frames": s["frames"], "frames_used": s["frames_used"],
            "fragments": s["fragments"], "loop_candidates": s["loop_candidates"],
            "loops_kept": s["loop_edges_kept"], "cloud_points": s["cloud_points"],
            "files": {"trajectory": "trajectory.jsonl", "cloud": "cloud.ply", "floorplan": "floorplan.png",
                      "floorplan_transform": "floorplan.json", "run": "map_run.json"},
            "timings_s": {k: round(v, 2) for k, v in t.items()},
        }
        if as_json:
            print_json(summary)
            return
        table = Table(title=f"map of {recording.name}")
        table.add_column("item")
        table.add_column("value", justify="right")
        for k in ("frames", "frames_used", "fragments", "loop_candidates", "loops_kept", "cloud_points"):
            table.add_row(k.replace("_", " "), str(summary[k]))
        for k, v in summary["timings_s"].items():
            table.add_row(k.replace("_s", "").replace("_", " ") + " (s)", f"{v:.1f}")
        table.add_row("written to", str(res.out))
        out.print(table)
