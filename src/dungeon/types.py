"""Typed objects passed between stages.

Coordinate convention (the *site frame*): metres, right-handed, **z up**; x and y are horizontal,
so the 2-D error uses (x, y) and the 3-D error (x, y, z). ARKit frames are y up; readers and
writers of ARKit-frame files convert with :func:`arkit_to_site` / :func:`site_to_arkit`
(a rotation, so distances are unchanged). Times are UTC seconds since the Unix epoch (float)
unless a name says ``_ns``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

#: Rotation taking ARKit (x right, y up, z toward the viewer) to the site frame (z up).
ARKIT_TO_SITE = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def arkit_to_site(points: np.ndarray) -> np.ndarray:
    """ARKit-frame points (..., 3) to the site frame (z up): (x, y, z) -> (x, -z, y)."""
    p = np.asarray(points, dtype=float)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def site_to_arkit(points: np.ndarray) -> np.ndarray:
    """Inverse of :func:`arkit_to_site`: (x, y, z) -> (x, z, -y)."""
    p = np.asarray(points, dtype=float)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)


@dataclass(frozen=True, slots=True)
class Reading:
    """One access point heard in one scan."""

    bssid: str
    rssi: float
    ssid: str = ""
    freq: int | None = None
    #: When the radio last saw this AP (UTC seconds), if the format says; used for freshness.
    last_seen: float | None = None


@dataclass(frozen=True, slots=True)
class Scan:
    """The readings of one WiFi scan (or one aggregation window) at one time."""

    time: float
    readings: tuple[Reading, ...]
    device: str = ""

    def as_dict(self) -> dict[str, float]:
        """BSSID -> dBm."""
        return {r.bssid: r.rssi for r in self.readings}


@dataclass(frozen=True, slots=True)
class Trajectory:
    """Timestamped poses. ``positions`` in the frame named by ``frame`` ('arkit' or 'site')."""

    times_ns: np.ndarray  # (N,) int64, UTC ns
    positions: np.ndarray  # (N, 3) float64
    rotations: np.ndarray | None = None  # (N, 3, 3) camera-to-world, same frame
    frame: str = "arkit"

    def __post_init__(self) -> None:
        if len(self.times_ns) != len(self.positions):
            raise ValueError("times_ns and positions differ in length")


@dataclass(slots=True)
class FingerprintTable:
    """A fingerprint database in memory: one row per fingerprint, one column per access point.

    ``rssi`` holds dBm with NaN for "not heard"; fill values are chosen by the localizer.
    ``positions`` are in the site frame (z up). ``floors``/``buildings`` are -1 where unknown.
    """

    bssids: list[str]
    rssi: np.ndarray  # (N, A) float32, NaN = not heard
    positions: np.ndarray  # (N, 3) float64, site frame
    floors: np.ndarray  # (N,) int64
    buildings: np.ndarray  # (N,) int64
    times: np.ndarray  # (N,) float64 UTC s (NaN unknown)
    ids: np.ndarray  # (N,) int64 fingerprint ids (store ids or row numbers)
    survey_ids: np.ndarray | None = None  # (N,) int64
    devices: list[str] | None = None  # per row, if known
    ssids: dict[str, str] = field(default_factory=dict)  # bssid -> ssid
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.positions)
        if self.rssi.shape != (n, len(self.bssids)):
            raise ValueError(f"rssi shape {self.rssi.shape} != ({n}, {len(self.bssids)})")
        for name in ("floors", "buildings", "times", "ids"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} rows, expected {n}")

    def __len__(self) -> int:
        return len(self.positions)

    def subset(self, rows: np.ndarray | Sequence[int]) -> "FingerprintTable":
        """The rows given (indices or boolean mask), same AP columns."""
        rows = np.asarray(rows)
        return FingerprintTable(
            bssids=list(self.bssids),
            rssi=self.rssi[rows],
            positions=self.positions[rows],
            floors=self.floors[rows],
            buildings=self.buildings[rows],
            times=self.times[rows],
            ids=self.ids[rows],
            survey_ids=None if self.survey_ids is None else self.survey_ids[rows],
            devices=None if self.devices is None else [self.devices[i] for i in np.arange(len(self))[rows]],
            ssids=dict(self.ssids),
            meta=dict(self.meta),
        )

    def scans(self) -> list[dict[str, float]]:
        """Each row as a sparse scan: BSSID -> dBm of the APs heard."""
        out = []
        bssids = np.asarray(self.bssids)
        for row in self.rssi:
            heard = ~np.isnan(row)
            out.append(dict(zip(bssids[heard].tolist(), row[heard].astype(float).tolist())))
        return out
