"""GetSensorData logs: simulator-written walks read back, hand-written edge cases, refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dungeon.errors import InputError
from dungeon.recordings.base import guess_format, read
from dungeon.recordings.getsensordata import creation_time, to_local_metres


@pytest.fixture(scope="module")
def phone_walk(tmp_path_factory):
    """A 1.5-minute phone-only walk in both formats on a small simulated building."""
    from dungeon.simulate.building import make_building
    from dungeon.simulate.radio import make_radio_map
    from dungeon.simulate.scenario import simulate_phone_walk
    from dungeon.simulate.walker import WalkParams

    out = tmp_path_factory.mktemp("phone")
    b = make_building(width=40.0, depth=30.0, seed=3)
    rm = make_radio_map(b, seed=3)
    return {fmt: simulate_phone_walk(out / fmt, 9, b, rm, 3, 1.5, WalkParams(fps=3.0), 1.7e9, fmt=fmt)
            for fmt in ("getsensordata", "ms-trace")}


def test_simulated_log_reads_as_a_walk(phone_walk):
    day = phone_walk["getsensordata"]
    assert guess_format(day.log) == "getsensordata"
    walks = read(day.log)
    (w,) = walks.traces
    truth = np.load(day.truth / "scans.npz")
    clock = json.loads((day.truth / "clock.json").read_text())
    # one scan per simulated scan, on the phone's clock (true + offset) at its readings' median hearing
    # (the simulated sweep hears 2.4 GHz radios 1.5-1.8 s and 5 GHz ones 0-1.4 s before the scan ends)
    assert len(w.scans) == len(truth["times"])
    lag = truth["times"] + clock["phone_clock_minus_true_s"] - np.array([s.time for s in w.scans])
    assert np.all((lag >= 0.0) & (lag <= 1.81))
    heard = [int(np.isfinite(r).sum()) for r in truth["rssi"]]
    assert [len(s.readings) for s in w.scans] == heard
    # POSI marks: the shape of the true walk (distances between marks) in local metres, first mark at 0
    t_ms, xy = w.waypoints
    assert np.allclose(xy[0], 0.0)
    d_true = np.linalg.norm(np.diff(truth["marks_building"], axis=0), axis=1)
    assert np.abs(np.linalg.norm(np.diff(xy, axis=0), axis=1) - d_true).max() < 0.01
    assert np.allclose(t_ms / 1000.0, truth["marks_times"] + clock["phone_clock_minus_true_s"], atol=2e-3)
    assert w.floors == [0]
    # the IMU the tracker takes: four sensors at ~50 Hz, gravity in the accelerometer
    from dungeon.tracking.motion import SENSORS, SensorBatch

    motion = SensorBatch.from_ms_imu(w.imu_of(tuple(SENSORS.values())), path=str(w.path))
    assert all(len(getattr(motion, n)) > 50 * 60 for n in SENSORS)
    assert 9.0 < float(np.median(np.linalg.norm(motion.accelerometer[:, 1:], axis=1))) < 10.6
    assert np.all(np.diff(motion.gyroscope[:, 0]) > 0)
    table = walks.to_fingerprints()
    assert len(table) > 0.8 * len(w.scans) and set(table.floors.tolist()) == {0}


def test_same_walk_in_both_formats(phone_walk):
    """The GetSensorData log and the MS trace of one simulated walk give the same scans and waypoints' shape."""
    g = read(phone_walk["getsensordata"].log, "getsensordata").to_fingerprints()
    m = read(phone_walk["ms-trace"].log, "ms-trace").to_fingerprints()
    assert len(g) == len(m)
    assert np.all((m.times - g.times >= 0.0) & (m.times - g.times <= 1.81))  # scan's end vs its median hearing
    # local tangent plane vs building metres: the same marks, the same distances between any two
    gw, mw = read(phone_walk["getsensordata"].log).traces[0], read(phone_walk["ms-trace"].log).traces[0]
    dg = np.linalg.norm(gw.waypoints[1][:, None] - gw.waypoints[1][None], axis=2)
    dm = np.linalg.norm(mw.waypoints[1][:, None] - mw.waypoints[1][None], axis=2)
    assert dg.shape == dm.shape and np.abs(dg - dm).max() < 0.02


def test_tangent_plane_and_dates():
    # at 40 deg a degree of latitude is 111 035 m and of longitude 85 395 m (WGS-84 tables)
    xy = to_local_metres(np.array([40.001, 40.0]), np.array([-3.0, -2.999]), (40.0, -3.0))
    assert abs(xy[0, 1] - 111.035) < 0.02 and abs(xy[0, 0]) < 0.01
    assert abs(xy[1, 0] - 85.395) < 0.02 and abs(xy[1, 1]) < 0.01
    assert creation_time("Wed Jun 14 10:00:58 GMT+02:00 2023") == 1686729658.0  # 08:00:58 UTC


HEADER = "% LogFile created by the 'GetSensorData' App for Android.\n% Date of creation: Wed Jun 14 10:00:58 GMT+02:00 2023\n"


def _log(tmp_path: Path, body: str, header: str = HEADER) -> Path:
    p = tmp_path / "logfile_2023_06_14.txt"
    p.write_text(header + body)
    return p


def test_hand_written_log(tmp_path):
    body = "".join(f"ACCE;{t / 50:.3f};{1000 + t / 50:.3f};0.1;0.2;9.8;3\n" for t in range(100))
    body += ("WIFI;0.500;1000.10;eduroam;AA:BB:CC:DD:EE:01;2412;-61\n"
             "WIFI;0.500;1000.45;some;thing;aa:bb:cc:dd:ee:02;5180;-70\n"  # an SSID holding ';'
             "WIFI;0.500;996.00;old;aa:bb:cc:dd:ee:03;2437;-80\n"  # cached: 4.45 s older than the scan's newest
             "POSI;0.100;1;40.0;-3.0;1;CAR\nPOSI;1.800;2;40.0001;-3.0;2;CAR\n"
             "BLE4;0.3;iBeacon;aa:bb;-70;0;1;2;uuid\n")
    (w,) = read(_log(tmp_path, body)).traces
    (scan,) = w.scans
    assert scan.time == pytest.approx(1686729658.5 - 0.35)  # the median hearing (0.35 s before the newest)
    rs = {r.bssid: r for r in scan.readings}
    assert rs["aa:bb:cc:dd:ee:02"].ssid == "some;thing" and rs["aa:bb:cc:dd:ee:02"].freq == 5180
    assert rs["aa:bb:cc:dd:ee:02"].last_seen - rs["aa:bb:cc:dd:ee:03"].last_seen == pytest.approx(4.45)
    assert w.floors == [1, 2]
    assert w.floors_at(np.array([1686729658.3e3, 1686729659.7e3])).tolist() == [1, 2]
    table = read(tmp_path / "logfile_2023_06_14.txt").to_fingerprints(fresh_within_s=2.0)
    assert sorted(table.bssids) == ["aa:bb:cc:dd:ee:01", "aa:bb:cc:dd:ee:02"]  # the cached reading dropped
    assert table.floors.tolist() == [1]


@pytest.mark.parametrize("body, header, words, line", [
    ("WIFI;0.5;1000.1;x;aa:bb:cc:dd:ee:01;2412;-61\nPOSI;0.2;1;40.0;-3.0;0;0\n", HEADER,
     "no ACCE, GYRO, MAGN or AHRS line", None),
    ("ACCE;0.1;1000.1;0.1;0.2\n", HEADER, "ACCE line has 4 fields", 3),
    ("ACCE;0.1;1000.1;0.1;abc;9.8;3\n", HEADER, "'abc': expected a number", 3),
    ("ACCE;0.1;1000.1;0.1;0.2;9.8;3\nWIFI;0.5;1000.1;x;aa:bb:cc:dd:ee:01;2412;-161\n", HEADER, "outside [-120, 0]", 4),
    ("ACCE;0.1;1000.1;0.1;0.2;9.8;3\nPOSI;0.2;1;40.0;-3.0;ground;0\n", HEADER, "expected an integer floor ID", 4),
    ("ACCE;0.1;1000.1;0.1;0.2;9.8;3\ngarbage here\n", HEADER, "expected a record", 4),
    ("ACCE;0.1;1000.1;0.1;0.2;9.8;3\n", "% GetSensorData log without a date\n", "Date of creation", 1),
])
def test_bad_logs_are_refused_naming_the_line(tmp_path, body, header, words, line):
    p = _log(tmp_path, body, header)
    with pytest.raises(InputError) as exc:
        read(p, "getsensordata")
    assert words in str(exc.value) and exc.value.path == str(p)
    assert exc.value.line == line
