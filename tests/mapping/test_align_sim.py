"""`dungeon align` on simulator output: a later day's survey into the day-0 site frame, vs truth."""

from __future__ import annotations

import getpass
import json
import time

import numpy as np
import pytest

from tests.helpers import align_sim as sim
from dungeon.cli import main
from dungeon.errors import AlignmentError, ConflictError
from dungeon.fingerprints.store import SiteStore
from dungeon.mapping import align as al
from dungeon.mapping import floorplan as fp
from dungeon.mapping import quickcloud as qc
from dungeon.mapping import siteclouds as sc
from dungeon.mapping import synthscene as ss

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def aligned(tmp_path_factory):
    """Day 0 defines the site, day 1 is aligned by the CLI (exact acceptance form)."""
    root = sim.make_scenario()
    d = tmp_path_factory.mktemp("align_data")
    ids = sim.ingest(d, "sim", root, (0, 1))
    with SiteStore.open(d, "sim") as st:
        before = st.load_table(survey_id=ids[1])
    code = main(["align", "--site", "sim", "--survey", str(ids[1]), "--data-dir", str(d), "--cloud", "quick"])
    assert code == 0
    with SiteStore.open(d, "sim") as st:
        site_cloud = st.get_asset(sc.SITE_CLOUD)
    return root, d, ids, before, site_cloud


def test_later_survey_aligned_to_truth(aligned, capsys):
    root, d, ids, before, _ = aligned
    truth = sim.true_own_to_site(root, 1)
    with SiteStore.open(d, "sim") as st:
        s = st.survey(ids[1])
        t = np.asarray(s["transform"])
        after = st.load_table(survey_id=ids[1])
        members = st.members()
        assert st.current_version() == 2
    rot, trans = al.transform_error(t, truth)
    with capsys.disabled():
        print(f"\nsimulated later survey: rotation error {rot:.2f} deg, translation error {trans:.2f} m "
              f"(fitness {s['meta']['alignment']['fitness']:.2f}, decided by {s['meta']['alignment']['decided_by']})")
    assert s["frame"] == "site"
    assert rot < 2.0 and trans < 0.6
    np.testing.assert_allclose(after.positions, al.apply(t, before.positions), atol=1e-9)
    assert np.isin(after.ids, members).any()
    # the site's floor plan now comes from both clouds; drawn in the site frame, it matches the true walls
    with SiteStore.open(d, "sim") as st:
        plans = fp.load_from_site(st)
    b_to_site = np.linalg.inv(sim.site_to_building(root))
    walls_b = fp.walls_from_json(sim.day_paths(root, 0)[2] / "walls.json")
    walls = np.hstack([al.apply(b_to_site, np.column_stack([walls_b[:, :2], np.zeros(len(walls_b))]))[:, :2],
                       al.apply(b_to_site, np.column_stack([walls_b[:, 2:], np.zeros(len(walls_b))]))[:, :2]])
    agree = fp.floorplan_agreement(plans[0], walls)
    with capsys.disabled():
        print(f"site floor plan after alignment (day 0 + day 1 clouds) vs true walls: precision "
              f"{agree['precision']:.2f}, median distance {agree['median_dist_m']:.3f} m")
    assert len(plans) == 1 and agree["precision"] > 0.7 and agree["median_dist_m"] < 0.15
    # aligning again is refused (already in the site frame), with one clear line and exit code 4
    code = main(["align", "--site", "sim", "--survey", str(ids[1]), "--data-dir", str(d)])
    err = capsys.readouterr().err
    assert code == ConflictError.exit_code and "already in the site frame" in err and "Traceback" not in err


def _errors(db, queries_rssi, bssids, queries_b, site_to_b):
    from dungeon.localize.knn import KNNLocalizer

    loc = KNNLocalizer(k=3).fit(db)
    scans = [{b: float(v) for b, v in zip(bssids, row) if np.isfinite(v) and v > -120} for row in queries_rssi]
    est = np.array([e.position for e in loc.predict(scans)])
    ok = np.all(np.isfinite(est), axis=1)
    est_b = al.apply(site_to_b, est[ok])
    return np.linalg.norm(est_b[:, :2] - queries_b[ok, :2], axis=1)


def test_localization_on_a_later_day_with_and_without_alignment(aligned):
    root, d, ids, before, _ = aligned
    q = np.load(sim.day_paths(root, 2)[2] / "scans.npz")
    site_to_b = sim.site_to_building(root)
    with SiteStore.open(d, "sim") as st:
        aligned_db = st.load_table(all_fingerprints=True)
        day0 = st.load_table(survey_id=ids[0])
    unaligned_db = aligned_db.subset(np.arange(len(aligned_db)))
    rows = np.searchsorted(unaligned_db.ids, before.ids)
    unaligned_db.positions[rows] = before.positions  # the later survey left in its own frame
    figs = {name: _errors(db, q["rssi"], [str(b) for b in q["bssids"]], q["pos_building"], site_to_b)
            for name, db in (("day 0 only", day0), ("day 0 + day 1 unaligned", unaligned_db),
                             ("day 0 + day 1 aligned", aligned_db))}
    print("\nlocalization on day 2 (3-NN, 2-D error, m): " + "; ".join(
        f"{k}: mean {v.mean():.2f}, median {np.median(v):.2f}" for k, v in figs.items()))
    assert figs["day 0 + day 1 aligned"].mean() < figs["day 0 + day 1 unaligned"].mean() - 1.0
    assert figs["day 0 + day 1 aligned"].mean() < figs["day 0 only"].mean() + 1.0  # no worse than the old map


def test_survey_of_another_building_is_refused_and_only_the_refusal_stored(tmp_path, aligned, capsys):
    root, _, _, _, site_cloud = aligned
    ids = sim.ingest(tmp_path, "x", root, (0, 1))
    other = ss.sample_walls(ss.symmetric_walls() * 0.7, step=0.15, floor_step=0.5)  # not this building
    with SiteStore.open(tmp_path, "x") as st:
        st.put_asset(sc.SITE_CLOUD, site_cloud[0], site_cloud[1], site_cloud[2])  # the real day-0 cloud
        st.put_asset(sc.survey_cloud_name(ids[1]), qc.ply_bytes(other), "application/x-ply", {"frame": "own"})
    code = main(["align", "--site", "x", "--survey", str(ids[1]), "--data-dir", str(tmp_path), "--no-wifi"])
    err = capsys.readouterr().err
    assert code == AlignmentError.exit_code and "refused" in err and "Traceback" not in err
    with SiteStore.open(tmp_path, "x") as st:
        s = st.survey(ids[1])
        assert s["frame"] == "own" and s["transform"] is None and st.current_version() == 1
        assert "alignment" not in s["meta"]
        # the refusal is kept: who asked, when, the placement refused, why
        (r,) = s["meta"]["refused_alignments"]
    assert r["by"] == getpass.getuser() and abs(r["at_utc"] - time.time()) < 600
    assert r["reason"] and r["reason"] in " ".join(err.split()) and r["builder"] == "map"
    assert r["placement"] is None or {"yaw_deg", "translation", "fitness"} <= set(r["placement"])
    # and the site report shows it
    assert main(["report", "--site", "x", "--data-dir", str(tmp_path), "--out", str(tmp_path / "rep")]) == 0
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert [(x["survey"], x["by"], x["reason"]) for x in rep["refused_alignments"]] == [(ids[1], r["by"], r["reason"])]
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "Refused alignments" in html and "alignment refused 1x" in html


def test_cloud_from_a_map_dir(tmp_path):
    """A survey whose meta names a `dungeon map` folder uses its cloud.ply (ARKit frame)."""
    root = sim.make_scenario()
    ids = sim.ingest(tmp_path, "m", root, (0,))
    pts = ss.sample_walls(ss.asymmetric_walls(), step=0.3, floor_step=1.0)
    mapdir = tmp_path / "map0"
    mapdir.mkdir()
    from dungeon.types import site_to_arkit

    qc.write_ply(mapdir / "cloud.ply", site_to_arkit(pts))
    with SiteStore.open(tmp_path, "m") as st:
        st.update_survey(ids[0], meta={**st.survey(ids[0])["meta"], "map_dir": str(mapdir)})
        got = sc.site_cloud(st)
        np.testing.assert_allclose(got, pts, atol=1e-4)  # float32 PLY
        assert st.get_asset("cloud.ply")[2]["frame"] == "site"


def test_symmetric_building_mirror_is_resolved_by_wifi(tmp_path, capsys):
    """A mirror-symmetric simulated building: geometry alone is ambiguous, the WiFi field decides."""
    root = sim.make_scenario(symmetric=True)
    ids = sim.ingest(tmp_path, "sym", root, (0, 1))
    args = ["align", "--site", "sym", "--survey", str(ids[1]), "--data-dir", str(tmp_path), "--cloud", "quick"]
    code = main(args + ["--no-wifi"])
    err = capsys.readouterr().err
    assert code == AlignmentError.exit_code and "ambiguous" in err  # refuses rather than guess
    assert main(args) == 0
    truth = sim.true_own_to_site(root, 1)
    with SiteStore.open(tmp_path, "sym") as st:
        s = st.survey(ids[1])
    info = s["meta"]["alignment"]
    rot, trans = al.transform_error(np.asarray(s["transform"]), truth)
    mirror = [h for h in info["hypotheses"]
              if al.transform_error(al.yaw_transform(np.radians(h["yaw_deg"]), h["translation"]), truth)[0] > 150]
    with capsys.disabled():
        print(f"\nsimulated symmetric building: rotation error {rot:.2f} deg, translation error {trans:.2f} m; fitness "
              f"{info['fitness']:.3f} vs mirror {mirror[0]['fitness']:.3f}, WiFi residual {info['wifi_residual_m']:.1f} m "
              f"vs mirror {mirror[0]['wifi_residual_m']:.1f} m")
    assert info["decided_by"] in ("wifi", "wifi (clear)") and rot < 2.0 and trans < 0.6
    # the mirror fits as well; the WiFi places it farther by the margin the decision needs (the
    # third-round radio: 7.0 m vs 10.4 m; it was over 2x with the easier radio)
    assert mirror[0]["fitness"] > 0.85 * info["fitness"]
    assert mirror[0]["wifi_residual_m"] > info["wifi_residual_m"] / al.AlignParams().wifi_margin
