"""The demo on the App Store apps' formats: a survey recorded with 3D Scanner App or Stray Scanner goes
through ingest (placed in time by the surveyor's noted start), map, align and Table 1 like MultiScan."""

from __future__ import annotations

from pathlib import Path

import pytest

from dungeon.fingerprints.store import SiteStore

SMALL = {"width": 30.0, "depth": 20.0, "corridors_x": 1, "corridors_y": 2}


@pytest.mark.slow
@pytest.mark.parametrize("app", ["3dscannerapp", "strayscanner"])
def test_demo_on_a_date_less_lidar_app(tmp_path: Path, app: str):
    from dungeon.workflows.demo import REF_ALIGNED, SITE, DemoConfig, run_demo

    cfg = DemoConfig(seed=3, days=(0, 1), minutes=1.5, test_minutes=1.5, fps=3.0, lidar_app=app)
    res = run_demo(tmp_path / "w", cfg, building=SMALL)
    assert all(s.status == "ok" for s in res.stages), res.stages
    assert res.ok
    m = res.mapping
    assert m.ate_corrected_m < 1.0 and m.fingerprint_error_corrected_m < 2.5, m
    a = res.alignment[1]
    assert a.rotation_error_deg < 3.0 and a.translation_error_m < 1.0, a
    # the noted start (whole seconds of the phone's clock) refined by the clock estimate
    assert a.clock_method in ("estimated", "assumed") and abs(a.clock_error_s) < 3.0, a
    assert res.reference[1] == REF_ALIGNED
    for name in ("paper 1-NN", "default"):
        s = res.table1[1][name].stats
        assert s["n"] > 10 and s["median_3d"] < 10.0
    with SiteStore.open(res.data_dir, SITE, readonly=True) as store:
        surveys = store.surveys()
        assert [s["format"] for s in surveys] == [f"{app}+wifi-csv"] * 2
        for s in surveys:
            assert s["meta"]["lidar_app"] == app and s["meta"]["lidar_clock"]["method"] == "given_start"
        assert surveys[0]["meta"]["positions"].startswith("drift-corrected")
