"""UJIIndoorLoc and UJI long-term readers, on the real files and on small handmade ones."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from dungeon.errors import InputError, NotFoundError
from dungeon.evaluation import datasets
from dungeon.recordings.base import get_reader, guess_format


@pytest.fixture(scope="module")
def uji(shared_data: Path):
    return datasets.uji_indoorloc(shared_data / "ujiindoorloc")


def test_uji_indoorloc_real_files(uji, shared_data: Path) -> None:
    train, test = uji
    assert train.rssi.shape == (19937, 520) and test.rssi.shape == (1111, 520)
    assert train.bssids[0] == "WAP001" and train.bssids[-1] == "WAP520"
    # compare a few rows with an independent parse by the csv module
    with open(shared_data / "ujiindoorloc" / "validationData.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    head = rows[0]
    for i in (0, 1, 500, 1110):
        raw = rows[i + 1]
        vals = np.array([float(v) for v in raw[:520]])
        expect = np.where(vals == 100, np.nan, vals)
        np.testing.assert_array_equal(test.rssi[i], expect.astype(np.float32))
        assert test.positions[i, 0] == pytest.approx(float(raw[head.index("LONGITUDE")]))
        assert test.positions[i, 1] == pytest.approx(float(raw[head.index("LATITUDE")]))
        assert test.floors[i] == int(raw[head.index("FLOOR")])
        assert test.positions[i, 2] == pytest.approx(4.0 * int(raw[head.index("FLOOR")]))
        assert test.buildings[i] == int(raw[head.index("BUILDINGID")])
        assert test.times[i] == float(raw[head.index("TIMESTAMP")])
    assert set(np.unique(train.buildings)) == {0, 1, 2}
    assert (np.isnan(train.rssi).all(axis=1)).sum() == 76  # README: 76 rows hear no AP


def test_format_guess(shared_data: Path) -> None:
    assert guess_format(shared_data / "ujiindoorloc" / "validationData.csv") == "uji"
    assert guess_format(shared_data / "uji_longterm" / "db" / "01") == "uji-longterm"


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_any_file_in_the_layout(tmp_path: Path) -> None:
    f = _write(tmp_path / "mine.csv", "ap_a,ap_b,LONGITUDE,LATITUDE,FLOOR,BUILDINGID\n"
               "-50,100,1.5,2.5,0,0\n100,-70,3,4,1,0\n")
    t = get_reader("uji").read(f).to_fingerprints(floor_height=3.0)
    assert t.bssids == ["ap_a", "ap_b"]
    np.testing.assert_array_equal(t.rssi, np.array([[-50, np.nan], [np.nan, -70]], dtype=np.float32))
    np.testing.assert_allclose(t.positions, [[1.5, 2.5, 0.0], [3.0, 4.0, 3.0]])
    assert np.isnan(t.times).all()


@pytest.mark.parametrize(
    "body,line,field,words",
    [
        ("-50,nan,1,2,0,0\n", 2, "B", "out of range"),
        ("-50,-150,1,2,0,0\n", 2, "B", "out of range"),
        ("-50,-60,1,2,0,0\n-50,7,1,2,0,0\n", 3, "B", "out of range"),
        ("-50,abc,1,2,0,0\n", 2, "B", "not a number"),
        ("-50,-60,1,2,x,0\n", 2, "FLOOR", "integer"),
    ],
)
def test_bad_cells_name_line_and_column(tmp_path: Path, body: str, line: int, field: str, words: str) -> None:
    f = _write(tmp_path / "bad.csv", "A,B,LONGITUDE,LATITUDE,FLOOR,BUILDINGID\n" + body)
    with pytest.raises(InputError) as exc:
        get_reader("uji").read(f)
    assert exc.value.line == line and exc.value.field == field and words in exc.value.message
    assert "bad.csv" in exc.value.describe()


def test_missing_columns_and_missing_file(tmp_path: Path) -> None:
    f = _write(tmp_path / "nofloor.csv", "A,LONGITUDE,LATITUDE,BUILDINGID\n-50,1,2,0\n")
    with pytest.raises(InputError, match="FLOOR"):
        get_reader("uji").read(f)
    with pytest.raises(InputError, match="no fingerprint rows"):
        get_reader("uji").read(_write(tmp_path / "empty.csv", "A,LONGITUDE,LATITUDE,FLOOR,BUILDINGID\n"))
    with pytest.raises(NotFoundError):
        get_reader("uji").read(tmp_path / "absent.csv")


def test_uji_longterm_real(shared_data: Path) -> None:
    lt = datasets.uji_longterm(shared_data / "uji_longterm")
    # every month folder of the copy at hand (01-15 here, 01-25 in the full dataset)
    folders = sorted(int(p.name) for p in (shared_data / "uji_longterm" / "db").iterdir() if p.is_dir())
    assert folders[:6] == [1, 2, 3, 4, 5, 6]
    assert lt.months == folders and lt.n_aps == 620
    trn = lt.train(1, numbers=[1])
    assert trn.rssi.shape == (576, 620)
    assert set(np.unique(trn.floors)) == {3, 5}
    raw = np.loadtxt(shared_data / "uji_longterm" / "db" / "01" / "trn01rss.csv", delimiter=",")
    np.testing.assert_array_equal(np.isnan(trn.rssi), raw == 100)
    crd = np.loadtxt(shared_data / "uji_longterm" / "db" / "01" / "trn01crd.csv", delimiter=",")
    np.testing.assert_allclose(trn.positions[:, :2], crd[:, :2])
    assert trn.ids[0] == 101100101
    # 20160602155217232 local (CEST, UTC+2) = 2016-06-02 13:52:17.232 UTC
    assert trn.times[0] == pytest.approx(1464875537.232, abs=1e-3)
    assert len(lt.test(2)) == 5 * 624 or len(lt.test(2)) == 3120
    # a month folder alone reads too
    one = get_reader("uji-longterm").read(shared_data / "uji_longterm" / "db" / "02")
    assert [s.kind for s in one.sets].count("tst") == 5


def test_uji_longterm_bad(tmp_path: Path) -> None:
    d = tmp_path / "db" / "01"
    d.mkdir(parents=True)
    (d / "trn01rss.csv").write_text("-50,100\n-60,-70\n")
    with pytest.raises(InputError, match="crd"):
        get_reader("uji-longterm").read(tmp_path / "db")
    (d / "trn01crd.csv").write_text("1,2,3\n")
    with pytest.raises(InputError, match="expected 2 rows"):
        get_reader("uji-longterm").read(tmp_path / "db")
    (d / "trn01crd.csv").write_text("1,2,3\n4,5,3\n")
    (d / "trn01tms.csv").write_text("20160602155217232\n2016060215521\n")
    with pytest.raises(InputError) as exc:
        get_reader("uji-longterm").read(tmp_path / "db")
    assert exc.value.line == 2
    (d / "trn01tms.csv").write_text("20160602155217232\n20160602155260000\n")  # seconds = 60 occurs
    lt = get_reader("uji-longterm").read(tmp_path)
    t = lt.to_fingerprints()
    assert t.times[1] - t.times[0] == pytest.approx(42.768)
