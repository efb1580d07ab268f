"""Settings shared by the CLI and the service, with DUNGEON_* environment overrides."""

from __future__ import annotations

import os
import re
from pathlib import Path

from dungeon.errors import ConfigError

SITE_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def data_dir(explicit: str | Path | None = None) -> Path:
    """The data directory: the explicit value, else $DUNGEON_DATA_DIR, else ./dungeon-data."""
    value = explicit or os.environ.get("DUNGEON_DATA_DIR") or "dungeon-data"
    return Path(value).expanduser()


def check_site_name(site: str) -> str:
    """A site name is a safe file stem: letters, digits, '_', '-', '.'; no path characters."""
    if not isinstance(site, str) or not SITE_NAME_RE.match(site) or ".." in site:
        raise ConfigError(
            f"invalid site name {site!r}: expected 1-64 of letters, digits, '_', '-', '.' "
            "(no path characters)",
            field="site",
        )
    if site.lower() == "tokens":
        raise ConfigError("site name 'tokens' is reserved (the service's token store)", field="site")
    return site


def shared_data_dir() -> Path:
    """Where the real public datasets live: $DUNGEON_SHARED_DATA or ../shared/data beside the repo."""
    env = os.environ.get("DUNGEON_SHARED_DATA")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[2]
    return repo.parent / "shared" / "data"
