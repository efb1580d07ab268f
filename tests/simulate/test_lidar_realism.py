"""`dungeon simulate --realism`'s LiDAR check: a short simulated survey's depth next to the real walk's."""

from __future__ import annotations

import pytest

from dungeon.workflows.realism import lidar_compare


@pytest.mark.slow
def test_simulated_depth_is_as_consistent_as_the_real_walk(shared_data):
    res = lidar_compare(shared_data, seed=7, minutes=0.5)
    sim, real = res.simulated, res.real
    assert real is not None
    print(res.to_dict())
    # same protocol on both: confident depth 0.2-4.5 m, frames ~0.2 m apart
    assert abs(sim.baseline_median_m - real.baseline_median_m) < 0.1
    assert 0.5 * real.reprojection_median_m < sim.reprojection_median_m < 2.0 * real.reprojection_median_m
    assert 0.5 * real.reprojection_p90_m < sim.reprojection_p90_m < 2.0 * real.reprojection_p90_m
    assert abs(sim.confident_share_median - real.confident_share_median) < 0.15
    assert set(res.to_dict()) == {"simulated", "real", "simulated_fps"}
