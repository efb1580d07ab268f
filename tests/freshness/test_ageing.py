"""Ageing study: UJI long-term (real data, the acceptance command), simulated days, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dungeon.cli import main
from dungeon.errors import ConfigError, InputError
from dungeon.freshness.ageing import AgeingConfig, ageing_study, run_ageing
from dungeon.freshness.simulated import scenario_periods, simulated_periods


@pytest.fixture(scope="module")
def uji(shared_data) -> Path:
    return shared_data / "uji_longterm"


def _p75_by_hand(train_dir: Path, test_dir: Path) -> float:
    """The protocol without the product: 9-NN on +100 -> -105, 2-D error, 75th percentile."""
    def load(d: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
        r = np.loadtxt(d / f"{name}rss.csv", delimiter=",")
        c = np.loadtxt(d / f"{name}crd.csv", delimiter=",")
        return np.where(r == 100, -105.0, r), c

    a, ca = load(train_dir, "trn01")
    tests = [load(test_dir, f"tst{i:02d}") for i in range(1, 6)]
    b = np.concatenate([t[0] for t in tests])
    cb = np.concatenate([t[1] for t in tests])
    d = (b * b).sum(axis=1)[:, None] + (a * a).sum(axis=1)[None, :] - 2.0 * b @ a.T  # exact: integer dBm
    nn = np.argsort(d, axis=1, kind="stable")[:, :9]
    est = ca[nn, :2].mean(axis=1)
    return float(np.percentile(np.linalg.norm(est - cb[:, :2], axis=1), 75))


@pytest.mark.slow
def test_acceptance_command_on_real_months(uji, tmp_path, capsys):
    """Months 01, 12, 13 (before and after the AP loss): the acceptance command's columns and figures."""
    root = _link_months(uji, tmp_path / "uji", ["01", "12", "13"])
    code = main(["ageing", str(root), "--json", "--report", str(tmp_path / "rep")])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    months = out["months"]
    assert [m["month"] for m in months] == [1, 12, 13]
    for m in months:
        for key in ("fixed_p75", "fixed_traffic_p75", "refreshed_p75", "same_month_p75", "refreshed_fraction",
                    "floor_hit_rate", "fixed_default_p75", "refreshed_default_p75"):
            assert isinstance(m[key], float), key
        assert 3.0 <= m["same_month_p75"] <= 3.8  # the dataset's reference: about 3.3 m
        assert 2.8 <= m["fixed_default_p75"] <= 3.8 and 2.8 <= m["refreshed_default_p75"] <= 3.8
        assert m["floor_hit_rate"] > 0.99
        assert 0.0 <= m["refreshed_fraction"] <= 0.2
        assert m["recollected"] <= 115 and m["refreshed_fraction"] == round(m["recollected"] / 576, 4)
        assert m["refreshed_p75"] <= 1.05 * m["fixed_p75"], m  # the refresh never makes a month worse
    first = months[0]
    assert first["fixed_p75"] == first["refreshed_p75"] == first["same_month_p75"] == first["fixed_traffic_p75"]
    assert first["refreshed_fraction"] == 0.0 and first["traffic_scans"] == 0
    for m in months[1:]:
        # ~27 APs are gone from month 12 on: the month-01 map decays (reference months 1-10: ~3.4 m) ...
        assert m["fixed_p75"] >= 3.9
        # ... and the unlabelled traffic alone (no positions read) finds them and brings it back
        assert m["vanished_aps"] >= 20 and m["traffic_scans"] >= 576
        assert m["fixed_traffic_p75"] <= 3.45 and m["refreshed_p75"] <= 3.55
    # the fixed map's figure equals an independent implementation of the protocol (month 12)
    assert months[1]["fixed_p75"] == pytest.approx(_p75_by_hand(uji / "db" / "01", uji / "db" / "12"), abs=1e-3)
    png = tmp_path / "rep" / "ageing.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    csv = (tmp_path / "rep" / "ageing.csv").read_text().splitlines()
    assert len(csv) == len(months) + 1 and "fixed_default_p75" in csv[0]


def _link_months(uji: Path, dst: Path, months: list[str], skip: set[str] = frozenset()) -> Path:
    """A dataset copy made of symbolic links (no data copied), leaving out the files in ``skip``."""
    db = dst / "db"
    for m in months:
        (db / m).mkdir(parents=True)
        for f in (uji / "db" / m).iterdir():
            if f.name not in skip:
                (db / m / f.name).symlink_to(f)
    return dst


def test_shorter_copy_needs_no_code(uji, tmp_path):
    root = _link_months(uji, tmp_path, ["01", "02"], skip={f"trn{i:02d}{t}.csv" for i in range(2, 16) for t in ("rss", "crd", "tms", "ids")})
    res = ageing_study(root, AgeingConfig(strategy="worst", default_localizer=False))
    assert [m.month for m in res.months] == [1, 2]
    assert res.months[1].recollected == int(0.2 * 576)  # the budget is spent in full on the worst areas
    assert res.months[1].refreshed_map_size <= 576


def test_month_with_missing_file_is_refused(uji, tmp_path, capsys):
    root = _link_months(uji, tmp_path, ["01", "02"], skip={"tst03crd.csv"})
    with pytest.raises(InputError, match="month 01 lacks tst03crd.csv"):
        ageing_study(root)
    code = main(["ageing", str(root), "--json"])
    err = capsys.readouterr()
    assert code == 2 and err.out == ""
    assert "tst03crd.csv" in err.err and "Traceback" not in err.err and err.err.count("error:") == 1


@pytest.mark.parametrize("budget", [0.0, -0.2, 1.5, float("nan")])
def test_budget_outside_unit_interval(tmp_path, budget, capsys):
    with pytest.raises(ConfigError, match="budget"):
        AgeingConfig(budget=budget).validate()
    code = main(["ageing", str(tmp_path), "--budget", str(budget), "--json"])
    err = capsys.readouterr().err
    assert code == 2 and "budget" in err and "Traceback" not in err


@pytest.fixture(scope="module")
def sim_days():
    return simulated_periods(seed=7, days=(0, 1, 10, 20))


def test_simulated_days_age_and_refresh_helps(sim_days):
    res = run_ageing(sim_days, AgeingConfig(k=3, fill=-100.0, cell_m=4.0))
    by = {m.month: m for m in res}
    assert by[20].fixed_p75 > 2 * by[0].fixed_p75  # the map ages (the paper: 3 m -> 11 m)
    assert by[20].same_month_p75 < by[20].fixed_p75 / 2
    assert by[20].refreshed_p75 < by[20].fixed_p75  # a 20 % refresh buys part of it back
    assert all(m.refreshed_fraction <= 0.2 for m in res)


def test_refresh_is_chosen_without_the_current_test_set(sim_days):
    cfg = AgeingConfig(k=3, fill=-100.0, cell_m=4.0)
    a = run_ageing(sim_days, cfg)
    scrambled = dict(sim_days)
    train, test = scrambled[20]
    t = test.subset(np.arange(len(test)))
    t.positions = t.positions[::-1].copy()  # the last day's test set is garbage now
    scrambled[20] = (train, t)
    b = run_ageing(scrambled, cfg)
    assert a[-1].refreshed_from_month == b[-1].refreshed_from_month
    assert a[-1].recollected == b[-1].recollected
    assert a[-1].fixed_p75 != b[-1].fixed_p75  # (the scramble did change the evaluation)


def test_written_scenario_folder_is_read(tmp_path):
    # the simulator's truth/scans.npz layout, with a tiny synthetic walk
    rng = np.random.default_rng(0)
    for day in (0, 3):
        d = tmp_path / f"day{day:02d}" / "truth"
        d.mkdir(parents=True)
        n = 40
        t = 1.7e9 + day * 86400 + np.arange(n) * 3.0
        pos = np.column_stack([np.arange(n) * 1.0, np.zeros(n), np.full(n, 1.2)])
        rssi = np.where(rng.random((n, 3)) < 0.9, rng.integers(-90, -40, (n, 3)), np.nan)
        np.savez(d / "scans.npz", times=t, pos_building=pos, rssi=rssi, bssids=np.array(["a", "b", "c"]))
    periods = scenario_periods(tmp_path, block_s=30.0)
    train, test = periods[3]
    assert len(train) + len(test) == 40 and len(train) == 20  # 10 scans per 30 s block, alternating
    assert np.all(np.floor((train.times - train.times[0]) / 30.0) % 2 == 0)
    res = ageing_study(tmp_path, AgeingConfig(k=1, fill=-100.0))
    assert [m.month for m in res.months] == [0, 3]


def test_cli_simulated_days(tmp_path, capsys):
    code = main(["ageing", "--simulated", "0,10", "--k", "3", "--fill", "-100", "--cell", "4", "--json",
                 "--report", str(tmp_path / "sim")])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["unit"] == "day" and [m["month"] for m in out["months"]] == [0, 10]
    assert out["months"][1]["fixed_p75"] > out["months"][0]["fixed_p75"]
    assert (tmp_path / "sim" / "ageing.png").exists() and (tmp_path / "sim" / "config.json").exists()
    assert main(["ageing", str(tmp_path), "--simulated", "0,1"]) == 2  # both inputs: refused
    assert main(["ageing", "--simulated", "0,x"]) == 2
    assert "expected comma-separated days" in capsys.readouterr().err


def test_decay_strategy_spends_nothing_on_an_unchanged_site(sim_days):
    train, test = sim_days[0]
    same = {0: (train, test), 1: (train.subset(np.arange(len(train))), test), 2: (train.subset(np.arange(len(train))), test)}
    lazy = run_ageing(same, AgeingConfig(k=3, fill=-100.0, cell_m=4.0))
    assert [m.recollected for m in lazy] == [0, 0, 0]
    assert lazy[2].refreshed_p75 == lazy[2].fixed_p75
    eager = run_ageing(same, AgeingConfig(k=3, fill=-100.0, cell_m=4.0, strategy="worst"))
    assert eager[1].recollected == int(0.2 * len(train))


def test_traffic_finds_a_vanished_ap_without_positions():
    """Unlabelled scans that no longer hear one AP: it is found vanished and dropped from the map."""
    from dungeon.freshness.traffic import ApHealthConfig, apply, learn
    from dungeon.freshness.locate import errors_2d, knn_locate
    from tests.helpers.radio_field import AP_XY, grid
    from tests.helpers.radio_field import make_field as field

    db = field(grid(0, 30, 0, 12, 1.0), seed=1)
    gone = list(AP_XY)[2]
    later = field(grid(0.5, 29.5, 0.5, 11.5, 1.5), seed=2, offsets={gone: -60.0})  # the AP fell silent
    traffic = later.subset(np.arange(0, len(later), 2))
    queries = later.subset(np.arange(1, len(later), 2))
    traffic.positions[:] = np.nan  # what the traffic teaches needs no positions
    health = learn(db, traffic, ApHealthConfig(k=3, fill=-100.0))
    assert health.vanished == [gone] and not health.shifted
    cleaned = apply(db, health)
    assert cleaned.readings.nnz < db.readings.nnz and gone not in {
        cleaned.bssids[j] for j in np.unique(cleaned.readings.indices)}
    before = errors_2d(knn_locate(db, queries, k=3, fill=-100.0), queries)
    after = errors_2d(knn_locate(cleaned, queries, k=3, fill=-100.0), queries)
    assert np.nanmean(after) < np.nanmean(before)
    # traffic that still hears every AP teaches nothing
    assert learn(db, field(grid(0.5, 29.5, 0.5, 11.5, 1.5), seed=3), ApHealthConfig(k=3, fill=-100.0)).vanished == []


def test_traffic_learns_offsets_new_aps_and_densifies_without_positions():
    """A shifted AP's offset is learnt and applied, a new AP is reported, traffic rows join the map."""
    from dungeon.freshness.locate import errors_2d, knn_locate
    from dungeon.freshness.traffic import ApHealthConfig, apply, densify, learn
    from tests.helpers.radio_field import AP_XY, grid
    from tests.helpers.radio_field import make_field as field

    db = field(grid(0, 30, 0, 12, 1.0), seed=1)
    louder = list(AP_XY)[4]
    new_ap = {**AP_XY, "bb:00:00:00:00:99": (15, 6)}
    later = field(grid(0.5, 29.5, 0.5, 11.5, 1.5), aps=new_ap, seed=2, offsets={louder: 8.0})
    traffic = later.subset(np.arange(0, len(later), 2))
    queries = later.subset(np.arange(1, len(later), 2))
    traffic.positions[:] = np.nan  # what the traffic teaches needs no positions
    cfg = ApHealthConfig(k=3, fill=-100.0)
    health = learn(db, traffic, cfg)
    assert health.vanished == []
    # +8 dB; the neighbours found with the shifted reading absorb part of it
    assert list(health.shifted) == [louder] and 4.0 <= health.shifted[louder] <= 10.0
    assert list(health.appeared) == ["bb:00:00:00:00:99"]
    corrected = apply(db, health)
    before = errors_2d(knn_locate(db, queries, k=3, fill=-100.0), queries)
    after = errors_2d(knn_locate(corrected, queries, k=3, fill=-100.0), queries)
    assert np.nanmean(after) < np.nanmean(before)
    dense = densify(corrected, traffic, cfg)
    added = dense.subset(dense.ids < 0)
    assert len(dense) == len(db) + len(traffic) and len(added) == len(traffic)
    assert np.isfinite(added.positions).all() and (added.survey_ids == -1).all()
    assert "bb:00:00:00:00:99" not in {dense.bssids[j] for j in np.unique(dense.readings.indices)}
    # the pseudo-positions come from the map: near the traffic's true (unread) positions
    truth = later.subset(np.arange(0, len(later), 2)).positions[:, :2]
    assert np.median(np.linalg.norm(added.positions[:, :2] - truth, axis=1)) < 2.5
