"""`dungeon simulate --lidar-app`: each App Store app's export as the real app writes it.

3D Scanner App against the real 1.9.7 export in ../shared/data/lidar_3dscannerapp (frame json keys
and layout, PNG kinds and sizes, info.json); Stray Scanner against the app's documented header;
both carry the walk's own reported poses and no wall clock; the default (MultiScan) is untouched.
"""

from __future__ import annotations

import json

import numpy as np
from PIL import Image

from dungeon.simulate.lidar_apps import STRAY_HEADER
from tests.helpers.lidar_apps import recording, simulated

REAL = "lidar_3dscannerapp/renaissance_corridor01"
#: keys the real export has only on frames with a location fix (our indoor walk has none)
GPS_KEYS = {"latitude", "longitude", "altitude", "hasGPS", "horizontalAccuracy", "verticalAccuracy", "gpsTime"}


def test_3dscannerapp_export_is_laid_out_like_the_real_one(shared_data):
    real, sim = shared_data / REAL, recording("3dscannerapp")
    real_keys = set(json.loads((real / "frame_00001.json").read_text()))
    sim_frames = sorted(sim.glob("frame_*.json"))
    assert len(sim_frames) > 30 and sim_frames[0].name == "frame_00000.json"
    for f in (sim_frames[0], sim_frames[-1]):
        assert set(json.loads(f.read_text())) == real_keys - GPS_KEYS
    for kind, mode in (("depth", "I;16"), ("conf", "L")):
        with Image.open(real / f"{kind}_00000.png") as r, Image.open(sim / f"{kind}_00000.png") as s:
            assert (s.mode, s.size) == (r.mode, r.size) == (mode, (256, 192))
    assert len(list(sim.glob("depth_*.png"))) == len(list(sim.glob("conf_*.png"))) == len(sim_frames)
    info_real, info_sim = (json.loads((p / "info.json").read_text()) for p in (real, sim))
    assert {"numImages", "title", "lastCameraPose", "transformToWorldMap", "appVersionString"} <= set(info_sim)
    assert set(info_sim["lastCameraPose"]) == set(info_real["lastCameraPose"])
    assert info_sim["numImages"] == len(sim_frames)


def test_3dscannerapp_frames_hold_the_reported_pose_row_major_and_uptime():
    truth = np.load(simulated("3dscannerapp") / "truth" / "poses.npz")
    f = json.loads((recording("3dscannerapp") / "frame_00007.json").read_text())
    np.testing.assert_array_equal(np.reshape(f["cameraPoseARFrame"], (4, 4)), truth["reported_c2w"][7])
    assert f["time"] == truth["uptime_ns"][7] / 1e9 and f["frame_index"] == 7
    k = np.reshape(f["intrinsics"], (3, 3))
    assert k[0, 0] > 1000 and k[2].tolist() == [0, 0, 1] and 900 < k[0, 2] < 1000  # 1920x1440 colour image
    assert not GPS_KEYS & set(f)  # no date anywhere in the export
    depth = np.asarray(Image.open(recording("3dscannerapp") / "depth_00007.png"))
    assert depth.dtype == np.uint16 and 200 < np.median(depth) < 10000  # millimetres


def test_strayscanner_dataset_follows_the_documented_format():
    rec = recording("strayscanner")
    assert len(rec.name) == 10 and int(rec.name, 16) >= 0  # named by 5 random bytes in hex
    lines = (rec / "odometry.csv").read_text().splitlines()
    assert lines[0] == STRAY_HEADER == ("timestamp, frame, x, y, z, qx, qy, qz, qw, fx, fy, cx, cy, "
                                        "distortion_center_x, distortion_center_y")
    first = [c.strip() for c in lines[1].split(",")]
    assert len(first) == 15 and first[1] == "000000" and first[13:] == ["", ""]
    assert (rec / "imu.csv").read_text().splitlines()[0] == "timestamp, a_x, a_y, a_z, alpha_x, alpha_y, alpha_z"
    imu = np.loadtxt(rec / "imu.csv", delimiter=",", skiprows=1)
    assert 8.0 < np.median(np.linalg.norm(imu[:, 1:4], axis=1)) < 11.0  # m/s^2 with gravity
    t = np.array([float(r.split(",")[0]) for r in lines[1:]])
    assert imu[0, 0] >= t[0] - 1e-6 and imu[-1, 0] <= t[-1]  # the same uptime clock as the frames
    k = np.loadtxt(rec / "camera_matrix.csv", delimiter=",")
    assert k.shape == (3, 3) and k[2].tolist() == [0, 0, 1]
    names = sorted(p.name for p in (rec / "depth").iterdir())
    assert names == sorted(p.name for p in (rec / "confidence").iterdir()) == [f"{i:06d}.png" for i in range(len(t))]
    assert not (rec / "rgb.mp4").exists()


def test_date_less_exports_come_with_the_surveyors_note_and_the_same_walk():
    ms = simulated("multiscan")
    assert not (ms / "lidar_start.txt").exists()
    for app in ("3dscannerapp", "strayscanner"):
        day = simulated(app)
        assert (day / "lidar_start.txt").read_text().strip().endswith("-05:00")  # ISO with its offset
        # the walk, clocks and WiFi do not depend on the app
        assert sorted(p.name for p in day.glob("WiFiCapture_*.csv")) == sorted(p.name for p in ms.glob("WiFiCapture_*.csv"))
        assert next(day.glob("WiFiCapture_*.csv")).read_bytes() == next(ms.glob("WiFiCapture_*.csv")).read_bytes()
        np.testing.assert_array_equal(np.load(day / "truth" / "poses.npz")["reported_c2w"],
                                      np.load(ms / "truth" / "poses.npz")["reported_c2w"])
        assert json.loads((day / "truth" / "clock.json").read_text())["lidar_app"] == app
    assert "lidar_app" not in json.loads((ms / "truth" / "clock.json").read_text())
