"""What a localizer answers (shared by the estimator, tracking, the service and evaluation)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, slots=True)
class Neighbour:
    """One database fingerprint used for an estimate."""

    fingerprint_id: int
    signal_distance: float
    weight: float


@dataclass(frozen=True, slots=True)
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

    @staticmethod
    def unknown(reason: str, aps_used: int = 0) -> "Estimate":
        """The "unknown" answer with a reason."""
        return Estimate(False, np.full(3, np.nan), reason=reason, aps_used=aps_used)
