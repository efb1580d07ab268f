"""The radio against what the real Equad-01 table shows about passes, and the realism walk's room visits."""

from __future__ import annotations

import numpy as np

from dungeon.simulate.building import BuildingParams, make_building
from dungeon.simulate.radio import RadioParams, _wall_loss, make_radio_map
from dungeon.simulate.realism import EQUAD_LIKE
from dungeon.simulate.walker import WalkParams, simulate_walk


def _pass_differences(params: RadioParams) -> tuple[float, float]:
    """Median |RSSI difference| between two passes of the same corridor 5 minutes apart, walking the same
    way and the opposite way (APs heard in both)."""
    b = make_building(BuildingParams.from_overrides({"seed": 3, **EQUAD_LIKE}))
    rm = make_radio_map(b, params, seed=3)
    (x0, y0), (x1, y1) = max(b.segments, key=lambda s: np.hypot(s[1][0] - s[0][0], s[1][1] - s[0][1]))
    u = np.linspace(0.05, 0.95, 300)[:, None]
    pos = np.column_stack([x0 + u[:, 0] * (x1 - x0), y0 + u[:, 0] * (y1 - y0), np.full(len(u), 1.35)])
    h = np.full(len(u), np.arctan2(y1 - y0, x1 - x0))
    t = np.arange(len(u)) * 1.0
    drift = rm.slow_change(np.concatenate([t, t + 300.0]), np.random.default_rng(0))
    first = rm.scan(rm.mean_rssi(pos, b, heading=h) + drift[: len(u)], np.random.default_rng(1))
    out = []
    for later_heading in (h, h + np.pi):
        later = rm.scan(rm.mean_rssi(pos, b, heading=later_heading) + drift[len(u):], np.random.default_rng(2))
        out.append(float(np.nanmedian(np.abs(later - first))))
    return out[0], out[1]


def test_passes_in_either_direction_differ_about_as_much():
    # the real Equad-01 table: passes in the same and in opposite directions are equally hard to match
    # (W=30 s 1-NN median 3.99 vs 3.87 m for rows revisited within 3 m). The radio before d16af72
    # (15 dB body loss, 4 dB / 10 min slow change) made opposite passes far more different.
    same, opposite = _pass_differences(RadioParams())
    assert opposite < 1.3 * same, (same, opposite)
    old_same, old_opposite = _pass_differences(RadioParams(body_loss_db=15.0, temporal_sigma_db=4.0, temporal_tau_s=600.0))
    assert old_opposite > 1.3 * old_same, (old_same, old_opposite)  # the check tells the two radios apart


def test_room_visits_go_in_and_out_through_doors():
    b = make_building(BuildingParams(seed=5, width=40.0, depth=30.0))
    for share, lo, hi in ((0.0, 0.0, 0.03), (1.0, 0.15, 0.9)):
        w = simulate_walk(b, 3.0, np.random.default_rng(1), WalkParams(fps=5.0, speed=0.5, room_visits=share))
        xy = w.pos_b[:, :2]
        space = b.space_at(xy)
        assert (space >= 0).all()
        assert lo <= np.mean(space > 0) <= hi, (share, np.mean(space > 0))
        step = np.linalg.norm(np.diff(xy, axis=0), axis=1) > 1e-6
        crossed = [_wall_loss(xy[k:k + 1], xy[k + 1], b.walls, np.ones(len(b.walls)))[0] for k in np.nonzero(step)[0]]
        assert max(crossed) == 0  # never through a wall: only through the doors
