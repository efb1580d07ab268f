"""Time and peak memory of `dungeon map` on a simulated survey (default: 30 minutes, 100 m x 120 m floor).

    .venv/bin/python benchmarks/bench_mapping.py --minutes 30 --workers 2
    .venv/bin/python benchmarks/bench_mapping.py --minutes 10 --width 40 --depth 30 --corridors 2 --fps 4 --seed 3

Prints the simulation time (not part of mapping), each mapping stage's time, the CPU time of the
mapping (user + sys of this process and its workers: the figure to compare on a shared machine),
peak resident memory of the main process, of the largest worker and of all of them together
(sampled every 0.2 s; the kernel's maxrss of a spawned worker starts at its parent's size, so it
is not used), the trajectory error before and after, and the ratio of mapping time to walk time
(goal: below 1). With ``--minutes`` shorter than 30 it also
prints a linear extrapolation to 30 minutes (fragments and loop pairs both grow linearly, since
loop candidates are capped per fragment), labelled as such.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path


class _Memory:
    """Peak RSS (MB) of this process, of its largest child and of the whole tree, sampled in a thread."""

    def __init__(self, every_s: float = 0.2) -> None:
        import threading

        self.main = self.child = self.total = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(every_s,), daemon=True)

    def _run(self, every_s: float) -> None:
        import psutil

        me = psutil.Process()
        while not self._stop.is_set():
            try:
                main = me.memory_info().rss / 1e6
                kids = [c.memory_info().rss / 1e6 for c in me.children(recursive=True)]
            except psutil.Error:
                kids, main = [], self.main
            self.main, self.child = max(self.main, main), max([self.child, *kids])
            self.total = max(self.total, main + sum(kids))
            time.sleep(every_s)

    def __enter__(self) -> "_Memory":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _cpu_s() -> float:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> int:
    """Run the benchmark and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--fps", type=float, default=5.0, help="camera records a second written by the simulator")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--width", type=float, default=100.0)
    ap.add_argument("--depth", type=float, default=120.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--drift", choices=("default", "harsh"), default="default",
                    help="ARKit-like drift: the simulator's default (mild) or harsh (yaw 5 deg/min, scale 3 %%, "
                         "lateral 0.02), as in tests/helpers/mapping_sim.py; relocalization jumps, limited "
                         "tracking and dropped frames as the simulator's defaults either way")
    ap.add_argument("--corridors", type=int, default=None, help="corridors each way (simulator default if unset)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the simulated survey and map here")
    args = ap.parse_args()

    from dungeon.mapping.pipeline import MapConfig, map_recording
    from dungeon.simulate.scenario import simulate_scenario
    from dungeon.workflows.demo_truth import map_error

    root = args.keep or Path(tempfile.mkdtemp(prefix="bench_mapping_"))
    try:
        t = time.perf_counter()
        if not (root / "day00").is_dir():
            walk = {"fps": args.fps}
            if args.drift == "harsh":
                walk.update({"arkit.yaw_drift_deg_per_min": 5.0, "arkit.lateral_drift": 0.02,
                             "arkit.scale_error": 0.03})
            building = {"width": args.width, "depth": args.depth}
            if args.corridors:
                building.update(corridors_x=args.corridors, corridors_y=args.corridors)
            simulate_scenario(root, seed=args.seed, days=(0,), minutes=args.minutes, building=building, walk=walk)
        sim_s = time.perf_counter() - t
        day = root / "day00"
        rec = next(p for p in day.iterdir() if p.is_dir() and p.name != "truth")
        depth_mb = sum(p.stat().st_size for p in rec.iterdir()) / 1e6
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        cfg = MapConfig().replace(workers=args.workers)
        t, cpu0 = time.perf_counter(), _cpu_s()
        with _Memory() as mem:
            res = map_recording(rec, root / "map", cfg)
        map_s, map_cpu = time.perf_counter() - t, _cpu_s() - cpu0
        rss_main = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        err = map_error(root / "map", day / "truth")  # frames paired by the device clock
        before, after = err.raw_ate_m, err.corrected_ate_m
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)

    walk_s = args.minutes * 60
    print(f"survey: {args.minutes:g} min simulated walk, {args.width:g} m x {args.depth:g} m floor, "
          f"{res.stats.frames} camera frames at {args.fps:g} fps, recording {depth_mb:.0f} MB "
          f"(simulation took {sim_s:.0f} s, not counted)")
    print(f"mapping on {args.workers} workers: {map_s:.1f} s = {map_s / walk_s:.2f} x the walk "
          f"(goal < 1.00); CPU time {map_cpu:.0f} s (user + sys, main process and workers)")
    print("where the time goes:")
    for k, v in res.timings.items():
        if k != "total_s":
            print(f"  {k[:-2]:<14} {v:8.1f} s  {100 * v / max(res.timings['total_s'], 1e-9):5.1f} %")
    s = res.stats
    print(f"fragments {s.fragments} in {s.segments} stretches of trusted odometry, frames used {s.frames_used}; "
          f"breaks found {s.breaks_found} (kept {s.breaks_kept}, bridged {s.bridges_verified}/{s.bridges}); "
          f"odometry scale {s.odometry_scale:.4f} (+-{s.odometry_scale_sigma:.4f}); loop candidates "
          f"{s.loop_candidates}, verified by registration {s.loops_verified}, kept {s.loops_kept} "
          f"({s.solves} pose-graph solves, drift level x{s.drift_level_yaw:.2f} yaw, x{s.drift_level_shift:.2f} shift), "
          f"cloud {s.cloud_points} points")
    if s.kept_reported:
        print("the reported poses already satisfy the kept loops within their noise: trajectory left as reported")
    print(f"peak RSS: main {rss_main:.0f} MB (before mapping {rss0:.0f} MB; sampled {mem.main:.0f} MB), "
          f"largest worker {mem.child:.0f} MB, main + workers {mem.total:.0f} MB (sampled every 0.2 s)")
    print(f"trajectory error (RMSE after rigid alignment): raw {before:.3f} m -> corrected {after:.3f} m "
          f"(ratio {after / before:.2f})")
    if args.minutes < 30:
        k = 30.0 / args.minutes
        print(f"EXTRAPOLATED to 30 min (x{k:.1f}, linear): about {map_s * k / 60:.1f} min "
              f"= {map_s / walk_s:.2f} x the walk; measured only {args.minutes:g} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
