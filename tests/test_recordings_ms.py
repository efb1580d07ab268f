"""Microsoft Indoor Location 2020 traces: parsing, interpolation, the published 1-NN figure."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from dungeon.errors import InputError
from dungeon.recordings.base import get_reader, guess_format


def _first_trace(shared_data):
    return sorted((shared_data / "ms_indoor_2020/site1/F1/path_data_files").glob("*.txt.gz"))[0]


def test_one_trace(shared_data, tmp_path):
    path = _first_trace(shared_data)
    assert guess_format(path) == "ms-trace"
    ts = get_reader("ms-trace").read(path)
    (tr,) = ts.traces
    lines = gzip.open(path, "rt").read().splitlines()
    wifi = [line.split("\t") for line in lines if "\tTYPE_WIFI\t" in line]
    wps = [line.split("\t") for line in lines if "\tTYPE_WAYPOINT\t" in line]
    assert sum(len(s.readings) for s in tr.scans) == len(wifi)
    assert len(tr.scans) == len({w[0] for w in wifi})
    assert len(tr.waypoint_times_ms) == len(wps)
    assert tr.start_ms == int(lines[0].split("startTime:")[1])
    # a reading: ssid, bssid, rssi, freq, last seen (ms)
    r = tr.scans[0].readings[0]
    assert (r.ssid, r.bssid, r.rssi, r.freq) == (wifi[0][2], wifi[0][3], float(wifi[0][4]), int(wifi[0][5]))
    assert r.last_seen == int(wifi[0][6]) / 1000
    # interpolation between two waypoints at their midpoint time
    t0, t1 = tr.waypoint_times_ms[:2]
    mid = tr.positions_at(np.array([(t0 + t1) / 2]))[0]
    np.testing.assert_allclose(mid, tr.waypoints_xy[:2].mean(0))
    assert np.isnan(tr.positions_at(np.array([t0 - 1]))[0, 0])
    assert "TYPE_ACCELEROMETER" in tr.imu and tr.imu["TYPE_ACCELEROMETER"][1].shape[1] >= 3
    # the same file uncompressed reads the same
    plain = tmp_path / path.name[:-3]
    plain.write_text("\n".join(lines) + "\n")
    (tr2,) = get_reader("ms-trace").read(plain).traces
    assert [s.as_dict() for s in tr2.scans] == [s.as_dict() for s in tr.scans]


@pytest.mark.slow
def test_floor_folder_reproduces_reference_1nn(shared_data):
    """Split by walk (every 5th path by start time), fresh within 2 s, -100 fill: F1 1-NN 6.83 m."""
    sets = get_reader("ms-trace").read(shared_data / "ms_indoor_2020/site1/F1")
    assert len(sets.traces) == 106
    starts = [t.start_ms for t in sets.traces]
    assert starts == sorted(starts)
    t = sets.to_fingerprints(fresh_within_s=2.0)
    assert t.meta["trace_names"][0] == sets.traces[0].name
    test = t.survey_ids % 5 == 4
    x = np.nan_to_num(t.rssi, nan=-100.0).astype(np.float64)
    a, b = x[~test], x[test]
    d = (b**2).sum(1)[:, None] + (a**2).sum(1)[None] - 2 * b @ a.T
    err = np.linalg.norm(t.positions[test, :2] - t.positions[~test][d.argmin(1), :2], axis=1)
    assert err.mean() == pytest.approx(6.83, abs=0.02)
    assert np.median(err) == pytest.approx(5.49, abs=0.02)
    assert np.all(t.positions[:, 2] == 0)


def test_bad_traces(tmp_path):
    good = "#\tstartTime:1000\n1000\tTYPE_WAYPOINT\t1.0\t2.0\n1100\tTYPE_WIFI\tnet\taa:bb:cc:dd:ee:ff\t-50\t2412\t1090\n"
    p = tmp_path / "a.txt"
    p.write_text(good.replace("aa:bb:cc:dd:ee:ff", "aa:bb"))
    with pytest.raises(InputError) as e:
        get_reader("ms-trace").read(p)
    assert e.value.line == 3 and e.value.field == "bssid"
    p.write_text(good.replace("-50", "-50dB"))
    with pytest.raises(InputError) as e:
        get_reader("ms-trace").read(p)
    assert e.value.field == "rssi"
    p.write_text(good.replace("\t1.0\t", "\tnan\t"))
    with pytest.raises(InputError) as e:
        get_reader("ms-trace").read(p)
    assert e.value.field == "waypoint"
    g = tmp_path / "b.txt.gz"
    data = gzip.compress(good.encode() * 200)
    g.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated"):
        get_reader("ms-trace").read(g)
    e2 = tmp_path / "c.txt"
    e2.write_text("")
    with pytest.raises(InputError, match="empty"):
        get_reader("ms-trace").read(e2)
