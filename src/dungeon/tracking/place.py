"""The library call that places a whole phone walk: :func:`place_walk`.

A finished walk (WiFi scans + the phone's motion, no positions) is localized scan by scan by a
fitted localizer, and the fixes, the PDR steps and the floor's walls are joined by the whole-walk
smoother (:mod:`dungeon.tracking.smoother`). The result, :class:`PlacedWalk`, holds per scan a
position, the floor and a calibrated 68 % radius. A walk that cannot be placed is refused with a
typed error (:class:`~dungeon.errors.WalkRefused`, its ``reason`` a code) and nothing is returned:

- ``no_scans``: the walk holds no WiFi scan;
- ``no_fixes``: fewer than ``min_fixes`` scans the localizer could place;
- ``no_motion``: no usable motion (no IMU rows, too slow, no heading) or fewer than ``min_steps`` steps;
- ``unknown_floor``: the floor asked for (or the fixes' floor) has no walls in the map given;
- ``outside_walls``: more than ``max_blocked_share`` of the placed scans fall on walls or off the map.

Several walks at once, :func:`place_walks`, are placed progressively (self-training): each round
places the walks not yet settled against the map grown by the settled walks' sure scans (joined
by :func:`~dungeon.fingerprints.estimated.join_estimated`); a walk settles when at least
``settled_share`` of its scans are sure enough to join. A walk is never placed against a map
holding its own scans.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from dungeon.config import Config, nested, setting
from dungeon.errors import WalkRefused
from dungeon.fingerprints.estimated import EstimatedPolicy, estimated_keep, join_estimated
from dungeon.fingerprints.merge import stack_tables
from dungeon.localize.base import Estimate
from dungeon.tracking.fused import FusedConfig, Walls, _walls_by_floor
from dungeon.tracking.replay import WalkInput
from dungeon.tracking.smoother import SmootherConfig, smooth_walk, walk_steps
from dungeon.types import FingerprintTable, RssiMatrix


@dataclass(frozen=True)
class PlaceConfig(Config):
    """Placing a whole phone walk: the tracker whose particles run both ways, the smoother, refusals."""

    tracker: FusedConfig = nested(FusedConfig)
    smoother: SmootherConfig = nested(SmootherConfig)
    min_fixes: int = setting(3, help="fewest scans the localizer must place for a walk to be placed", ge=1)
    min_steps: int = setting(5, help="fewest PDR steps for a walk to be placed (else: no motion)", ge=1)
    max_blocked_share: float = setting(0.5, help="refuse a walk when more than this share of its placed scans "
                                       "lies on walls or off the map (outside every wall)", ge=0, le=1)
    rounds: int = setting(1, help="placement rounds of several walks (place_walks): after each, the walks "
                          "placed surely enough join the map and the others are placed again against it "
                          "(1: each walk against the map alone; 2 was worse on the MS F1/F2 map walks' own "
                          "validation split)", ge=1)
    settled_share: float = setting(0.5, help="a walk settles (joins the map for the next round) when this share "
                                   "of its scans joins (radius within the join policy's)", gt=0, le=1)
    join: EstimatedPolicy = nested(EstimatedPolicy)


@dataclass(frozen=True)
class PlacedWalk:
    """A placed phone walk: per scan the time, the scan, a position (NaN: not placed), the 68 % radius."""

    name: str
    times: np.ndarray  # (n,) UTC s
    scans: list[dict[str, float]]
    positions: np.ndarray  # (n, 3) site frame; NaN rows where not placed
    uncertainty_m: np.ndarray  # (n,) radius (m) of the 68 % circle; NaN where not placed
    floor: int  # the walk's floor (-1: unknown, one map for every floor)
    fixes: int  # scans the localizer placed
    steps: int  # PDR steps detected

    @property
    def placed(self) -> np.ndarray:
        """Scans with a position."""
        return np.isfinite(self.positions[:, 0])

    def table(self) -> FingerprintTable:
        """The placed scans as fingerprints at their estimated positions (row i: the i-th placed scan;
        their radii are ``uncertainty_m[placed]``)."""
        keep = np.flatnonzero(self.placed)
        table = scans_table([self.scans[i] for i in keep.tolist()], self.positions[keep], self.times[keep],
                            self.floor)
        table.meta.update({"source": self.name, "estimated": True})
        return table


def scans_table(scans: Sequence[dict[str, float]], positions: np.ndarray, times: np.ndarray,
                floor: int = -1) -> FingerprintTable:
    """Scans (BSSID -> dBm) at ``positions`` (n, 3) as a fingerprint table (ids = row numbers)."""
    bssids = list(dict.fromkeys(b for s in scans for b in s))
    n = len(scans)
    return FingerprintTable(bssids=bssids, readings=RssiMatrix.from_scans(scans, bssids),
                            positions=np.asarray(positions, dtype=float), floors=np.full(n, floor, np.int64),
                            buildings=np.full(n, -1, np.int64), times=np.asarray(times, dtype=float),
                            ids=np.arange(n, dtype=np.int64))


def place_walk(walk: WalkInput, localizer: Any, walls: Walls = None, config: PlaceConfig | None = None, *,
               floor: int | None = None, estimates: Sequence[Estimate] | None = None) -> PlacedWalk:
    """Place a whole walk (``walk.truth`` is never read) with a fitted ``localizer`` (``predict_one``)
    on ``walls`` (one map, or a map per floor; None: no walls); ``floor`` forces the walk's floor.
    ``estimates`` are the localizer's answers when already made. Raises
    :class:`~dungeon.errors.WalkRefused` (see the module docstring)."""
    cfg = config or PlaceConfig()
    where = walk.name
    n = len(walk.times)
    if not n:
        raise WalkRefused("no_scans", "the walk holds no WiFi scan", path=where)
    est = list(estimates) if estimates is not None else [localizer.predict_one(s) for s in walk.scans]
    known = [e for e in est if e.known and math.isfinite(float(e.position[0]))]
    if len(known) < cfg.min_fixes:
        raise WalkRefused("no_fixes", f"{len(known)} of {n} scans could be localized: expected at least "
                          f"{cfg.min_fixes}", path=where)
    steps = walk_steps(walk.motions, cfg.tracker)
    if not steps.usable:
        raise WalkRefused("no_motion", f"no usable motion: {steps.reason}", path=where)
    if len(steps.steps) < cfg.min_steps:
        raise WalkRefused("no_motion", f"{len(steps.steps)} steps detected: expected at least {cfg.min_steps}",
                          path=where)
    maps = _walls_by_floor(walls)
    floors = [int(e.floor) for e in known]
    walk_floor = int(floor) if floor is not None else max(set(floors), key=floors.count)
    wall_map = None
    if maps:
        if len(maps) == 1 and floor is None:
            wall_map = next(iter(maps.values()))
        elif walk_floor in maps:
            wall_map = maps[walk_floor]
        else:
            raise WalkRefused("unknown_floor", f"floor {walk_floor}: the map has walls for floors "
                              f"{sorted(maps)} only", path=where, field="floor")
    if floor is not None:  # the fixes of other floors are not this walk's
        est = [e if int(e.floor) in (walk_floor, -1) else Estimate.unknown("another floor") for e in est]
    track = smooth_walk(walk.times, est, steps, wall_map, cfg.tracker, cfg.smoother)
    ok = track.answered
    if wall_map is not None and ok.any():
        blocked = float(np.mean(wall_map.is_blocked(track.positions[ok])))
        if blocked > cfg.max_blocked_share:
            raise WalkRefused("outside_walls", f"{100 * blocked:.0f} % of the placed scans lie on walls or off "
                              f"the map (at most {100 * cfg.max_blocked_share:.0f} %)", path=where)
    z = float(np.median([float(e.position[2]) for e in known if math.isfinite(float(e.position[2]))] or [0.0]))
    pos = np.full((n, 3), np.nan)
    pos[ok, :2] = track.positions[ok]
    pos[ok, 2] = z
    radius = np.where(ok, track.radius_m, np.nan)
    return PlacedWalk(walk.name, np.asarray(walk.times, dtype=float), list(walk.scans), pos, radius,
                      walk_floor, len(known),
                      len(steps.steps))


def place_walks(walks: Sequence[WalkInput], map_table: FingerprintTable, fit: Callable[[FingerprintTable], Any],
                walls: Walls = None, config: PlaceConfig | None = None, *, localizer: Any = None,
                estimates: Sequence[Sequence[Estimate] | None] | None = None,
                progress: Callable[[str, int, int], None] | None = None) -> list[PlacedWalk | WalkRefused]:
    """Place several walks progressively (module docstring): per walk its :class:`PlacedWalk` or the
    :class:`~dungeon.errors.WalkRefused` of its last try. ``fit(table)`` returns a fitted localizer
    (``localizer``: the one already fitted on ``map_table``; ``estimates[i]``: its answers on walk i)."""
    cfg = config or PlaceConfig()
    say = progress or (lambda *_: None)
    out: list[PlacedWalk | WalkRefused] = [WalkRefused("no_scans", "not placed", path=w.name) for w in walks]
    settled: list[int] = []
    loc = localizer if localizer is not None else fit(map_table)
    for r in range(cfg.rounds):
        todo = [i for i in range(len(walks)) if i not in settled]
        if r > 0:
            loc = fit(join_estimated(map_table, stack_tables([out[i].table() for i in settled]),
                                     np.concatenate([_radii(out[i]) for i in settled]), cfg.join))
        for k, i in enumerate(todo):
            say(f"placing the walks (round {r + 1})", k, len(todo))
            first = estimates[i] if (estimates is not None and r == 0) else None
            try:
                out[i] = place_walk(walks[i], loc, walls, cfg, estimates=first)
            except WalkRefused as e:
                out[i] = e
        new = [i for i in todo if isinstance(out[i], PlacedWalk)
               and estimated_keep(out[i].uncertainty_m, cfg.join).mean() >= cfg.settled_share]
        if not new or len(new) == len(todo):
            break
        settled += new
    return out


def _radii(placed: PlacedWalk) -> np.ndarray:
    return placed.uncertainty_m[placed.placed]
