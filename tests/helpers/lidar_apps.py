"""One short simulated walk written by each LiDAR app writer (built once per test session)."""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from pathlib import Path

BUILDING = {"width": 30.0, "depth": 20.0, "corridors_x": 1, "corridors_y": 2}


@functools.lru_cache(maxsize=None)
def simulated(app: str) -> Path:
    """day00 of a 20-second survey written as ``app`` (the same walk, clocks and WiFi for every app)."""
    from dungeon.simulate.scenario import simulate_scenario

    root = Path(tempfile.mkdtemp(prefix=f"sim_{app}_"))
    atexit.register(shutil.rmtree, root, True)
    simulate_scenario(root, seed=5, days=(0,), minutes=1 / 3, building=BUILDING, walk={"fps": 3.0}, lidar_app=app)
    return root / "day00"


def recording(app: str) -> Path:
    """The recording folder of :func:`simulated` (``app``'s export)."""
    day = simulated(app)
    return next(p for p in day.iterdir() if p.is_dir() and p.name != "truth")
