"""A LiDAR survey whose WiFi side is a GetSensorData log (two store apps) instead of the WiFiSignalCapturer CSV."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def day0(tmp_path_factory):
    from dungeon.simulate.scenario import simulate_scenario

    sc = simulate_scenario(tmp_path_factory.mktemp("two-apps"), seed=4, days=(0,), minutes=1.5,
                           building={"width": 40.0, "depth": 30.0}, walk={"fps": 3.0}, phone_log=True)
    return sc.day(0)


def test_log_pairs_like_the_csv(day0):
    from dungeon.survey.ingest import prepare_survey

    (log,) = sorted(day0.folder.glob("logfile_*.txt"))
    rec = next(p for p in day0.folder.iterdir() if p.is_dir() and p.name != "truth")
    a = prepare_survey(day0.wifi_csv, rec, tz="America/New_York", check_depth=False).survey.table
    b = prepare_survey(log, rec, tz="UTC", check_depth=False).survey.table  # the log carries its own GMT offset
    assert len(b) >= 0.8 * len(a) > 10
    # the same scans at the same places: each log fingerprint near the CSV fingerprint closest in time
    j = np.abs(a.times[None, :] - b.times[:, None]).argmin(axis=1)
    close = np.abs(a.times[j] - b.times) < 1.5
    assert close.mean() > 0.7
    assert np.median(np.linalg.norm(a.positions[j][close] - b.positions[close], axis=1)) < 0.6
