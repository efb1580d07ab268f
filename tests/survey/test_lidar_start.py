"""Recordings without a date (Stray Scanner, 3D Scanner App): placed in time by --lidar-start, refined, or refused.

The simulator writes the surveyor's note (``lidar_start.txt``: the WiFi phone's clock when the
LiDAR recording started, whole seconds) beside a date-less export; the ingest takes it with
``--lidar-start`` and the clock estimate refines it. A start given 12 s wrong must come back to
the same placement; no start at all is refused with what to pass, and nothing is written.
"""

from __future__ import annotations

import functools
import json
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest

from dungeon.cli import main
from dungeon.errors import ConfigError, InputError
from dungeon.fingerprints.store import site_path
from dungeon.recordings.base import get_reader
from dungeon.survey.clock import parse_start
from dungeon.survey.ingest import prepare_survey

TZ = "America/New_York"
#: a small floor a 1.5-minute walk comes back through (revisits pin the clock offset)
SMALL = {"width": 30.0, "depth": 20.0, "corridors_x": 1, "corridors_y": 2}


@functools.lru_cache(maxsize=None)
def _simulated(root: str) -> Path:
    from dungeon.simulate.scenario import simulate_scenario

    simulate_scenario(Path(root), seed=3, days=(0,), minutes=1.5, building=SMALL, walk={"fps": 2.0}, tz=TZ,
                      lidar_app="strayscanner")
    return Path(root) / "day00"


@pytest.fixture(scope="module")
def day(tmp_path_factory) -> Path:
    return _simulated(str(tmp_path_factory.mktemp("stray_walk")))


def _recording(day: Path) -> Path:
    return next(p for p in day.iterdir() if p.is_dir() and p.name != "truth")


def test_parse_start():
    assert parse_start("2023-12-06T22:25:14-05:00") == datetime(2023, 12, 7, 3, 25, 14, tzinfo=timezone.utc).timestamp()
    assert parse_start("2023-12-07T03:25:14Z") == parse_start("2023-12-06 22:25:14-05:00")
    assert parse_start("2023-12-06T22:25:14.5", TZ) == parse_start("2023-12-06T22:25:14-05:00") + 0.5  # local in --tz
    assert parse_start("1701919514.25") == 1701919514.25
    for bad, tz in (("yesterday", TZ), ("2023-12-06T22:25:14", None), ("-5", TZ), ("nan", TZ)):
        with pytest.raises(ConfigError) as err:
            parse_start(bad, tz)
        assert err.value.field == "lidar_start"


def test_the_noted_start_is_the_phone_clock_to_the_second(day: Path):
    clock = json.loads((day / "truth" / "clock.json").read_text())
    noted = parse_start((day / "lidar_start.txt").read_text())
    phone_at_start = clock["recording_start_true_epoch_s"] + clock["phone_clock_minus_true_s"]
    assert 0 <= phone_at_start - noted < 1.0


def test_a_wrong_start_is_refined_back(day: Path):
    wifi, rec = next(day.glob("WiFiCapture_*.csv")), _recording(day)
    noted = parse_start((day / "lidar_start.txt").read_text())
    good = prepare_survey(wifi, rec, tz=TZ, check_depth=False, lidar_start=noted)
    off = prepare_survey(wifi, rec, tz=TZ, check_depth=False, lidar_start=noted + 12.0)
    assert good.lidar_app == "strayscanner" and good.lidar_clock["method"] == "given_start"
    assert good.survey.clock.method == off.survey.clock.method == "estimated"
    # the camera clock moved 12 s later, so the phone-to-camera offset must grow by 12 s
    assert off.survey.clock.offset_s - good.survey.clock.offset_s == pytest.approx(12.0, abs=0.6)
    # and the true offset (camera start as noted minus the phone's clock, less the reader's boot-time bias)
    clock = json.loads((day / "truth" / "clock.json").read_text())
    cap = get_reader("wifi-csv").read(wifi, tz=TZ)
    boot_bias = cap.boot_offset_s - clock["phone_boot_epoch_s"]
    true = noted - clock["recording_start_true_epoch_s"] - clock["phone_clock_minus_true_s"] - boot_bias
    # 2.13 s here; the same walk written as MultiScan (placed by its timestamp_unix) gives 2.14 s: the
    # estimate pairs a scan with where its readings were heard, 1.5-2 s before the tick that wrote it
    assert abs(good.survey.clock.offset_s - true) < 3.0, good.survey.clock
    # the same scans at the same places: positions agree
    np.testing.assert_allclose(np.median(np.abs(good.survey.table.positions[:20] - off.survey.table.positions[:20])),
                               0.0, atol=0.5)


def test_no_start_is_refused_with_what_to_pass(day: Path, tmp_path: Path, capsys):
    wifi, rec = next(day.glob("WiFiCapture_*.csv")), _recording(day)
    with pytest.raises(InputError) as err:
        prepare_survey(wifi, rec, tz=TZ, check_depth=False)
    assert err.value.field == "lidar_start" and "--lidar-start" in err.value.message
    data = tmp_path / "data"
    code = main(["ingest", "--site", "lab", "--data-dir", str(data), "--tz", TZ, "--wifi", str(wifi),
                 "--lidar", str(rec)])
    e = " ".join(capsys.readouterr().err.split())
    assert code == 2 and "Stray Scanner" in e and "--lidar-start" in e and "odometry.csv" in e
    assert "Traceback" not in e and not site_path(data, "lab").exists()


def test_ingest_cli_with_lidar_start(day: Path, tmp_path: Path, capsys):
    wifi, rec = next(day.glob("WiFiCapture_*.csv")), _recording(day)
    start = (day / "lidar_start.txt").read_text().strip()
    data = tmp_path / "data"
    code = main(["ingest", "--site", "lab", "--data-dir", str(data), "--tz", TZ, "--wifi", str(wifi),
                 "--lidar", str(rec), "--lidar-start", start, "--no-check-depth", "--json"])
    d = json.loads(capsys.readouterr().out)
    assert code == 0 and d["lidar_app"] == "strayscanner" and d["fingerprints"] > 20
    assert d["lidar_clock"]["method"] == "given_start"
    assert d["lidar_clock"]["first_frame_utc"] == pytest.approx(parse_start(start))
    assert not any("wall clock" in w for w in d["warnings"])
    # the trajectory the site keeps for the survey (map page replay, alignment) is on the same UTC clock
    from dungeon.fingerprints.store import SiteStore
    from dungeon.mapping.siteclouds import survey_trajectory

    with SiteStore.open(data, "lab", readonly=True) as store:
        traj, source = survey_trajectory(store, d["surveys"][0])
        times = store.load_table().times
    assert source == "recording" and traj.times_ns[0] / 1e9 == pytest.approx(parse_start(start), abs=1e-6)
    assert traj.times_ns[0] / 1e9 - 5 < times.min() and times.max() < traj.times_ns[-1] / 1e9 + 5
    # --lidar and --multiscan are one option: both or neither is a usage error
    code = main(["ingest", "--site", "lab2", "--data-dir", str(data), "--tz", TZ, "--wifi", str(wifi),
                 "--lidar", str(rec), "--multiscan", str(rec)])
    assert code == 2 and "--lidar" in capsys.readouterr().err
    # a start that is not a time names the option
    code = main(["ingest", "--site", "lab2", "--data-dir", str(data), "--tz", TZ, "--wifi", str(wifi),
                 "--lidar", str(rec), "--lidar-start", "soon"])
    assert code == 2 and "--lidar-start" in capsys.readouterr().err and not site_path(data, "lab2").exists()
