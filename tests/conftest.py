"""Shared fixtures: where the real data lives, scratch data directories."""

from __future__ import annotations

from pathlib import Path

import pytest

from dungeon.config import shared_data_dir

SHARED = shared_data_dir()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data beside the checkout (real public datasets, read-only)."""
    if not SHARED.is_dir():
        pytest.fail(f"real data folder missing: {SHARED} (set DUNGEON_SHARED_DATA)")
    return SHARED


@pytest.fixture()
def data_dir(tmp_path: Path) -> Path:
    """An empty data directory for one test."""
    d = tmp_path / "data"
    d.mkdir()
    return d
