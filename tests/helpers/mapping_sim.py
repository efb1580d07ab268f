"""A short simulated survey shared by the mapping tests (built once per test session)."""

from __future__ import annotations

import atexit
import functools
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from dungeon.workflows.demo_truth import ate_m as ate  # noqa: F401 - the one ATE (RMSE after a rigid fit)

BUILDING = {"width": 40.0, "depth": 30.0, "corridors_x": 2, "corridors_y": 2}


#: harsh ARKit drift (yaw 5 deg/min, 3 % scale, lateral 0.02) with the default jumps, limited tracking and drops
WALK = (("fps", 4.0), ("arkit.yaw_drift_deg_per_min", 5.0), ("arkit.lateral_drift", 0.02), ("arkit.scale_error", 0.03))


@functools.lru_cache(maxsize=None)
def make_day(minutes: float = 3.0, walk: tuple = WALK, seed: int = 3) -> Path:
    """``day00`` folder of a simulated survey (MultiScan recording + ``truth/``)."""
    from dungeon.simulate.scenario import simulate_scenario

    root = Path(tempfile.mkdtemp(prefix="mapping_sim_"))
    atexit.register(shutil.rmtree, root, True)
    simulate_scenario(root, seed=seed, days=(0,), minutes=minutes, building=BUILDING, walk=dict(walk))
    return root / "day00"


def recording_dir(day: Path) -> Path:
    """The MultiScan folder of a simulated day."""
    return next(p for p in day.iterdir() if p.is_dir() and p.name != "truth")


def truth_positions(day: Path) -> tuple[np.ndarray, np.ndarray]:
    """(times ns, true positions (N, 3) in the recording's ARKit frame) from ``truth/trajectory.jsonl``."""
    rows = [json.loads(line) for line in (day / "truth" / "trajectory.jsonl").read_text().splitlines() if line]
    return np.array([r["timestamp"] for r in rows], np.int64), np.array([r["location"] for r in rows], float)


def make_pose(yaw: float, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """A 4x4 ARKit pose turned by ``yaw`` (rad) about the gravity axis (+y) and placed at ``t``."""
    m = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    m[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    m[:3, 3] = t
    return m
