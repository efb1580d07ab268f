"""Cross-survey alignment on synthetic clouds with a known rigid transform (fast checks)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dungeon.errors import AlignmentError
from dungeon.mapping import align as al
from dungeon.mapping import synthscene as ss

TRUE = al.yaw_transform(math.radians(73.0), (5.0, -12.0, 0.7))  # survey's own frame -> site


def _pair(walls, seed=0, crop=None):
    rng = np.random.default_rng(seed)
    site = ss.sample_walls(walls, step=0.2, floor_step=0.5, rng=rng)
    later = ss.sample_walls(walls, step=0.25, floor_step=0.6, rng=rng)  # a different sampling of the same building
    if crop is not None:
        later = later[crop(later)]
    return al.apply(np.linalg.inv(TRUE), later), site


def test_transform_helpers():
    t = al.yaw_transform(math.radians(30), (1, 2, 3))
    tilt = t.copy()
    tilt[:3, :3] = t[:3, :3] @ np.array([[1, 0, 0], [0, math.cos(0.02), -math.sin(0.02)], [0, math.sin(0.02), math.cos(0.02)]])
    p = al.project_to_4dof(tilt)
    assert al.transform_error(p, t)[0] < 1e-6
    assert al.transform_error(al.yaw_transform(math.radians(33), (1, 2.5, 3)), t) == pytest.approx((3.0, 0.5))


def test_asymmetric_building_later_survey_different_origin():
    # the later survey covers only part of the building (x < 20 in the site frame)
    src, tgt = _pair(ss.asymmetric_walls(), crop=lambda p: p[:, 0] < 20)
    res = al.align_clouds(src, tgt)
    rot, trans = al.transform_error(res.transform, TRUE)
    print(f"\nsynthetic asymmetric: rotation error {rot:.3f} deg, translation error {trans:.3f} m, fitness {res.fitness:.2f}")
    assert rot < 0.5 and trans < 0.1
    assert res.decided_by == "geometry" and res.fitness > 0.9


def _wifi(walls, seed=0):
    rng = np.random.default_rng(seed)
    aps = np.column_stack([rng.uniform(0, 40, 12), rng.uniform(0, 30, 12), np.full(12, 2.5)])
    site_pos = ss.walk_positions(walls, 150, rng)
    later_pos = ss.walk_positions(walls, 60, rng)
    site = ss.wifi_table(site_pos, aps, rng=rng)
    later = ss.wifi_table(al.apply(np.linalg.inv(TRUE), later_pos), aps, rng=rng, survey=1)
    # RSSI from the true (site-frame) positions, positions stored in the survey's own frame
    later.rssi = ss.wifi_table(later_pos, aps, rng=rng).rssi
    return later, site


def test_symmetric_building_needs_wifi():
    src, tgt = _pair(ss.symmetric_walls(), seed=1)
    # geometry alone: two mirror-image alignments fit equally, so it refuses instead of guessing
    with pytest.raises(AlignmentError, match="ambiguous") as refused:
        al.align_clouds(src, tgt)
    # the refusal names the placement it refused: the right one or its mirror, nothing else
    err = al.transform_error(refused.value.candidate.transform, TRUE)
    assert (err[0] < 1.0 or err[0] > 179.0) and refused.value.candidate.fitness > 0.5
    survey_fps, site_fps = _wifi(ss.symmetric_walls())
    res = al.align_clouds(src, tgt, survey_fps=survey_fps, site_fps=site_fps)
    rot, trans = al.transform_error(res.transform, TRUE)
    mirror = [h for h in res.hypotheses if al.transform_error(h.transform, TRUE)[0] > 170]
    print(f"\nsynthetic symmetric: rotation error {rot:.3f} deg, translation error {trans:.3f} m; WiFi residual "
          f"{res.wifi_residual_m:.2f} m vs mirror {mirror[0].wifi_residual_m:.2f} m (fitness {res.fitness:.2f} vs {mirror[0].fitness:.2f})")
    assert res.decided_by == "wifi (clear)"  # the mirror is over 3x farther from the WiFi estimates
    assert rot < 0.5 and trans < 0.1
    assert mirror and mirror[0].fitness > 0.85 * res.fitness  # the mirror really fits the geometry
    assert mirror[0].wifi_residual_m > 3 * res.wifi_residual_m


def test_too_few_points():
    with pytest.raises(AlignmentError):
        al.align_clouds(np.zeros((10, 3)), np.zeros((1000, 3)))


def test_trajectory_to_site():
    from dungeon.types import Trajectory, site_to_arkit

    own = np.array([[1.0, 2.0, 1.4], [3.0, -1.0, 1.3]])
    rot = np.stack([np.eye(3)] * 2)
    tr = Trajectory(np.array([1, 2], np.int64), site_to_arkit(own), rot, "arkit")
    got = al.trajectory_to_site(tr, TRUE)
    np.testing.assert_allclose(got.positions, al.apply(TRUE, own), atol=1e-12)
    assert got.frame == "site"
    # the camera's ARKit y axis (up) stays up in the site frame
    np.testing.assert_allclose(got.rotations[0] @ [0, 1, 0], [0, 0, 1], atol=1e-12)


def test_aged_wifi_does_not_veto_unambiguous_geometry():
    """Unambiguous geometry decides alone: a WiFi field that disagrees everywhere is reported, not a veto."""
    src, tgt = _pair(ss.asymmetric_walls(), crop=lambda p: p[:, 0] < 20)
    survey_fps, site_fps = _wifi(ss.asymmetric_walls())
    # ten days later: every AP's signal scrambled among the APs (gone, moved, re-powered)
    survey_fps.rssi = survey_fps.rssi[:, np.random.default_rng(3).permutation(survey_fps.rssi.shape[1])]
    res = al.align_clouds(src, tgt, survey_fps=survey_fps, site_fps=site_fps,
                          params=al.AlignParams(max_wifi_residual_m=1.0))
    rot, trans = al.transform_error(res.transform, TRUE)
    print(f"\naged WiFi, unambiguous geometry: rotation error {rot:.3f} deg, translation {trans:.3f} m, "
          f"WiFi residual {res.wifi_residual_m:.1f} m (limit 1.0 m, not applied: geometry decided)")
    assert res.decided_by == "geometry" and rot < 0.5 and trans < 0.1
    assert res.wifi_residual_m is not None and res.wifi_residual_m > 1.0


def test_two_floor_survey_aligns_both_floors():
    """The site has two storeys; a later survey of both (another origin) lands each floor on its storey."""
    rng = np.random.default_rng(5)
    walls = ss.asymmetric_walls()
    storeys = ((0.0, walls), (3.6, walls[:-4]))  # the upper storey has fewer partitions
    site = np.concatenate([ss.sample_walls(w, step=0.2, floor_step=0.5, rng=rng, floor_z=z) for z, w in storeys])
    later = np.concatenate([ss.sample_walls(w, step=0.25, floor_step=0.6, rng=rng, floor_z=z) for z, w in storeys])
    later = later[later[:, 0] < 25]
    res = al.align_clouds(al.apply(np.linalg.inv(TRUE), later), site)
    rot, trans = al.transform_error(res.transform, TRUE)
    print(f"\ntwo floors: rotation error {rot:.3f} deg, translation error {trans:.3f} m, floors "
          + ", ".join(f"{f.site_z:.2f} m fitness {f.fitness:.2f}" for f in res.floors))
    assert rot < 0.5 and trans < 0.1
    assert len(res.floors) == 2 and all(f.aligned and f.fitness > 0.8 for f in res.floors)
    assert np.allclose(sorted(f.site_z for f in res.floors), [0.0, 3.6], atol=0.15)
    # a survey of the upper storey alone lands there (not on the lowest floor of the site)
    upper = later[later[:, 2] > 3.0]
    res = al.align_clouds(al.apply(np.linalg.inv(TRUE), upper), site)
    rot, trans = al.transform_error(res.transform, TRUE)
    assert rot < 0.5 and trans < 0.1
    assert len(res.floors) == 1 and abs(res.floors[0].site_z - 3.6) < 0.15
