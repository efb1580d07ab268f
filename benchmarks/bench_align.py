"""Cross-survey alignment on simulated buildings: accuracy vs truth, symmetric case, timings.

Run: ``.venv/bin/python benchmarks/bench_align.py [--minutes 1.5] [--symmetric] [--cloud quick|map]``
Prints rotation / translation errors of the chosen alignment, what decided it, every hypothesis
(with its error vs truth), what FGR alone would have chosen, and where the time went.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    """Simulate, ingest day 0 and day 1, align day 1, compare with the truth."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=1.5)
    ap.add_argument("--symmetric", action="store_true")
    ap.add_argument("--cloud", default="quick", choices=("quick", "map"))
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--keep", type=Path, default=None, help="simulate into / reuse this folder")
    ap.add_argument("--localize", action="store_true", help="also simulate day 2 and localize its scans")
    a = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.helpers import align_sim as sim

    from dungeon.fingerprints.store import SiteStore
    from dungeon.mapping import align as al
    from dungeon.mapping.sitealign import align_survey
    from dungeon.simulate.scenario import simulate_scenario

    root = a.keep or Path(tempfile.mkdtemp(prefix="bench_align_"))
    t0 = time.perf_counter()
    if not (root / "scenario.json").exists():
        b = {"width": 30.0, "depth": 20.0, "corridors_x": 1, "corridors_y": 2}
        if a.symmetric:
            b.update(symmetric=True, removed_segments=0, furniture_per_100m=0.0)
        simulate_scenario(root, seed=a.seed, days=(0, 1, 2) if a.localize else (0, 1), minutes=a.minutes,
                          building=b, walk={"fps": 5.0})
    t_sim = time.perf_counter() - t0
    data = Path(tempfile.mkdtemp(prefix="bench_align_data_"))
    try:
        ids = sim.ingest(data, "b", root, (0, 1))
        with SiteStore.open(data, "b") as st:
            before = st.load_table(survey_id=ids[1])
        truth = sim.true_own_to_site(root, 1)
        marks: list[tuple[str, float]] = []
        t1 = time.perf_counter()
        with SiteStore.open(data, "b") as st:
            try:
                res = align_survey(st, ids[1], builder=a.cloud,
                                      progress=lambda m: marks.append((m, time.perf_counter() - t1)))
            except Exception as exc:  # noqa: BLE001 - a benchmark reports what happened
                print(f"alignment refused: {exc}")
                return
            hyps = st.survey(ids[1])["meta"]["alignment"]["hypotheses"]
        t_align = time.perf_counter() - t1
        rot, trans = al.transform_error(np.asarray(res.transform), truth)
        print(f"building: {'symmetric' if a.symmetric else 'default (asymmetric)'}; cloud: {a.cloud}")
        print(f"chosen: rotation error {rot:.2f} deg, translation error {trans:.2f} m, fitness {res.fitness:.3f}, "
              f"RMSE {res.rmse:.3f} m, decided by {res.decided_by}, WiFi residual {res.wifi_residual_m}")
        print("hypotheses after ICP (error vs truth):")
        for h in hyps:
            m = al.yaw_transform(np.radians(h["yaw_deg"]), h["translation"])
            r, t = al.transform_error(m, truth)
            print(f"  {h['source']:12s} fitness {h['fitness']:.3f} wifi {h['wifi_residual_m']}  -> {r:7.2f} deg {t:6.2f} m")
        best_geom = max(hyps, key=lambda h: h["fitness"])
        m = al.yaw_transform(np.radians(best_geom["yaw_deg"]), best_geom["translation"])
        print("geometry alone would pick: %.2f deg, %.2f m" % al.transform_error(m, truth))
        with SiteStore.open(data, "b") as st:
            from dungeon.mapping import siteclouds as sc

            src, tgt = sc.survey_cloud(st, ids[1]), sc.site_cloud(st)
        fgr = al.fgr_hypothesis(src, tgt, al.AlignParams())
        print("FGR alone (projected to 4-DoF, no ICP): %.2f deg, %.2f m" % al.transform_error(fgr.transform, truth))
        print(f"time: simulate {t_sim:.1f} s, align {t_align:.1f} s; stages: "
              + ", ".join(f"{m} @{t:.1f}s" for m, t in marks))
        if a.localize and (root / "day02").is_dir():
            _localize(sim, root, data, ids, before)
    finally:
        shutil.rmtree(data, ignore_errors=True)
        if a.keep is None:
            shutil.rmtree(root, ignore_errors=True)


def _localize(sim, root: Path, data: Path, ids: list[int], before) -> None:
    """Day-2 scans localized (3-NN) against day 0 only, day 0 + unaligned day 1, day 0 + aligned day 1."""
    from dungeon.fingerprints.store import SiteStore
    from dungeon.localize.knn import KNNLocalizer
    from dungeon.mapping import align as al
    from dungeon.mapping.sitealign import align_survey

    q = np.load(sim.day_paths(root, 2)[2] / "scans.npz")
    bssids = [str(b) for b in q["bssids"]]
    scans = [{b: float(v) for b, v in zip(bssids, row) if np.isfinite(v) and v > -120} for row in q["rssi"]]
    to_b = sim.site_to_building(root)
    with SiteStore.open(data, "b") as st:
        aligned = st.load_table(all_fingerprints=True)
        day0 = st.load_table(survey_id=ids[0])
    unaligned = aligned.subset(np.arange(len(aligned)))
    unaligned.positions[np.searchsorted(unaligned.ids, before.ids)] = before.positions
    for name, db in (("day 0 only", day0), ("day 0 + day 1 unaligned", unaligned), ("day 0 + day 1 aligned", aligned)):
        est = np.array([e.position for e in KNNLocalizer(k=3).fit(db).predict(scans)])
        ok = np.all(np.isfinite(est), axis=1)
        err = np.linalg.norm(al.apply(to_b, est[ok])[:, :2] - q["pos_building"][ok, :2], axis=1)
        print(f"localization day 2, {name:24s}: mean {err.mean():.2f} m, median {np.median(err):.2f} m ({ok.sum()} scans)")


if __name__ == "__main__":
    main()
