"""The self-tuned default: grouped validation, what it chooses, accuracy on real walks, honest unknowns."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dungeon.evaluation import datasets
from dungeon.evaluation.protocols import ms_split
from dungeon.localize.floors import FloorModel
from dungeon.localize.knn import KNNLocalizer
from dungeon.localize.tuned import FAR_REASON, TunedLocalizer
from dungeon.localize.tuning import encode_rows, exclusion_groups
from dungeon.localize.features import SignalTransform
from dungeon.types import FingerprintTable


def _table(n=60, seed=0, times=None, surveys=None, floors=None) -> FingerprintTable:
    """A 30 m corridor with 8 APs (log-distance, 2 dB noise), optionally several floors."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0, 30, n)
    ap = np.linspace(0, 30, 8)
    r = -35 - 25 * np.log10(np.abs(x[:, None] - ap[None]) + 1) + rng.normal(0, 2, (n, 8))
    r[r < -90] = np.nan
    f = np.zeros(n, np.int64) if floors is None else np.asarray(floors)
    return FingerprintTable(bssids=[f"aa:00:00:00:00:{j:02x}" for j in range(8)], rssi=r.astype(np.float32),
                            positions=np.column_stack([x, np.zeros(n), 4.0 * f]), floors=f,
                            buildings=np.zeros(n, np.int64),
                            times=np.full(n, np.nan) if times is None else np.asarray(times, float),
                            ids=np.arange(n), survey_ids=None if surveys is None else np.asarray(surveys))


def test_folds_leave_out_the_same_survey_place_and_moment() -> None:
    t = _table(surveys=np.arange(60) % 3)
    scheme, exclude, groups = exclusion_groups(t)
    assert scheme == "survey"
    assert exclude(4).tolist() == (np.arange(60) % 3 == 1).tolist()
    t = _table(times=np.arange(60) * 2.0)
    scheme, exclude, _ = exclusion_groups(t, window_s=5.0)
    assert scheme == "position+time"
    assert np.flatnonzero(exclude(10)).tolist() == [8, 9, 10, 11, 12]  # +-5 s of a 2 s cadence
    t = _table()
    t.positions[11] = t.positions[10]  # two scans at one reference point
    scheme, exclude, _ = exclusion_groups(t)
    assert scheme == "position" and np.flatnonzero(exclude(10)).tolist() == [10, 11]

    t = _table(times=np.full(60, 1.7e9))  # one time stamp for every scan (a bulk import): no time groups
    scheme, exclude, _ = exclusion_groups(t, window_s=5.0)
    assert scheme == "position" and np.flatnonzero(exclude(10)).tolist() == [10]


def test_one_place_for_every_scan_falls_back_to_1nn() -> None:
    """Every scan at one position: no query keeps a neighbour outside its place, so nothing is tuned."""
    t = _table()
    t.positions[:] = [5.0, 0.0, 0.0]
    loc = TunedLocalizer().fit(t)
    assert loc.tuning_ is None and loc.members_[0].k == 1
    assert np.allclose(loc.predict_arrays(t)["positions"][:, 0], 5.0)


@pytest.fixture(scope="module")
def ms_f1(shared_data: Path):
    tab = datasets.ms_floor("F1", shared_data / "ms_indoor_2020")
    test = ms_split(tab)
    return tab.subset(~test), tab.subset(test)


def test_tuned_beats_1nn_on_ms_walks_and_reports_its_choice(ms_f1) -> None:
    """MS F1 by walk (README protocol): 1-NN 6.83 m; the self-tuned default must be >= 15 % better."""
    db, test = ms_f1
    loc = TunedLocalizer().fit(db)
    a = loc.predict_arrays(test)
    e = np.linalg.norm(a["positions"][:, :2] - test.positions[:, :2], axis=1)
    b = KNNLocalizer(k=1, fill=-100.0, calibrate=False).fit(db).predict_arrays(test)
    e1 = np.linalg.norm(b["positions"][:, :2] - test.positions[:, :2], axis=1)
    assert np.nanmean(e1) == pytest.approx(6.83, abs=0.05)
    assert np.nanmean(e) <= 0.85 * np.nanmean(e1), (np.nanmean(e), loc.describe())
    rep = loc.report()
    assert rep["scheme"] == "survey" and len(rep["chosen"]) == 2  # one MS trace = one survey
    assert rep["internal_mean_m"] < rep["internal_1nn_mean_m"]
    assert loc.describe().startswith("self-tuned: ")
    # uncertainty from the grouped validation: the 68 % radius covers 55-85 % of the test errors
    inside = np.mean(e <= a["uncertainty_m"])
    assert 0.55 <= inside <= 0.85, inside
    # the single-query path gives the batch answers
    scans = test.scans()
    for i in range(0, len(scans), 37):
        one = loc.predict_one(scans[i])
        np.testing.assert_allclose(one.position, a["positions"][i], rtol=1e-9)
        assert one.uncertainty_m == pytest.approx(a["uncertainty_m"][i], rel=1e-9)


def _arrays(obj) -> dict:
    out = {}
    for k, v in vars(obj).items():
        if isinstance(v, np.ndarray):
            out[k] = v.copy()
        elif hasattr(v, "__dataclass_fields__") and hasattr(v, "__slots__"):
            out.update({f"{k}.{f}": getattr(v, f).copy() for f in v.__slots__
                        if isinstance(getattr(v, f, None), np.ndarray)})
    return out


def test_predict_does_not_change_fitted_state() -> None:
    t = _table(n=80, times=np.arange(80) * 3.0)
    loc = TunedLocalizer().fit(t)
    before = [_arrays(m) for m in loc.members_]
    params = [dict(vars(m)) for m in loc.members_]
    q = _table(n=20, seed=5)
    loc.predict(q.scans())
    loc.predict_arrays(q)
    for s in q.scans():
        loc.predict_one(s)
    for m, b, p in zip(loc.members_, before, params):
        after = _arrays(m)
        assert set(after) == set(b)
        for k in b:
            np.testing.assert_array_equal(after[k], b[k], err_msg=k)
        assert set(vars(m)) == set(p)  # nothing added (no caches)


def test_a_scan_far_from_everything_is_unknown() -> None:
    t = _table(n=120, times=np.arange(120) * 3.0)
    loc = TunedLocalizer().fit(t)
    assert loc.report()["unknown_distance"] is not None
    near = loc.predict_one(t.scans()[30])
    assert near.known
    # only one AP the site knows, at the edge of what it hears, plus loud unknown APs
    far = {"aa:00:00:00:00:00": -89.0, "ff:00:00:00:00:01": -40.0, "ff:00:00:00:00:02": -45.0}
    est = loc.predict_one(far)
    assert not est.known and est.reason == FAR_REASON
    assert not loc.predict([far])[0].known


def test_floor_classifier_on_uji(shared_data: Path) -> None:
    """Softmax floors, UJIIndoorLoc (every 2nd training row -> validation): >= 93 % building and floor."""
    train, test = datasets.uji_indoorloc(shared_data / "ujiindoorloc")
    train = train.subset(np.arange(0, len(train), 2))
    tf = SignalTransform("powed", -105.0)
    m = FloorModel.fit(encode_rows(train, tf), len(train.bssids), train.buildings, train.floors)
    b, f = m.predict(encode_rows(test, tf))
    hit = np.mean((b == test.buildings) & (f == test.floors))
    assert hit >= 0.93, hit


def test_floor_classifier_on_a_sample_when_the_campus_is_too_big(shared_data: Path, monkeypatch) -> None:
    """Over MAX_CELLS (rows x classes) the softmax fits on an even sample of rows: here 1/4 of UJIIndoorLoc's
    training rows; the floors on validation stay >= 90 % (all rows: 93 %+) and the sample is used."""
    from dungeon.localize import floors

    train, test = datasets.uji_indoorloc(shared_data / "ujiindoorloc")
    tf = SignalTransform("powed", -105.0)
    enc = encode_rows(train, tf)
    monkeypatch.setattr(floors, "MAX_CELLS", len(train) * 13 // 4)
    seen: list[int] = []
    take = type(enc).take
    monkeypatch.setattr(type(enc), "take", lambda self, idx: seen.append(len(idx)) or take(self, idx))
    m = FloorModel.fit(enc, len(train.bssids), train.buildings, train.floors)
    assert len(m.floors) == 13 and seen and seen[0] <= len(train) // 4 + 1
    b, f = m.predict(encode_rows(test, tf))
    assert np.mean((b == test.buildings) & (f == test.floors)) >= 0.90

def test_floors_single_query_equals_batch_on_two_floors() -> None:
    """Two floors (different APs loud on each): the vote + softmax floor; one scan = the batch answer."""
    a = _table(n=80, seed=1, floors=np.zeros(80, np.int64), times=np.arange(80) * 3.0)
    b = _table(n=80, seed=2, floors=np.ones(80, np.int64), times=1e4 + np.arange(80) * 3.0)
    b.bssids = [f"bb:00:00:00:00:{j:02x}" for j in range(8)]
    from dungeon.fingerprints.merge import stack_tables

    t = stack_tables([a, b])
    t.survey_ids = None
    loc = TunedLocalizer().fit(t)
    assert loc.report()["floor_classifier"] == "vote+softmax"
    q = stack_tables([_table(n=20, seed=7), b.subset(np.arange(0, 80, 4))])
    arr = loc.predict_arrays(q)
    assert (arr["floors"] == q.floors).mean() >= 0.95
    for i, s in enumerate(q.scans()):
        one = loc.predict_one(s)
        assert (one.floor, one.building) == (arr["floors"][i], arr["buildings"][i])
        np.testing.assert_allclose(one.position, arr["positions"][i], rtol=1e-9)


@pytest.mark.parametrize("scheme", ["distance", "distance2", "distance4"])
def test_inverse_distance_powers_single_equals_batch(scheme) -> None:
    """Each weight scheme of the tuned family: one scan through the single-query path gives the batch's
    position exactly, and a higher power pulls the estimate toward the nearest fingerprint."""
    from dungeon.localize.aggregate import weight_list, weights

    d = np.array([[0.2, 0.4, 0.8]])
    w = weights(d, scheme)
    assert weight_list(d[0].tolist(), scheme) == w[0].tolist()
    power = {"distance": 1, "distance2": 2, "distance4": 4}[scheme]
    np.testing.assert_allclose(w[0] / w[0, 0], [1.0, 0.5 ** power, 0.25 ** power])
    t = _table(n=60, seed=3)
    loc = KNNLocalizer(k=5, weights=scheme, transform="powed", metric="sorensen", calibrate=False).fit(t)
    q = _table(n=12, seed=9)
    arr = loc.predict_arrays(q)
    for i, s in enumerate(q.scans()):
        assert loc.predict_one(s).position.tolist() == arr["positions"][i].tolist()


def test_member_shares_are_learnt_from_the_validation_errors() -> None:
    """The first member's share: 1 when the second only adds error (it is dropped), 1/2 when their
    errors cancel, in between when the second helps a little."""
    from dungeon.localize.tuning import member_shares

    rng = np.random.default_rng(4)
    truth = rng.uniform(0, 50, (400, 3))
    noise = rng.normal(0, 2.0, (400, 3))
    assert member_shares([truth + 0.1 * noise, truth + noise], truth) == [1.0, 0.0]  # tune() then drops it
    assert member_shares([truth + noise, truth - noise], truth) == [0.5, 0.5]
    w = member_shares([truth + noise, truth + 0.4 * noise + rng.normal(0, 2.0, (400, 3))], truth)
    assert 0.5 <= w[0] < 1.0 and abs(sum(w) - 1.0) < 1e-12
