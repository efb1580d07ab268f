"""The public benchmark datasets as fingerprint tables (parsed once per process, cached)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

from dungeon.config import shared_data_dir
from dungeon.errors import NotFoundError
from dungeon.recordings.uji import DEFAULT_FLOOR_HEIGHT
from dungeon.types import FingerprintTable


def _root(root: str | Path | None, sub: str) -> Path:
    p = Path(root) if root is not None else shared_data_dir() / sub
    if not p.exists():
        raise NotFoundError(f"dataset not found (set DUNGEON_SHARED_DATA or pass the path)", path=p)
    return p


@lru_cache(maxsize=4)
def _uji(root: str, floor_height: float) -> tuple[FingerprintTable, FingerprintTable]:
    from dungeon.recordings.uji import UjiCsvReader

    r = UjiCsvReader()
    p = Path(root)
    return (r.read(p / "trainingData.csv").to_fingerprints(floor_height=floor_height),
            r.read(p / "validationData.csv").to_fingerprints(floor_height=floor_height))


def uji_indoorloc(root: str | Path | None = None,
                  floor_height: float = DEFAULT_FLOOR_HEIGHT) -> tuple[FingerprintTable, FingerprintTable]:
    """UJIIndoorLoc (training, validation) tables (cached; do not modify them)."""
    return _uji(str(_root(root, "ujiindoorloc")), float(floor_height))


@lru_cache(maxsize=2)
def _longterm(root: str) -> Any:
    from dungeon.recordings.uji import UjiLongTermReader

    return UjiLongTermReader().read(Path(root))


def uji_longterm(root: str | Path | None = None) -> Any:
    """The UJI long-term dataset object (cached)."""
    return _longterm(str(_root(root, "uji_longterm")))


@lru_cache(maxsize=4)
def _ms(folder: str) -> FingerprintTable:
    from dungeon.recordings.ms_trace import MsTraceReader

    return MsTraceReader().read(Path(folder)).to_fingerprints(fresh_within_s=2.0)


def ms_floor(floor: str = "F1", root: str | Path | None = None) -> FingerprintTable:
    """One MS Indoor 2020 floor (site1) as a table: fresh readings (2 s), interpolated positions."""
    base = _root(root, "ms_indoor_2020")
    folder = base / "site1" / floor if (base / "site1").is_dir() else base / floor
    if not folder.is_dir():
        raise NotFoundError(f"no MS floor folder {floor!r}", path=folder)
    return _ms(str(folder))


@lru_cache(maxsize=2)
def _equad(path: str) -> FingerprintTable:
    from dungeon.recordings.dungeon_files import DungeonCsvReader

    return DungeonCsvReader().read(Path(path)).to_fingerprints()


def equad01(path: str | Path | None = None) -> FingerprintTable:
    """The original Equad-01 fingerprint table (site frame, z up)."""
    p = Path(path) if path is not None else _root(None, "dungeonassistant") / "equad01_dataset.csv"
    if not p.is_file():
        raise NotFoundError("Equad-01 table not found", path=p)
    return _equad(str(p))
