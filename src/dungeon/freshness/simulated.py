"""Ageing-study inputs from the simulator: a written multi-day scenario, or the radio model alone.

- :func:`scenario_periods` reads a folder written by
  :func:`dungeon.simulate.scenario.simulate_scenario` (``dayNN/truth/scans.npz``: each fresh scan's
  true time, building-frame position and RSSI) and splits each day's walk into alternating time
  blocks: even blocks are that day's "training" fingerprints, odd blocks its test scans.
- :func:`simulated_periods` skips the (slow) LiDAR and file writing: it samples the corridors of a
  simulated building every ``spacing_m`` (test points half a step further on), and draws each day's
  scans from the same radio model and its change over days (:meth:`RadioMap.on_day`).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Iterable

import numpy as np

from dungeon.errors import InputError
from dungeon.types import FingerprintTable

_DAY_RE = re.compile(r"^day(\d+)$")


def is_scenario(path: str | Path) -> bool:
    """True for a folder written by ``simulate_scenario`` (scenario.json or dayNN/truth/scans.npz)."""
    p = Path(path)
    if not p.is_dir():
        return False
    return (p / "scenario.json").is_file() or any(
        (d / "truth" / "scans.npz").is_file() for d in p.iterdir() if _DAY_RE.match(d.name))


def _table(bssids: list[str], cols: list[str], rssi: np.ndarray, pos: np.ndarray, times: np.ndarray,
           floor_height: float) -> FingerprintTable:
    """A table over the column set ``bssids`` from scans over ``cols``."""
    n = len(pos)
    out = np.full((n, len(bssids)), np.nan, dtype=np.float32)
    index = {b: j for j, b in enumerate(bssids)}
    out[:, [index[c] for c in cols]] = rssi
    floors = np.floor(np.asarray(pos)[:, 2] / floor_height + 1e-9).astype(np.int64) if floor_height > 0 else np.zeros(n, np.int64)
    return FingerprintTable(
        bssids=list(bssids), rssi=out, positions=np.asarray(pos, float), floors=floors,
        buildings=np.zeros(n, np.int64), times=np.asarray(times, float), ids=np.arange(n, dtype=np.int64),
    )


def scenario_periods(folder: str | Path, block_s: float = 30.0) -> dict[int, tuple[FingerprintTable, FingerprintTable]]:
    """Day -> (training, test) tables of a written scenario (alternating ``block_s`` time blocks)."""
    root = Path(folder)
    days = sorted((int(m.group(1)), d) for d in root.iterdir() if (m := _DAY_RE.match(d.name)) and d.is_dir())
    if not days:
        raise InputError("no dayNN/ folders: expected a scenario written by simulate_scenario", path=root)
    raw = {}
    for day, d in days:
        f = d / "truth" / "scans.npz"
        if not f.is_file():
            raise InputError("missing truth/scans.npz (the simulator's per-scan truth)", path=d)
        z = np.load(f)
        for key in ("times", "pos_building", "rssi", "bssids"):
            if key not in z.files:
                raise InputError(f"no array {key!r}", path=f, field=key)
        fh = 3.6
        bj = d / "truth" / "building.json"
        if bj.is_file():
            fh = float(json.loads(bj.read_text()).get("floor_height", fh))
        raw[day] = (z["times"], z["pos_building"], z["rssi"], [str(b) for b in z["bssids"]], fh)
    bssids = sorted({b for v in raw.values() for b in v[3]})
    out = {}
    for day, (t, pos, rssi, cols, fh) in raw.items():
        if len(t) < 4:
            raise InputError(f"day {day} has {len(t)} scans: too few to split into training and test", path=root)
        block = np.floor((t - t[0]) / block_s).astype(np.int64) % 2 == 0
        table = _table(bssids, cols, rssi, pos, t, fh)
        out[day] = (table.subset(block), table.subset(~block))
    return out


def corridor_points(building, spacing_m: float, offset_m: float = 0.0) -> np.ndarray:
    """Points every ``spacing_m`` along the corridor centre lines (x, y), starting ``offset_m`` in."""
    pts = []
    for (ax, ay), (bx, by) in building.segments:
        a, b = np.array([ax, ay], float), np.array([bx, by], float)
        length = float(np.linalg.norm(b - a))
        if length <= 0:
            continue
        s = np.arange(offset_m, length + 1e-9, spacing_m)
        pts.append(a + (b - a) * (s[:, None] / length))
    xy = np.concatenate(pts) if pts else np.zeros((0, 2))
    return np.unique(np.round(xy, 3), axis=0)


def simulated_periods(
    seed: int = 7,
    days: Iterable[int] = (0, 1, 2, 10),
    spacing_m: float = 1.5,
    building: dict | None = None,
    height_m: float = 1.2,
) -> dict[int, tuple[FingerprintTable, FingerprintTable]]:
    """Day -> (training, test) tables from the simulator's radio model (no LiDAR, no files)."""
    from dungeon.simulate.building import BuildingParams, make_building
    from dungeon.simulate.radio import make_radio_map

    b = make_building(BuildingParams(**{"seed": seed, **(building or {})}))
    radio0 = make_radio_map(b, seed=seed)
    train_xy = corridor_points(b, spacing_m)
    test_xy = corridor_points(b, spacing_m, offset_m=spacing_m / 2)
    t0 = 1.7e9
    per_day = {}
    for d in sorted({int(x) for x in days}):
        r = radio0.on_day(d, b, seed)
        parts = []
        for k, xy in enumerate((train_xy, test_xy)):
            pos = np.column_stack([xy, np.full(len(xy), height_m)])
            rssi = r.scan(r.mean_rssi(pos, b), np.random.default_rng([seed, d, 50 + k]))
            times = t0 + d * 86400.0 + k * 3600.0 + np.arange(len(xy), dtype=float) * 2.0
            parts.append((pos, rssi, times))
        per_day[d] = (list(r.bssids), parts, b.params.floor_height)
    bssids = sorted({x for v in per_day.values() for x in v[0]})
    return {
        d: tuple(_table(bssids, cols, rssi, pos, times, fh) for pos, rssi, times in parts)
        for d, (cols, parts, fh) in per_day.items()
    }
