"""Error statistics: the paper's Table 1 (mean, population std, median, max, min, p25, p75)."""

from __future__ import annotations

from typing import Any

import numpy as np

STAT_NAMES = ("mean", "std", "median", "max", "min", "p25", "p75")


def error_stats(errors: np.ndarray) -> dict[str, float]:
    """Table 1 statistics of the finite errors (population std, linear-interpolated percentiles)."""
    e = np.asarray(errors, dtype=np.float64)
    e = e[np.isfinite(e)]
    if len(e) == 0:
        return {s: float("nan") for s in STAT_NAMES}
    return {
        "mean": float(e.mean()),
        "std": float(e.std(ddof=0)),
        "median": float(np.median(e)),
        "max": float(e.max()),
        "min": float(e.min()),
        "p25": float(np.percentile(e, 25)),
        "p75": float(np.percentile(e, 75)),
    }


def errors_2d(estimated: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Horizontal (x, y) Euclidean error per row; NaN where the estimate is unknown."""
    return np.linalg.norm(np.asarray(estimated)[:, :2] - np.asarray(truth)[:, :2], axis=1)


def errors_3d(estimated: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """3-D Euclidean error per row; NaN where the estimate is unknown."""
    return np.linalg.norm(np.asarray(estimated)[:, :3] - np.asarray(truth)[:, :3], axis=1)


def hit_rate(estimated: np.ndarray, truth: np.ndarray, known: np.ndarray) -> float:
    """Fraction of known estimates whose label equals the truth (NaN when no label is known)."""
    t = np.asarray(truth)
    ok = np.asarray(known, dtype=bool) & (t >= 0)
    if not ok.any():
        return float("nan")
    return float((np.asarray(estimated)[ok] == t[ok]).mean())


def summarize(
    positions: np.ndarray,
    truth_positions: np.ndarray,
    floors: np.ndarray | None = None,
    truth_floors: np.ndarray | None = None,
    buildings: np.ndarray | None = None,
    truth_buildings: np.ndarray | None = None,
    uncertainty: np.ndarray | None = None,
) -> dict[str, Any]:
    """One flat dict: n, n_unknown, <stat>_2d, <stat>_3d, floor/building hit rates, coverage."""
    pos = np.asarray(positions, dtype=np.float64)
    known = np.isfinite(pos).all(axis=1)
    e2 = errors_2d(pos, truth_positions)
    e3 = errors_3d(pos, truth_positions)
    out: dict[str, Any] = {"n": int(len(pos)), "n_known": int(known.sum()),
                           "n_unknown": int((~known).sum())}
    for dim, e in (("2d", e2), ("3d", e3)):
        for k, v in error_stats(e).items():
            out[f"{k}_{dim}"] = v
    n = np.zeros(len(pos), dtype=np.int64) - 1
    out["floor_hit_rate"] = hit_rate(n if floors is None else floors,
                                     n if truth_floors is None else truth_floors, known)
    out["building_hit_rate"] = hit_rate(n if buildings is None else buildings,
                                        n if truth_buildings is None else truth_buildings, known)
    if uncertainty is not None:
        u = np.asarray(uncertainty, dtype=np.float64)
        ok = known & np.isfinite(u)
        out["coverage_measured"] = float((e2[ok] <= u[ok]).mean()) if ok.any() else float("nan")
        out["uncertainty_median_m"] = float(np.median(u[ok])) if ok.any() else float("nan")
    return out
