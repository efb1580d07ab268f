"""Simulator throughput: wall and CPU time to write a survey, split into WiFi-only and depth rendering.

Usage: .venv/bin/python benchmarks/bench_simulate.py [--minutes 3] [--fps 10] [--out DIR]
Prints frames/s, seconds per simulated minute and the extrapolation to a 30-minute survey.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=3.0)
    ap.add_argument("--fps", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()

    from dungeon.simulate.building import make_building
    from dungeon.simulate.radio import make_radio_map
    from dungeon.simulate.scenario import simulate_scenario, wifi_walk
    from dungeon.simulate.walker import WalkParams

    b = make_building(seed=a.seed)
    rm = make_radio_map(b, seed=a.seed)
    c0, t0 = time.process_time(), time.perf_counter()
    w = wifi_walk(b, rm, a.seed, 0, 30.0, WalkParams(fps=a.fps), 1.7e9)
    print(f"WiFi + walk only, 30-minute survey: {time.perf_counter() - t0:.1f} s wall, "
          f"{time.process_time() - c0:.1f} s CPU ({len(w.scan_times)} scans, {len(w.frame_times)} poses)")

    out = a.out or Path(tempfile.mkdtemp(prefix="bench-sim-"))
    c0, t0 = time.process_time(), time.perf_counter()
    sc = simulate_scenario(out, seed=a.seed, days=(0,), minutes=a.minutes, walk={"fps": a.fps})
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    d = sc.day(0)
    size = sum(f.stat().st_size for f in d.recording.iterdir())
    print(f"full day ({a.minutes:g} min, {d.frames} frames at {a.fps:g} fps): {wall:.1f} s wall, {cpu:.1f} s CPU, "
          f"{d.frames / wall:.0f} frames/s wall, recording {size / 1e6:.0f} MB")
    scale = 30.0 / a.minutes
    print(f"extrapolated 30-minute survey: {wall * scale / 60:.1f} min wall, {cpu * scale / 60:.1f} min CPU, "
          f"{size * scale / 1e9:.2f} GB; load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
