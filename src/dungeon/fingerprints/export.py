"""Export a fingerprint table: the original ``dataset.csv`` layout, a wide CSV, or Parquet.

Files are written to a temporary name beside the target and renamed, so a failed export leaves
no partial file.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from datetime import datetime
from pathlib import Path
from typing import Iterator

import numpy as np

from dungeon.errors import ConfigError
from dungeon.recordings.wifi_csv import zone
from dungeon.types import FingerprintTable, site_to_arkit

EXPORT_FORMATS = ("dungeon-csv", "csv", "parquet")


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """A temporary path that replaces ``target`` when the block succeeds."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise


def _fmt(v: float) -> str:
    return "" if math.isnan(v) else repr(float(v))


def export_dungeon_csv(table: FingerprintTable, path: str | Path, *, tz: str = "America/New_York",
                       fill: float | None = None) -> Path:
    """The original layout: ``1,2,3,write_time,<bssid>...``, x y z in the ARKit frame (y up)."""
    zi = zone(tz)
    xyz = site_to_arkit(table.positions)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        fh.write(",".join(["1", "2", "3", "write_time", *table.bssids]) + "\n")
        for i in range(len(table)):
            t = table.times[i]
            wt = "" if not np.isfinite(t) else datetime.fromtimestamp(math.floor(t), tz=zi).strftime("%Y-%m-%d %H:%M:%S")
            row = table.rssi[i].astype(float)
            if fill is not None:
                row = np.where(np.isnan(row), fill, row)
            fh.write(",".join([repr(float(xyz[i, 0])), repr(float(xyz[i, 1])), repr(float(xyz[i, 2])), wt,
                               *(_fmt(v) for v in row)]) + "\n")
    return Path(path)


def to_frame(table: FingerprintTable, *, fill: float | None = -100.0):
    """A pandas DataFrame: id, survey, time, x, y, z (site frame), floor, building, then one column per BSSID."""
    import pandas as pd

    rssi = table.rssi.astype(np.float64)
    if fill is not None:
        rssi = np.where(np.isnan(rssi), fill, rssi)
    base = pd.DataFrame({
        "id": table.ids, "survey": table.survey_ids if table.survey_ids is not None else -1,
        "time": table.times, "x": table.positions[:, 0], "y": table.positions[:, 1], "z": table.positions[:, 2],
        "floor": table.floors, "building": table.buildings,
    })
    aps = pd.DataFrame(rssi, columns=list(table.bssids))
    return pd.concat([base, aps], axis=1)


def export_table(table: FingerprintTable, path: str | Path, fmt: str, *, tz: str = "America/New_York",
                 fill: float | None = -100.0) -> Path:
    """Write ``table`` to ``path`` in ``fmt`` (one of :data:`EXPORT_FORMATS`)."""
    if fmt == "dungeon-csv":
        return export_dungeon_csv(table, path, tz=tz, fill=fill)
    if fmt == "csv":
        df = to_frame(table, fill=fill)
        with atomic_path(path) as tmp:
            df.to_csv(tmp, index=False)
        return Path(path)
    if fmt == "parquet":
        df = to_frame(table, fill=fill)
        with atomic_path(path) as tmp:
            df.to_parquet(tmp, index=False)
        return Path(path)
    raise ConfigError(f"unknown export format {fmt!r}: expected one of {', '.join(EXPORT_FORMATS)}", field="format")
