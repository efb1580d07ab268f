"""What a localizer answers (shared by the estimator, tracking, the service and evaluation)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True, slots=True, init=False)
class Neighbour:
    """One database fingerprint used for an estimate."""

    fingerprint_id: int
    signal_distance: float
    weight: float

    def __init__(self, fingerprint_id: int, signal_distance: float, weight: float) -> None:
        # frozen, yet built through the slot descriptors (the generated __init__ pays a
        # frozen-safe object.__setattr__ per field: about twice the cost, on every request)
        _n_id(self, fingerprint_id)
        _n_dist(self, signal_distance)
        _n_weight(self, weight)


@dataclass(frozen=True, slots=True, init=False)
class Estimate:
    """A position estimate for one scan, or an honest "unknown" (``known`` False, position NaN)."""

    known: bool
    position: np.ndarray  # (3,) site frame (z up); NaN when unknown
    floor: int = -1
    building: int = -1
    uncertainty_m: float = float("nan")  # calibrated radius (see the localizer's docs)
    neighbours: tuple[Neighbour, ...] = ()
    aps_used: int = 0  # APs of the scan that the database knows
    reason: str = ""  # why unknown
    extra: dict = field(default_factory=dict)

    def __init__(self, known: bool, position: np.ndarray, floor: int = -1, building: int = -1,
                 uncertainty_m: float = float("nan"), neighbours: tuple[Neighbour, ...] = (), aps_used: int = 0,
                 reason: str = "", extra: dict | None = None) -> None:
        # as Neighbour: the same fields, defaults and frozen behaviour as the generated __init__
        _e_known(self, known)
        _e_position(self, position)
        _e_floor(self, floor)
        _e_building(self, building)
        _e_unc(self, uncertainty_m)
        _e_neighbours(self, neighbours)
        _e_aps(self, aps_used)
        _e_reason(self, reason)
        _e_extra(self, {} if extra is None else extra)

    @staticmethod
    def unknown(reason: str, aps_used: int = 0) -> "Estimate":
        """The "unknown" answer with a reason."""
        return Estimate(False, np.full(3, np.nan), reason=reason, aps_used=aps_used)


def _setter(cls: type, name: str) -> Any:
    return cls.__dict__[name].__set__  # the slot's member descriptor


_n_id, _n_dist, _n_weight = (_setter(Neighbour, n) for n in ("fingerprint_id", "signal_distance", "weight"))
(_e_known, _e_position, _e_floor, _e_building, _e_unc, _e_neighbours, _e_aps, _e_reason, _e_extra) = (
    _setter(Estimate, n) for n in ("known", "position", "floor", "building", "uncertainty_m", "neighbours",
                                   "aps_used", "reason", "extra"))
