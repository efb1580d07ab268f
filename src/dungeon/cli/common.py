"""Options and output helpers shared by the command modules."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Optional

import click
import typer
from rich.console import Console

from dungeon.errors import DungeonError

console = Console(stderr=True)
out = Console()

DataDirOpt = typer.Option(
    None, "--data-dir", envvar="DUNGEON_DATA_DIR", help="Folder holding one SQLite file per site."
)
SiteOpt = typer.Option(..., "--site", help="Site name (letters, digits, '_', '-', '.').")
JsonOpt = typer.Option(False, "--json", help="Print one JSON object instead of tables.")


def report_error(exc: BaseException) -> int:
    """Print an error as one clear line on stderr and return its exit code."""
    if isinstance(exc, DungeonError):
        console.print(f"[bold red]error:[/] {exc.describe()}", highlight=False, soft_wrap=True)
        return exc.exit_code
    if isinstance(exc, click.exceptions.Abort):
        console.print("[red]aborted[/]")
        return 130
    if isinstance(exc, click.ClickException):
        console.print(f"[bold red]error:[/] {exc.format_message()}", highlight=False, soft_wrap=True)
        return exc.exit_code or 2
    if isinstance(exc, KeyboardInterrupt):
        return 130
    if isinstance(exc, (FileNotFoundError, IsADirectoryError, PermissionError)):
        console.print(f"[bold red]error:[/] {exc.filename}: {exc.strerror}", highlight=False, soft_wrap=True)
        return 2
    console.print(f"[bold red]internal error:[/] {type(exc).__name__}: {exc}", highlight=False, soft_wrap=True)
    return 70


def print_json(obj: Any) -> None:
    """Print ``obj`` as JSON on stdout (NaN becomes null)."""
    sys.stdout.write(json.dumps(_clean(obj), indent=2, default=str) + "\n")
    sys.stdout.flush()


def _clean(obj: Any) -> Any:
    from dungeon.jsonutil import to_jsonable

    return to_jsonable(obj)


def optional_path(value: Optional[str]) -> Optional[Path]:
    """None or a Path."""
    return Path(value) if value else None
