"""3D Scanner App reader: the real corridor walk, the shared LiDAR type, and damaged copies refused."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dungeon.errors import InputError
from dungeon.recordings.base import guess_format
from dungeon.recordings.lidar import LidarRecording, read_lidar

WALK = "lidar_3dscannerapp/renaissance_corridor01"


@pytest.fixture(scope="module")
def real(shared_data) -> LidarRecording:
    return read_lidar(shared_data / WALK)


def test_real_walk_read_as_the_app_wrote_it(real, shared_data):
    folder = shared_data / WALK
    raw = [json.loads((folder / f"frame_{k:05d}.json").read_text()) for k in (0, 200, 435)]
    assert isinstance(real, LidarRecording) and real.app == "3dscannerapp"
    assert len(real) == 436 and real.depth_shape == (192, 256)
    # cameraPoseARFrame is row-major: translation in elements 3, 7, 11; bottom row 12..15
    for k, r in zip((0, 200, 435), raw):
        np.testing.assert_allclose(real.camera_to_world[k], np.reshape(r["cameraPoseARFrame"], (4, 4)), atol=1e-12)
        kd = real.intrinsics_depth_per_frame[k]
        assert kd[0, 0] == pytest.approx(r["intrinsics"][0] / 7.5) and kd[0, 2] == pytest.approx(r["intrinsics"][2] / 7.5)
        assert kd[1, 1] == pytest.approx(r["intrinsics"][4] / 7.5) and kd[1, 2] == pytest.approx(r["intrinsics"][5] / 7.5)
    # device-clock seconds kept exactly in their spacing: 75.7 s, median gap 0.2 s (5 Hz)
    assert real.duration_s == pytest.approx(raw[2]["time"] - raw[0]["time"], abs=1e-6)
    assert np.median(np.diff(real.uptime_ns)) / 1e9 == pytest.approx(0.201, abs=0.002)
    walked = np.linalg.norm(np.diff(real.camera_to_world[:, :3, 3], axis=0), axis=1).sum()
    assert walked == pytest.approx(67.7, abs=0.2)
    # placed in time by the frames' gpsTime (the phone's clock at its location fixes): 2022-03-04
    assert real.clock_info["method"] == "gps_time" and real.anchored
    assert 1646389517 < real.start_utc < 1646389520


def test_depth_and_confidence_frames(real, shared_data):
    k, depth, conf = next(real.iter_frames(stride=100))
    mm = np.asarray(Image.open(shared_data / WALK / "depth_00000.png"))
    assert k == 0 and depth.dtype == np.float32
    np.testing.assert_allclose(depth, mm.astype(np.float32) / 1000, rtol=1e-6)
    assert set(np.unique(conf)) <= {0, 1, 2}
    # confident depth covers 59-76 % of a frame's pixels on this walk (FORMATS.md 2b)
    assert 0.55 < float((conf == 2).mean()) < 0.8
    assert [i for i, _, _ in real.iter_frames(stride=100)] == [0, 100, 200, 300, 400]


def test_detected_by_content_not_by_folder_name(shared_data, tmp_path):
    copy = _partial_copy(shared_data / WALK, tmp_path / "anything", 6)
    assert guess_format(copy) == "3dscannerapp"
    assert guess_format(copy / "frame_00002.json") == "3dscannerapp"
    (copy / "frame_00000.json").write_text(json.dumps({"time": 1.0}))
    (copy / "frame_00001.json").unlink()
    # the names still say 3D Scanner App, so its reader says what is wrong
    with pytest.raises(InputError, match="frame_00001.json is missing"):
        read_lidar(copy)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match="not a LiDAR recording"):
        read_lidar(other)


def test_start_given_and_unanchored(shared_data, tmp_path):
    copy = _partial_copy(shared_data / WALK, tmp_path / "walk", 6)
    for k in range(6):  # strip the location fixes: no wall clock left
        p = copy / f"frame_{k:05d}.json"
        p.write_text(json.dumps({key: v for key, v in json.loads(p.read_text()).items() if key != "gpsTime"}))
    rec = read_lidar(copy)
    assert rec.clock_info["method"] == "unanchored" and not rec.anchored
    assert rec.times_ns[0] == 0 and np.array_equal(np.diff(rec.times_ns), np.diff(rec.uptime_ns))
    placed = rec.with_start(1_700_000_000.25)
    assert placed.anchored and placed.start_utc == pytest.approx(1_700_000_000.25)
    assert np.array_equal(np.diff(placed.times_ns), np.diff(rec.uptime_ns))
    assert read_lidar(copy, start_utc=1_700_000_000.0).clock_info["method"] == "given_start"


def _partial_copy(src: Path, dst: Path, n: int) -> Path:
    """The first ``n`` frames of the real walk, with an info.json that counts them."""
    dst.mkdir(parents=True)
    for k in range(n):
        for name in (f"frame_{k:05d}.json", f"depth_{k:05d}.png", f"conf_{k:05d}.png"):
            shutil.copy(src / name, dst / name)
    info = json.loads((src / "info.json").read_text()) | {"numImages": n}
    (dst / "info.json").write_text(json.dumps(info))
    return dst


def _edit_frame(folder: Path, k: int, **changes) -> None:
    p = folder / f"frame_{k:05d}.json"
    p.write_text(json.dumps(json.loads(p.read_text()) | changes))


def _not_rotation(folder: Path) -> None:
    p = folder / "frame_00003.json"
    rec = json.loads(p.read_text())
    rec["cameraPoseARFrame"] = [v * 1.2 if i in (0, 5, 10) else v for i, v in enumerate(rec["cameraPoseARFrame"])]
    p.write_text(json.dumps(rec))


DAMAGE = {
    "missing frame": (lambda f: (f / "frame_00003.json").unlink(), "frame_00003.json is missing", "walk"),
    "missing depth": (lambda f: (f / "depth_00004.png").unlink(), "depth_00004.png is missing", "walk"),
    "missing confidence": (lambda f: (f / "conf_00001.png").unlink(), "conf_00001.png is missing", "walk"),
    "wrong depth size": (lambda f: Image.fromarray(np.zeros((96, 128), np.uint16)).save(f / "depth_00002.png"),
                         "expected 256x192", "depth_00002.png"),
    "8-bit depth": (lambda f: Image.fromarray(np.zeros((192, 256), np.uint8)).save(f / "depth_00002.png"),
                    "expected 16-bit greyscale", "depth_00002.png"),
    "not a rotation": (_not_rotation, "not rigid", "frame_00003.json"),
    "counts differ": (lambda f: (f / "info.json").write_text(json.dumps({"numImages": 7})), "numImages is 7",
                      "info.json"),
    "time backwards": (lambda f: _edit_frame(f, 4, time=1.0), "time goes backwards", "frame_00004.json"),
    "short pose": (lambda f: _edit_frame(f, 2, cameraPoseARFrame=[1.0] * 12), "list of 16 numbers", "frame_00002.json"),
    "frame_index": (lambda f: _edit_frame(f, 5, frame_index=9), "expected 5", "frame_00005.json"),
    "truncated json": (lambda f: (f / "frame_00001.json").write_text('{"time": 1'), "not valid JSON",
                       "frame_00001.json"),
}


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_damaged_copies_refused_naming_the_file(shared_data, tmp_path, case):
    damage, message, named = DAMAGE[case]
    copy = _partial_copy(shared_data / WALK, tmp_path / "walk", 6)
    damage(copy)
    with pytest.raises(InputError, match=message) as err:
        read_lidar(copy, fmt="3dscannerapp")
    assert named in str(err.value)


def test_undecodable_depth_refused_when_frames_are_read(shared_data, tmp_path):
    copy = _partial_copy(shared_data / WALK, tmp_path / "walk", 6)
    data = (copy / "depth_00003.png").read_bytes()
    (copy / "depth_00003.png").write_bytes(data[: len(data) // 2])  # header intact, pixels cut off
    rec = read_lidar(copy)
    with pytest.raises(InputError, match="cannot be decoded") as err:
        rec.count_frames()
    assert "depth_00003.png" in str(err.value)


def test_map_refuses_a_damaged_export_before_writing(shared_data, tmp_path, capsys):
    from dungeon.cli import main

    copy = _partial_copy(shared_data / WALK, tmp_path / "walk", 6)
    (copy / "depth_00002.png").unlink()
    code = main(["map", str(copy), "--out", str(tmp_path / "m")])
    err = capsys.readouterr().err
    assert code != 0 and "depth_00002.png" in err and "Traceback" not in err
    assert not (tmp_path / "m").exists()
