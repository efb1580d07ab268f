"""The placement decision (mapping.placement) with the real localizer on synthetic fingerprints.

A short later walk in a repetitive building can fit a wrong placement better than the right one
(fitness 0.47 vs 0.30 here, as measured on the simulator: seed 7, day 10). Ten days on, half of
the access points have moved or been re-powered; the other half still read the same.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dungeon.errors import AlignmentError
from dungeon.mapping import align as al
from dungeon.mapping import placement as pl
from dungeon.mapping import synthscene as ss

TRUE = al.yaw_transform(math.radians(73.0), (5.0, -12.0, 0.7))  # survey's own frame -> site
CENTRE = np.array([15.0, 12.5, 0.0])
# the same walk turned 180 deg about the building's centre: it lands inside the building too
WRONG = al.yaw_transform(math.pi, 2 * CENTRE) @ TRUE


def _fingerprints(aged_share: float, seed: int = 0):
    walls = ss.asymmetric_walls()
    rng = np.random.default_rng(seed)
    aps = np.column_stack([rng.uniform(0, 30, 16), rng.uniform(0, 25, 16), np.full(16, 2.5)])
    site = ss.wifi_table(ss.walk_positions(walls, 200, rng), aps, rng=rng)
    later_pos = ss.walk_positions(walls, 60, rng)
    later = ss.wifi_table(al.apply(np.linalg.inv(TRUE), later_pos), aps, rng=rng, survey=1)
    rssi = np.array(ss.wifi_table(later_pos, aps, rng=rng).rssi)  # heard at the true (site-frame) positions
    aged = rng.choice(16, int(round(aged_share * 16)), replace=False)
    rssi[:, aged] = rssi[:, rng.permutation(aged)]  # moved / re-powered APs: their readings scrambled
    later.rssi = rssi
    return later, site


def _hyps():
    wrong = pl.Hypothesis(WRONG.copy(), "correlative", fitness=0.47, rmse=0.12)
    right = pl.Hypothesis(TRUE.copy(), "wifi-picked", fitness=0.30, rmse=0.12)
    return [wrong, right]


def test_stable_access_points_overrule_a_wrong_geometry_winner():
    later, site = _fingerprints(aged_share=0.5)
    p = al.AlignParams()
    wifi = pl.WifiEvidence.of(later, site, p)
    best, by = pl.choose(_hyps(), wifi, p)
    wrong, right = _hyps()
    a_right, a_wrong = wifi.agreement(right.transform, p), wifi.agreement(wrong.transform, p)
    print(f"\nagreeing readings: right {a_right:.2f}, wrong {a_wrong:.2f}; residual right "
          f"{wifi.residual(right.transform):.1f} m, wrong {wifi.residual(wrong.transform):.1f} m")
    assert by == "wifi (stable APs)"
    assert al.transform_error(best.transform, TRUE)[0] < 1e-6
    # without the rule (a rival must fit >= 0.7 x best to be heard) geometry picks the wrong one
    best, by = pl.choose(_hyps(), wifi, p.replace(plausible_share=0.7))
    assert by == "geometry" and al.transform_error(best.transform, WRONG)[0] < 1e-6


def test_a_field_that_disagrees_everywhere_overrules_nothing():
    later, site = _fingerprints(aged_share=1.0)  # every AP moved: no stable evidence left
    p = al.AlignParams()
    wifi = pl.WifiEvidence.of(later, site, p)
    # the geometry winner here is the right placement; the aged field must not replace it
    right = pl.Hypothesis(TRUE.copy(), "correlative", fitness=0.47, rmse=0.12)
    wrong = pl.Hypothesis(WRONG.copy(), "correlative", fitness=0.30, rmse=0.12)
    best, by = pl.choose([right, wrong], wifi, p)
    print(f"\nscrambled field: agreeing readings right {right.wifi_agreement}, wrong {wrong.wifi_agreement}")
    assert by == "geometry" and best is right


def test_wifi_picks_the_right_peak_among_weaker_ones():
    later, site = _fingerprints(aged_share=0.5)
    p = al.AlignParams()
    wifi = pl.WifiEvidence.of(later, site, p)
    rng = np.random.default_rng(1)
    peaks = [pl.Hypothesis(al.yaw_transform(rng.uniform(0, 2 * math.pi), (*rng.uniform(-10, 30, 2), 0.7)),
                           "correlative", coarse_score=0.2) for _ in range(10)]
    peaks.insert(6, pl.Hypothesis(TRUE.copy(), "correlative", coarse_score=0.15))
    peaks.append(pl.Hypothesis(TRUE.copy(), "correlative", coarse_score=0.05))  # too weak a wall score to count
    picked = pl.pick_by_wifi(peaks, 0.22, wifi, p)
    assert any(al.transform_error(h.transform, TRUE)[0] < 1e-6 and h.coarse_score == 0.15 for h in picked)
    assert all(h.source == "wifi-picked" and h.coarse_score >= p.plausible_share * 0.22 for h in picked)
    assert len(picked) <= p.wifi_picks + 1


def test_wifi_seed_recovers_the_placement_and_storey_despite_outliers():
    rng = np.random.default_rng(4)
    own = np.column_stack([rng.uniform(0, 30, 80), rng.uniform(0, 20, 80), np.full(80, 1.2)])
    true = al.yaw_transform(math.radians(-121.0), (12.0, 40.0, 3.6))  # the walk was on the upper storey
    anchors = al.apply(true, own) + np.column_stack([rng.normal(0, 2.5, (80, 2)), np.zeros(80)])
    bad = rng.choice(80, 20, replace=False)  # a quarter of the scans located anywhere in the building
    anchors[bad, :2] = rng.uniform([0, 0], [60, 60], (20, 2))
    m, residual = pl.wifi_seed(own, anchors)
    def off(t):  # median distance of the walk's placed positions from the true ones
        return float(np.median(np.linalg.norm(al.apply(t, own) - al.apply(true, own), axis=1)))

    assert al.transform_error(m, true)[0] < 3.0 and off(m) < 1.5 and abs(m[2, 3] - 3.6) < 1e-9
    assert 1.0 < residual < 6.0
    # a plain least-squares fit (no robust weights) is pulled off by the outliers
    yaw, shift = pl.rigid_2d(own[:, :2], anchors[:, :2])
    assert off(al.yaw_transform(yaw, (*shift, 3.6))) > 1.5 * off(m)
    assert pl.wifi_seed(own[:3], anchors[:3]) is None  # too few scans to fit


def test_a_clear_wifi_tie_break_is_not_held_to_the_absolute_residual_limit():
    """Ageing inflates every placement's residual: the right one 7 m off, the wrong one over twice that."""
    later, site = _fingerprints(aged_share=0.5)
    p = al.AlignParams(max_wifi_residual_m=5.0, wifi_clear_margin=0.5)  # here 7.1 m vs 16.7 m: a ratio of 0.43
    wifi = pl.WifiEvidence.of(later, site, p)

    def tie():  # the geometry cannot tell them apart
        return [pl.Hypothesis(WRONG.copy(), "correlative", fitness=0.47, rmse=0.1),
                pl.Hypothesis(TRUE.copy(), "correlative", fitness=0.46, rmse=0.1)]

    best, by = pl.choose(tie(), wifi, p)
    assert by == "wifi (clear)" and al.transform_error(best.transform, TRUE)[0] < 1e-6
    assert best.wifi_residual_m > p.max_wifi_residual_m
    al.check(al.AlignmentResult(best.transform, best.fitness, best.rmse, by, best.wifi_residual_m), p)
    # a margin that is not clear: the absolute limit applies and the alignment is refused
    strict = p.replace(wifi_clear_margin=0.2)
    best, by = pl.choose(tie(), wifi, strict)
    assert by == "wifi"
    with pytest.raises(AlignmentError, match="WiFi field"):
        al.check(al.AlignmentResult(best.transform, best.fitness, best.rmse, by, best.wifi_residual_m), strict)
