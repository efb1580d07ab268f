"""The reader Protocol and the format registry.

Each format lives in its own module and is named here by ``module:Class`` so that importing the
registry does not import every reader. ``read(path, fmt)`` returns the reader's typed object;
objects that can become a fingerprint table implement ``to_fingerprints()``.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path
from typing import Any, Iterator, Protocol, runtime_checkable

from dungeon.errors import InputError, UnknownFormatError
from dungeon.types import FingerprintTable

#: format name -> "module:Class" (import path of the reader class)
FORMATS: dict[str, str] = {
    "wifi-csv": "dungeon.recordings.wifi_csv:WifiCsvReader",
    "multiscan": "dungeon.recordings.multiscan:MultiScanReader",
    "3dscannerapp": "dungeon.recordings.scanner3d:Scanner3dReader",
    "strayscanner": "dungeon.recordings.strayscanner:StrayScannerReader",
    "trajectory-jsonl": "dungeon.recordings.dungeon_files:TrajectoryJsonlReader",
    "dungeon-csv": "dungeon.recordings.dungeon_files:DungeonCsvReader",
    "getsensordata": "dungeon.recordings.getsensordata:GetSensorDataReader",  # before ms-trace: both read .txt
    "ms-trace": "dungeon.recordings.ms_trace:MsTraceReader",
    "uji": "dungeon.recordings.uji:UjiCsvReader",
    "uji-longterm": "dungeon.recordings.uji:UjiLongTermReader",
}


@runtime_checkable
class Reader(Protocol):
    """Reads one format into typed objects, validating as it reads."""

    name: str

    def sniff(self, path: Path) -> bool:
        """True when ``path`` looks like this format (cheap: names and first bytes only)."""
        ...

    def read(self, path: Path, **options: Any) -> Any:
        """Parse ``path``; raise :class:`dungeon.errors.InputError` naming file/line/field."""
        ...


@runtime_checkable
class ToFingerprints(Protocol):
    """A recording that can be imported as fingerprints."""

    def to_fingerprints(self, **options: Any) -> FingerprintTable: ...


def csv_first_line(path: str | Path, limit: int = 1 << 20) -> bytes | None:
    """The first line of a ``.csv`` file (a UTF-8 byte-order mark dropped), for sniffing; None otherwise."""
    p = Path(path)
    if not (p.is_file() and p.suffix.lower() == ".csv"):
        return None
    try:
        with open(p, "rb") as fh:
            return fh.readline(limit).removeprefix(b"\xef\xbb\xbf")
    except OSError:
        return None


def iter_json_lines(path: Path) -> Iterator[tuple[int, Any]]:
    """(line number, parsed value) for each non-blank line of a JSON-lines file.

    A line that is not JSON raises :class:`InputError` naming the file and line.
    """
    with open(path, "rb") as fh:
        for lineno, raw in enumerate(fh, 1):
            if not raw.strip():
                continue
            try:
                yield lineno, json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise InputError("not a JSON object (truncated line?)", path=path, line=lineno) from None


def get_reader(fmt: str) -> Reader:
    """The reader registered under ``fmt``."""
    target = FORMATS.get(fmt)
    if target is None:
        raise UnknownFormatError(
            f"unknown format {fmt!r}: expected one of {', '.join(sorted(FORMATS))}", field="format"
        )
    module, cls = target.split(":")
    return getattr(importlib.import_module(module), cls)()


def guess_format(path: str | Path) -> str:
    """The first registered format whose reader sniffs ``path``."""
    p = Path(path)
    for fmt in FORMATS:
        try:
            reader = get_reader(fmt)
        except (ImportError, AttributeError):
            continue
        if reader.sniff(p):
            return fmt
    raise UnknownFormatError(
        f"cannot tell the format: pass --format (one of {', '.join(sorted(FORMATS))})", path=p
    )


def read(path: str | Path, fmt: str | None = None, **options: Any) -> Any:
    """Read ``path`` with the reader for ``fmt`` (guessed when None)."""
    p = Path(path)
    return get_reader(fmt or guess_format(p)).read(p, **options)
