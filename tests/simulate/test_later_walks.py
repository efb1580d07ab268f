"""Later walks that keep to the surveyed corridors (ScenarioParams.later_walks="surveyed")."""

from __future__ import annotations

import numpy as np

from dungeon.simulate.building import BuildingParams, make_building
from dungeon.simulate.realism import EQUAD_LIKE
from dungeon.simulate.walker import WalkParams, simulate_walk, surveyed_edges


def _far_share(path: np.ndarray, ref: np.ndarray, dist_m: float) -> float:
    d2 = np.min(((path[:, None, :] - ref[None, ::3, :]) ** 2).sum(-1), axis=1)
    return float(np.mean(d2 > dist_m ** 2))


def test_later_walks_keep_to_the_surveyed_corridors():
    wp = WalkParams(fps=2.0)
    outside_anywhere = []
    for seed in (3, 7, 11):
        b = make_building(BuildingParams.from_overrides({"seed": seed, **EQUAD_LIKE}))
        survey = simulate_walk(b, 4.0, np.random.default_rng([seed, 0]), wp).pos_b[:, :2]
        allowed = surveyed_edges(b, survey)
        _, edges = b.corridor_graph()
        assert 0 < len(allowed) < len(edges)  # a 4-minute survey walks part of the floor
        kept = simulate_walk(b, 2.0, np.random.default_rng([seed, 1]), wp, allowed=allowed).pos_b[:, :2]
        free = simulate_walk(b, 2.0, np.random.default_rng([seed, 1]), wp).pos_b[:, :2]
        assert _far_share(kept, survey, 3.0) == 0.0, seed
        outside_anywhere.append(_far_share(free, survey, 3.0))
    assert max(outside_anywhere) > 0.2  # unconstrained, later walks leave the surveyed part


def test_no_allowed_edges_is_the_unconstrained_walk():
    """An empty ``allowed`` walks as freely as none; a real one changes the walk (so ``allowed`` is used)."""
    b = make_building(BuildingParams(seed=5, width=40.0, depth=30.0))
    wp = WalkParams(fps=2.0)
    free = simulate_walk(b, 1.0, np.random.default_rng(4), wp)
    empty = simulate_walk(b, 1.0, np.random.default_rng(4), wp, allowed=frozenset())
    assert np.array_equal(free.pos_b, empty.pos_b)
    _, edges = b.corridor_graph()
    one = frozenset({tuple(sorted(map(int, edges[0])))})  # keep to a single corridor where it can
    kept = simulate_walk(b, 1.0, np.random.default_rng(4), wp, allowed=one)
    n = min(len(kept.pos_b), len(free.pos_b))
    assert not np.allclose(kept.pos_b[:n], free.pos_b[:n])
    nodes, _ = b.corridor_graph()
    corridor = np.linspace(nodes[min(one)[0]], nodes[min(one)[1]], 50)  # the kept corridor's centre line
    assert _far_share(kept.pos_b[:, :2], corridor, 3.0) < 0.2  # it stays on that corridor
    assert _far_share(free.pos_b[:, :2], corridor, 3.0) > 0.5  # the free walk goes elsewhere
