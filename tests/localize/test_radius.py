"""The self-tuned default's 68 % radius on real held-out data (fixed protocol, tolerance).

UJI long-term month 06 (its training set -> its test set, other days) and MS Indoor F2 (every 5th
walk tests): the share of errors inside the reported radius lies in 0.60-0.85 (the product's
target band is 0.55-0.85; before the per-answer model month 06 measured 0.87). Scans made unlike
the validation's (their weaker half of APs dropped) get larger radii and stay covered."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dungeon.evaluation import datasets
from dungeon.evaluation.protocols import walk_split
from dungeon.localize.tuned import TunedLocalizer
from dungeon.recordings.uji import UjiLongTermReader
from dungeon.types import FingerprintTable


def _coverage(loc: TunedLocalizer, test: FingerprintTable) -> tuple[float, np.ndarray]:
    a = loc.predict_arrays(test)
    e = np.linalg.norm(a["positions"][:, :2] - np.asarray(test.positions)[:, :2], axis=1)
    ok = np.isfinite(e) & np.isfinite(a["uncertainty_m"])
    assert ok.mean() > 0.98
    return float(np.mean(e[ok] <= a["uncertainty_m"][ok])), a["uncertainty_m"]


@pytest.fixture(scope="module")
def month06(shared_data: Path):
    lt = UjiLongTermReader().read(shared_data / "uji_longterm" / "db", months=[6])
    return lt.train(6), lt.test(6)


def test_radius_covers_its_share_on_another_days_scans(month06) -> None:
    train, test = month06
    loc = TunedLocalizer().fit(train)
    cov, _ = _coverage(loc, test)
    assert 0.60 <= cov <= 0.85, cov
    u = loc.report()["uncertainty"]
    assert u["n_calibration"] >= 300 and abs(u["in_sample_coverage"] - 0.68) < 0.03


def test_radius_on_new_walks_of_an_ms_floor_and_for_scans_unlike_the_validation(shared_data: Path) -> None:
    tab = datasets.ms_floor("F2", shared_data / "ms_indoor_2020")
    t = walk_split(tab, 5)
    loc = TunedLocalizer().fit(tab.subset(~t))
    test = tab.subset(t)
    cov, full = _coverage(loc, test)
    assert 0.60 <= cov <= 0.85, cov
    assert min(loc.report()["uncertainty"]["coefficients"][1:]) >= 0.0
    R = test.rssi.copy()
    for i in range(len(R)):  # keep each scan's stronger half of APs: farther from every fingerprint
        h = np.flatnonzero(~np.isnan(R[i]))
        if len(h) >= 4:
            R[i, h[np.argsort(R[i, h])[: len(h) // 2]]] = np.nan
    weak = FingerprintTable(test.bssids, rssi=R, positions=test.positions, floors=test.floors,
                            buildings=test.buildings, times=test.times, ids=test.ids)
    cov_weak, half = _coverage(loc, weak)
    assert np.nanmedian(half) > 1.05 * np.nanmedian(full)  # 6.2 vs 5.8 m when written
    assert 0.55 <= cov_weak <= 0.9, cov_weak
