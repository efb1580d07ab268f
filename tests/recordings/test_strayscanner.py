"""Stray Scanner reader on what `dungeon simulate --lidar-app strayscanner` writes: poses, clock, frames, bad input.

The simulator writes the app's documented format (odometry.csv with the app's 180-degree-about-x
camera quaternion, camera_matrix.csv, depth/ and confidence/ PNGs); the reader must give back the
ARKit poses the simulated ARKit reported (``truth/poses.npz``), in ARKit camera axes.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dungeon.errors import InputError
from dungeon.recordings.base import guess_format
from dungeon.recordings.lidar import read_lidar
from tests.helpers.lidar_apps import recording, simulated


@pytest.fixture()
def stray(tmp_path: Path) -> Path:
    """A private copy of the simulated Stray Scanner dataset, to break."""
    dst = tmp_path / recording("strayscanner").name
    shutil.copytree(recording("strayscanner"), dst)
    return dst


def test_poses_times_and_intrinsics_are_the_reported_arkit_ones():
    rec = read_lidar(recording("strayscanner"))
    truth = np.load(simulated("strayscanner") / "truth" / "poses.npz")
    assert rec.app == "strayscanner" and len(rec) == len(truth["uptime_ns"]) > 30
    # ARKit camera axes (x right, y up, z back) again: the app's quaternion is turned 180 deg about x
    np.testing.assert_allclose(rec.camera_to_world, truth["reported_c2w"], atol=1e-9)
    np.testing.assert_array_equal(rec.uptime_ns, truth["uptime_ns"])
    # the file's quaternion is the OpenCV-axes camera: its +z (forward) is ARKit's -z
    line = (recording("strayscanner") / "odometry.csv").read_text().splitlines()[1].split(",")
    from scipy.spatial.transform import Rotation

    r_file = Rotation.from_quat([float(v) for v in line[5:9]]).as_matrix()
    np.testing.assert_allclose(r_file[:, 2], -truth["reported_c2w"][0, :3, 2], atol=1e-9)
    # colour intrinsics (1920x1440) scaled to the 256x192 depth maps
    k = rec.depth_intrinsics
    assert rec.depth_shape == (192, 256)
    assert k[0, 0] == pytest.approx(1613.7047 * 256 / 1920) and k[1, 2] == pytest.approx(727.0341 * 192 / 1440)


def test_no_wall_clock_until_given_a_start():
    rec = read_lidar(recording("strayscanner"))
    assert rec.clock_info["method"] == "unanchored" and not rec.anchored
    assert rec.times_ns[0] == 0
    placed = read_lidar(recording("strayscanner"), start_utc=1_700_000_000.25)
    assert placed.anchored and placed.start_utc == pytest.approx(1_700_000_000.25)
    np.testing.assert_array_equal(np.diff(placed.times_ns), np.diff(rec.uptime_ns))


def test_depth_frames_match_the_other_apps_exports_of_the_same_walk():
    stray = read_lidar(recording("strayscanner"))
    scanner = read_lidar(recording("3dscannerapp"))
    assert stray.count_frames() == {"depth": len(stray), "confidence": len(stray)}
    frames = list(stray.iter_frames(stride=7))
    assert [i for i, _, _ in frames] == list(range(0, len(stray), 7))
    for (i, d, c), (j, d2, c2) in zip(frames, scanner.iter_frames(stride=7)):
        assert i == j and d.dtype == np.float32 and c.dtype == np.uint8
        np.testing.assert_array_equal(d, d2)  # the same renderer and seed: the same millimetres
        np.testing.assert_array_equal(c, c2)
        assert set(np.unique(c)) <= {0, 1, 2}
        near = c == 2
        assert near.mean() > 0.3 and 0.2 < float(np.median(d[near])) < 4.5


def test_detected_by_content():
    assert guess_format(recording("strayscanner")) == "strayscanner"
    assert guess_format(recording("strayscanner") / "odometry.csv") == "strayscanner"
    assert guess_format(recording("3dscannerapp")) == "3dscannerapp"
    assert guess_format(recording("multiscan")) == "multiscan"


def test_older_nine_column_odometry_with_camera_matrix(stray):
    odo = stray / "odometry.csv"
    rows = [",".join(line.split(",")[:9]) for line in odo.read_text().splitlines()]
    odo.write_text("\n".join(rows) + "\n")
    rec = read_lidar(stray)
    assert rec.depth_intrinsics[0, 0] == pytest.approx(1613.7047 * 256 / 1920)
    (stray / "camera_matrix.csv").unlink()
    with pytest.raises(InputError, match="camera_matrix.csv"):
        read_lidar(stray)


def _rewrite_row(stray: Path, row: int, col: int, value: str) -> None:
    odo = stray / "odometry.csv"
    lines = odo.read_text().splitlines()
    cells = lines[row].split(", ")
    cells[col] = value
    lines[row] = ", ".join(cells)
    odo.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("breakage, match", [
    ("missing depth", r"depth/000003\.png is missing"),
    ("missing confidence", r"confidence/000004\.png is missing"),
    ("extra depth", r"depth/999999\.png has no row in odometry\.csv"),
    ("small depth", r"expected 256x192"),
    ("8-bit depth", r"expected 16-bit greyscale"),
    ("not a rotation", r"unit quaternion"),
    ("no pose", r"low-res depth"),
    ("truncated row", r"fields: expected 15"),
    ("time backwards", r"time goes backwards"),
    ("bad header", r"header lacks qw"),
])
def test_bad_input_names_the_file_and_what_was_expected(stray, breakage, match):
    if breakage == "missing depth":
        (stray / "depth" / "000003.png").unlink()
    elif breakage == "missing confidence":
        (stray / "confidence" / "000004.png").unlink()
    elif breakage == "extra depth":
        shutil.copy(stray / "depth" / "000000.png", stray / "depth" / "999999.png")
    elif breakage == "small depth":
        Image.fromarray(np.zeros((96, 128), np.uint16)).save(stray / "depth" / "000002.png")
    elif breakage == "8-bit depth":
        Image.fromarray(np.zeros((192, 256), np.uint8)).save(stray / "depth" / "000002.png")
    elif breakage == "not a rotation":
        _rewrite_row(stray, 5, 8, "0.3")
    elif breakage == "no pose":
        _rewrite_row(stray, 5, 2, "nan")
    elif breakage == "truncated row":
        odo = stray / "odometry.csv"
        odo.write_text(odo.read_text().rstrip("\n").rsplit(",", 3)[0] + "\n")
    elif breakage == "time backwards":
        _rewrite_row(stray, 6, 0, "1.0")
    elif breakage == "bad header":
        odo = stray / "odometry.csv"
        odo.write_text(odo.read_text().replace(", qw,", ", qq,", 1))
    with pytest.raises(InputError, match=match) as err:
        read_lidar(stray, fmt="strayscanner")
    assert err.value.path is not None and stray.name in str(err.value.path)
    if breakage in ("not a rotation", "no pose", "truncated row", "time backwards"):
        assert err.value.line is not None
