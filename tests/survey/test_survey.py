"""Survey assembly on synthetic recordings with known truth: clock sync, pairing, windows, baseline."""

from __future__ import annotations


import numpy as np
import pytest

from dungeon.errors import AlignmentError, InputError
from dungeon.recordings.base import get_reader
from dungeon.survey.assemble import SurveyOptions, assemble
from dungeon.survey.pairing import interpolate
from dungeon.survey.windows import aggregate
from dungeon.types import Reading, Scan, Trajectory, arkit_to_site
from tests.helpers.ingest_writers import REC_ID, START_UTC, make_walk, write_multiscan, write_wifi

TZ = "America/New_York"
BOOT = START_UTC - 5000.0


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("survey")
    w = make_walk(duration_s=240, fps=10, offset_s=0.7)
    write_multiscan(d / REC_ID, w, depth=False)
    write_wifi(d / "WiFiCapture.csv", w, boot_utc_phone=BOOT)
    cap = get_reader("wifi-csv").read(d / "WiFiCapture.csv", tz=TZ)
    rec = get_reader("multiscan").read(d / REC_ID)
    return w, cap, rec, d


def _true_errors(w, cap, survey):
    """Distance between each fingerprint's position and the true position when its scan was taken."""
    phone = survey.table.times - survey.clock.offset_s - (cap.boot_offset_s - BOOT)  # true phone time
    truth = arkit_to_site(w.position_at(phone + w.offset_s))
    return np.linalg.norm(truth - survey.table.positions, axis=1)


def test_estimated_offset_beats_the_exact_second_join(recordings):
    w, cap, rec, _ = recordings
    s = assemble(cap, rec)
    assert s.clock.method == "estimated"
    # effective offset = true clock offset minus the reader's (late) boot-time bias
    effective = w.offset_s - (cap.boot_offset_s - BOOT)
    assert abs(s.clock.offset_s - effective) <= max(0.3, s.clock.uncertainty_s)
    err = _true_errors(w, cap, s)
    assert s.stats.paired == len(s.table) and s.stats.paired_fraction > 0.95
    assert np.median(err) < 0.3
    # the original join, measured the same way, is off by about a metre (1 m/s walk)
    assert s.baseline.rows_joined > 0 and s.baseline.error_m_median > 2 * np.median(err)


def test_given_offset_and_bound(recordings):
    w, cap, rec, _ = recordings
    s = assemble(cap, rec, SurveyOptions(clock_offset_s=w.offset_s))
    assert s.clock.method == "given" and s.clock.offset_s == w.offset_s
    err = _true_errors(w, cap, s)
    # the stored bound (s) times the walking speed (1 m/s) covers the true error
    assert np.all(err <= s.pair_errors_s * 1.0 + 0.05)


def test_wrong_time_zone_is_refused(recordings):
    _, _, rec, d = recordings
    cap_utc = get_reader("wifi-csv").read(d / "WiFiCapture.csv", tz="UTC")
    with pytest.raises(AlignmentError, match="wrong --tz") as e:
        assemble(cap_utc, rec)
    assert e.value.path.endswith("WiFiCapture.csv")


def test_ssid_filter(recordings, tmp_path):
    """A capture of two networks (APs alternate AirPennNet / eduroam): the filter keeps one network's APs."""
    w, _, rec, _ = recordings
    write_wifi(tmp_path / "WiFiCapture.csv", w, boot_utc_phone=BOOT, ssid=("AirPennNet", "eduroam"))
    cap = get_reader("wifi-csv").read(tmp_path / "WiFiCapture.csv", tz=TZ)
    every = assemble(cap, rec, SurveyOptions(clock_offset_s=0.0)).table
    penn = assemble(cap, rec, SurveyOptions(clock_offset_s=0.0, ssids=["AirPennNet"])).table
    assert set(every.ssids.values()) == {"AirPennNet", "eduroam"}
    assert len(penn) > 0 and set(penn.ssids.values()) == {"AirPennNet"}
    want = {b for j, b in enumerate(w.bssids) if j % 2 == 0}  # AirPennNet's APs
    assert set(penn.bssids) <= want and len(penn.bssids) >= len(want & set(every.bssids)) > 0
    assert not np.isnan(penn.rssi).all(axis=1).any()  # every kept fingerprint heard an AirPennNet AP
    with pytest.raises(InputError, match="SSID"):
        assemble(cap, rec, SurveyOptions(clock_offset_s=0.0, ssids=["Other"]))


def test_interpolation_refuses_long_gaps():
    t = np.array([0.0, 0.1, 0.2, 5.0, 5.1]) + START_UTC
    traj = Trajectory(times_ns=(t * 1e9).astype(np.int64), positions=np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0.0]]))
    ip = interpolate(traj, START_UTC + np.array([0.05, 1.0, 5.05, 9.0, -1.0]), max_gap_s=0.5)
    assert ip.ok.tolist() == [True, False, True, False, False]
    assert ip.positions[0, 0] == pytest.approx(0.5) and ip.positions[2, 0] == pytest.approx(3.5)
    assert ip.outside == 2 and ip.across_gap == 1


def test_windows_average_per_bssid():
    def scan(t, **v):
        return Scan(t, tuple(Reading(b, x, last_seen=t) for b, x in v.items()))

    ws = aggregate([scan(10.1, a=-50, b=-70), scan(10.7, a=-60), scan(11.2, a=-40)], 1.0)
    assert len(ws) == 2
    assert ws[0].rssi == {"a": -55.0, "b": -70.0} and ws[0].n_scans == 2
    assert ws[0].time == pytest.approx(10.4) and ws[0].spread_s == pytest.approx(0.3)
    assert len(aggregate([scan(10.1, a=-50), scan(10.7, a=-60)], 0)) == 2


def test_gap_in_camera_refuses_scans(tmp_path):
    w = make_walk(duration_s=120, fps=10)
    keep = (w.times < w.times[0] + 40) | (w.times > w.times[0] + 70)  # a 30 s tracking loss
    w2 = type(w)(w.times[keep], w.positions[keep], w.aps, w.bssids, w.offset_s, w.subsecond)
    write_multiscan(tmp_path / REC_ID, w2, depth=False)
    write_wifi(tmp_path / "w.csv", w)
    s = assemble(get_reader("wifi-csv").read(tmp_path / "w.csv", tz=TZ), get_reader("multiscan").read(tmp_path / REC_ID),
                 SurveyOptions(clock_offset_s=w.offset_s))
    assert s.stats.refused_gap >= 10
    assert s.stats.paired + s.stats.refused_gap + s.stats.outside_trajectory == s.stats.windows
