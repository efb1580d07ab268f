"""Ingest figures: import time and database size (Equad-01, MS site1 F1), and pairing accuracy.

    .venv/bin/python benchmarks/bench_ingest.py                 # real tables + a 3-minute simulated survey
    .venv/bin/python benchmarks/bench_ingest.py --sim DAY_DIR    # pairing on an existing simulator day folder

Pairing accuracy needs truth, so it runs on a simulator day folder (``truth/`` has the true scan
times and the reported ARKit poses): for each fingerprint, the distance between the position we
paired and the reported camera position at the scan's true time; the same for the original's
exact-second join (level averaged per write_time second over every row, camera seconds from the
first ``timestamp_unix``, positions averaged per second, joined on the second).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from dungeon.config import shared_data_dir
from dungeon.fingerprints.store import site_path
from dungeon.recordings.base import get_reader
from dungeon.survey.assemble import SurveyOptions, assemble
from dungeon.survey.ingest import import_table
from dungeon.types import arkit_to_site


def bench_imports(data: Path, dd: Path) -> None:
    """Import time and database size for the real tables."""
    for src, fmt, site in (
        (data / "dungeonassistant/equad01_dataset.csv", "dungeon-csv", "equad"),
        (data / "ms_indoor_2020/site1/F1", "ms-trace", "mall-f1"),
    ):
        t0 = time.perf_counter()
        c0 = time.process_time()
        res = import_table(src, fmt, dd, site)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        size = site_path(dd, site).stat().st_size
        print(f"{site:8s} {fmt:12s} {res.fingerprints:5d} fingerprints {res.access_points:5d} APs "
              f"{len(res.survey_ids):4d} surveys  {wall:6.1f} s wall {cpu:6.1f} s cpu  {size / 1e6:6.2f} MB")


def _interp(times: np.ndarray, pos: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(q, times, pos[:, k]) for k in range(3)], axis=1)


def bench_pairing(day: Path, tz: str = "America/New_York") -> None:
    """True pairing error of ours vs the exact-second join on a simulator day folder."""
    truth = day / "truth"
    clock = json.loads((truth / "clock.json").read_text())
    poses = np.load(truth / "poses.npz")
    scans = np.load(truth / "scans.npz")
    t_true = poses["times_ns"].astype(np.float64) * 1e-9
    rep = poses["reported_c2w"][:, :3, 3]  # what the camera reported (ARKit frame)
    st = scans["times"]
    wifi = next(day.glob("WiFiCapture_*.csv"))
    rec_dir = next(p for p in day.iterdir() if p.is_dir() and p.name != "truth")
    cap = get_reader("wifi-csv").read(wifi, tz=tz)
    rec = get_reader("multiscan").read(rec_dir)
    ipad_off = clock["ipad_clock_minus_true_s"]
    true_offset = -clock["phone_minus_ipad_s"]
    pb, po = clock["phone_boot_epoch_s"], clock["phone_clock_minus_true_s"]

    def heard_true(readings) -> float:
        """True time the readings were heard: median over APs of their true last-seen time."""
        return float(np.median([(r.last_seen - cap.boot_offset_s) + pb - po for r in readings]))

    def pos_at(t: np.ndarray) -> np.ndarray:
        return arkit_to_site(_interp(t_true, rep, np.atleast_1d(t)))

    def line(name: str, e: np.ndarray) -> str:
        return f"{name} median {np.median(e):.2f} m, p95 {np.quantile(e, 0.95):.2f} m, max {e.max():.2f} m"

    scan_t = np.array([sc.time for sc in cap.scans])
    scan_h = np.array([heard_true(sc.readings) for sc in cap.scans])
    for label, opts in (("estimated offset", SurveyOptions(window_s=0)),
                        (f"given offset {true_offset:+.2f} s", SurveyOptions(clock_offset_s=true_offset, window_s=0))):
        s = assemble(cap, rec, opts)
        phone_t = s.table.times - s.clock.offset_s
        heard = scan_h[np.abs(phone_t[:, None] - scan_t[None, :]).argmin(1)]
        k = np.abs(heard[:, None] - st[None, :]).argmin(1)
        e_heard = np.linalg.norm(s.table.positions - pos_at(heard), axis=1)
        e_done = np.linalg.norm(s.table.positions - pos_at(st[k]), axis=1)
        print(f"ours ({label}; used {s.clock.offset_s:+.2f} s, {s.clock.method}): {s.stats.paired} of "
              f"{s.stats.windows} scans paired; vs when heard: {line('', e_heard)}; "
              f"vs scan completion: {line('', e_done)}; declared bound median {s.stats.bound_s_median:.2f} s")
    # the original exact-second join
    sub = rec.clock_info["subsecond_offset_s"]
    orig = rec.times_ns.astype(np.float64) * 1e-9 - sub
    sec = np.floor(orig).astype(np.int64)
    uniq, inv = np.unique(sec, return_inverse=True)
    sums = np.zeros((len(uniq), 3))
    np.add.at(sums, inv, rec.camera_to_world[:, :3, 3])
    mean_pos = arkit_to_site(sums / np.bincount(inv)[:, None])
    by_sec = {int(v): i for i, v in enumerate(uniq)}
    tick_scan = scans["tick_scan"][scans["tick_scan"] >= 0]
    e_heard, e_done, n_join = [], [], 0
    for j, tick in enumerate(cap.ticks):
        i = by_sec.get(int(round(tick.time)))
        if i is None:
            continue
        n_join += 1
        e_heard.append(np.linalg.norm(mean_pos[i] - pos_at(heard_true(tick.readings))[0]))
        if j < len(tick_scan):
            e_done.append(np.linalg.norm(mean_pos[i] - pos_at(st[tick_scan[j]])[0]))
    print(f"original exact-second join: {n_join} of {len(cap.ticks)} ticks joined ({len(st)} distinct scans); "
          f"vs when heard: {line('', np.asarray(e_heard))}; vs scan completion: {line('', np.asarray(e_done))}")


def main() -> None:
    """Print the figures."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--sim", type=Path, help="a simulator day folder (dayNN/) to measure pairing on")
    ap.add_argument("--minutes", type=float, default=3.0)
    ap.add_argument("--skip-imports", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if not a.skip_imports:
            bench_imports(shared_data_dir(), Path(tmp) / "D")
        day = a.sim
        if day is None:
            from dungeon.simulate.scenario import simulate_scenario

            sc = simulate_scenario(Path(tmp) / "sim", days=(0,), minutes=a.minutes)
            day = sc.days[0].folder
        bench_pairing(day)


if __name__ == "__main__":
    main()
