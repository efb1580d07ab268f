"""Floors of the self-tuned default on real UJIIndoorLoc data: the blend chosen out of fold, the
building-fit guard, and positions kept in the decided building."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dungeon.evaluation import datasets
from dungeon.localize.features import SignalTransform
from dungeon.localize.floors import BLENDS, FloorModel, out_of_fold
from dungeon.localize.tuned import TunedLocalizer
from dungeon.localize.tuning import encode_rows


@pytest.fixture(scope="module")
def two_buildings(shared_data: Path):
    """Buildings 0 and 1 (every 3rd training row; every validation scan of them)."""
    train, test = datasets.uji_indoorloc(shared_data / "ujiindoorloc")
    train = train.subset(np.flatnonzero(train.buildings <= 1)[::3])
    test = test.subset(np.flatnonzero(test.buildings <= 1))
    return train, test


def test_a_scan_gets_a_floor_only_from_a_building_it_fits(two_buildings) -> None:
    """A scan whose APs only building 0 heard: even when classifier and vote both say building 1,
    the decision stays in building 0; real validation scans fit their own building."""
    train, test = two_buildings
    tf = SignalTransform("powed", -105.0)
    m = FloorModel.fit(encode_rows(train, tf), len(train.bssids), train.buildings, train.floors)
    q = encode_rows(test, tf)
    fits = m.fits(q)
    own = fits[np.arange(len(test)), [int(np.flatnonzero((m.buildings == b) & (m.floors == f))[0])
                                      for b, f in zip(test.buildings, test.floors)]]
    assert own.mean() >= 0.99, own.mean()
    only0 = np.flatnonzero(m.heard_in[:, m.buildings == 0].any(axis=1) & ~m.heard_in[:, m.buildings == 1].any(axis=1))
    cols, vals = only0[:6], np.full(6, 30.0)
    f1 = m.fits_one(cols, vals)
    assert f1[0, m.buildings == 0].all() and not f1[0, m.buildings == 1].any()
    wrong = (m.buildings == 1).astype(float)[None, :]  # everything points at building 1
    b, _ = m.decide(wrong / wrong.sum(), wrong / wrong.sum(), f1)
    assert b[0] == 0
    b, _ = m.decide(wrong / wrong.sum(), wrong / wrong.sum())  # without the guard: building 1
    assert b[0] == 1


def test_out_of_fold_probabilities_come_from_models_that_never_saw_the_query(two_buildings) -> None:
    """Scored queries' groups are absent from their fold's model: a row duplicated into its own
    query set scores like a new scan, well below the in-sample fit's confidence."""
    train, _ = two_buildings
    tf = SignalTransform("powed", -105.0)
    enc = encode_rows(train, tf)
    groups = np.asarray(train.survey_ids)
    queries = np.arange(0, len(train), 7)
    classes, at, P = out_of_fold(enc, len(train.bssids), train.buildings, train.floors, groups, queries)
    _, g = np.unique(groups, return_inverse=True)
    assert len(at) and set((g[queries[at]] % 10).tolist()) <= {0, 1, 2, 3}
    np.testing.assert_allclose(P.sum(axis=1), 1.0, atol=1e-9)
    truth = [int(np.flatnonzero((classes[:, 0] == b) & (classes[:, 1] == f))[0])
             for b, f in zip(train.buildings[queries[at]], train.floors[queries[at]])]
    full = FloorModel.fit(enc, len(train.bssids), train.buildings, train.floors)
    inside = full.probabilities(enc.take(queries[at]))[np.arange(len(at)), truth].mean()
    assert P[np.arange(len(at)), truth].mean() < inside


def test_default_floors_and_buildings_on_the_uji_part(two_buildings) -> None:
    """The tuned default on buildings 0-1 (a third of the training rows): floor >= 95 %, building
    >= 99.5 % of the validation scans, the blend one of the tried shares, every estimate's averaged
    neighbours in its decided building."""
    train, test = two_buildings
    loc = TunedLocalizer().fit(train)
    rep = loc.report()
    assert rep["floor_classifier_share"] in BLENDS and set(rep["internal_floor_hit_rate_by_share"]) == {str(b) for b in BLENDS}
    a = loc.predict_arrays(test)
    ok = a["known"]
    assert np.mean(a["buildings"][ok] == test.buildings[ok]) >= 0.995
    assert np.mean((a["buildings"] == test.buildings) & (a["floors"] == test.floors)) >= 0.95
    # every position inside the decided building's footprint (the training points' box, 10 m margin)
    pos = np.asarray(train.positions)
    for b in (0, 1):
        lo, hi = pos[train.buildings == b, :2].min(axis=0) - 10, pos[train.buildings == b, :2].max(axis=0) + 10
        p = a["positions"][ok & (a["buildings"] == b), :2]
        assert ((p >= lo) & (p <= hi)).all()
