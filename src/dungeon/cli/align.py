"""CLI command: align (a later survey registered into the site frame, then merged and published)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, SpinnerColumn, TextColumn, TimeElapsedColumn
from rich.table import Table

from dungeon.cli.common import DataDirOpt, JsonOpt, Settings, SiteOpt, console, out, print_json, with_settings
from dungeon.errors import ConfigError
from dungeon.mapping.align import AlignParams


def register(app: typer.Typer) -> None:
    """Add this module's commands to `app`."""

    @app.command("align")
    @with_settings
    def align(
        site: str = SiteOpt,
        survey: int = typer.Option(..., "--survey", help="Id of the survey to align (see `dungeon info`)."),
        data_dir: Optional[Path] = DataDirOpt,
        builder: str = typer.Option(
            "map", "--cloud",
            help="How to build a missing survey cloud: 'quick' (recorded poses) or 'map' (drift-corrected `dungeon map`)."),
        settings: dict = Settings(AlignParams, {"voxel": "--voxel", "min_fitness": "--min-fitness", "max_rmse": "--max-rmse"}),
        wifi: bool = typer.Option(True, "--wifi/--no-wifi", help="Use the WiFi field to choose between mirror images."),
        publish: bool = typer.Option(True, "--publish/--no-publish", help="Merge and publish after aligning."),
        extend_site: bool = typer.Option(
            True, "--extend-site/--keep-site-cloud", help="Add the aligned cloud to the site cloud and redraw the floor plan."),
        json_out: bool = JsonOpt,
    ) -> None:
        """Register a later survey's cloud onto the site's and express its fingerprints in the site frame."""
        import getpass

        from dungeon.mapping.siteclouds import BUILDERS
        from dungeon.workflows.surveys import align_and_merge

        if builder not in BUILDERS:
            raise ConfigError(f"--cloud must be one of {', '.join(BUILDERS)}, got {builder!r}", field="cloud")
        voxel = settings["voxel"]  # the coarser stages' voxels, grid and evaluation distance follow it
        params = AlignParams(**settings, coarse_voxel=2.5 * voxel, fgr_voxel=5 * voxel, grid=2 * voxel,
                             eval_dist=2.5 * voxel)
        t0 = time.perf_counter()
        with Progress(SpinnerColumn(), TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                      TimeElapsedColumn(), console=console, transient=True) as bars:
            stage = bars.add_task("aligning", total=None)

            def map_progress(what: str, total: int) -> Callable[[int], None]:
                task = bars.add_task(f"  map: {what}", total=total)
                return lambda n=1: bars.advance(task, n)

            res = align_and_merge(
                data_dir, site, survey, params=params, builder=builder, use_wifi=wifi, publish=publish,
                extend_site=extend_site, progress=lambda msg: bars.update(stage, description=f"aligning: {msg}"),
                map_progress=map_progress, who=getpass.getuser(),
            )
        seconds = time.perf_counter() - t0
        if json_out:
            print_json(res.as_dict() | {"seconds": seconds})
            return
        t = Table(title=f"survey {survey} aligned into site {site!r} (reference survey {res.reference_survey})")
        t.add_column("")
        t.add_column("value", justify="right")
        t.add_row("yaw (deg)", f"{res.yaw_deg:.2f}")
        t.add_row("translation (m)", ", ".join(f"{v:.2f}" for v in res.translation))
        t.add_row("ICP fitness", f"{res.fitness:.3f}")
        t.add_row("inlier RMSE (m)", f"{res.rmse:.3f}")
        t.add_row("decided by", res.decided_by)
        t.add_row("WiFi residual (m, median)", "-" if res.wifi_residual_m is None else f"{res.wifi_residual_m:.2f}")
        t.add_row("fingerprints moved", str(res.fingerprints_moved))
        t.add_row("published version", "-" if res.version is None else str(res.version))
        t.add_row("site cloud points", str(res.site_cloud_points))
        t.add_row("floor plans", ", ".join(res.floorplans))
        for f in res.floors:
            t.add_row(f"survey floor at {f.own_z:.1f} m -> site {f.site_z:.1f} m",
                      f"fitness {f.fitness:.2f}" + ("" if f.aligned else " (not aligned)"))
        t.add_row("trajectories stored", ", ".join(res.trajectories) or "-")
        t.add_row("seconds", f"{seconds:.1f}")
        out.print(t)
