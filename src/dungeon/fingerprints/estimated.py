"""How fingerprints with estimated positions (phone walks placed by the smoother) join a map.

One function, :func:`join_estimated`, used by the ``--phone-refresh`` evaluation and by the store's
merge policy for phone-only surveys: an estimated fingerprint joins only when its placement is sure
enough (its 68 % radius at most ``max_uncertainty_m``; NaN: not placed, never joins). A placement
less sure than that would add fingerprints whose position is worse than what the map itself gives
a scan there (the default localizer's own 68 % radius on the MS floors is 5-8 m), so they are
dropped rather than down-weighted (the k-NN has no row weights). The kept rows are stacked after
the map's, over the union of the AP columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dungeon.config import Config, setting
from dungeon.errors import InputError
from dungeon.fingerprints.merge import stack_tables
from dungeon.types import FingerprintTable


@dataclass(frozen=True)
class EstimatedPolicy(Config):
    """Which estimated fingerprints (positions placed by the smoother) join a map."""

    max_uncertainty_m: float = setting(4.0, help="an estimated fingerprint whose 68 % radius (m) is above this "
                                       "is dropped, not joined", gt=0)


def estimated_keep(uncertainty_m: np.ndarray, policy: EstimatedPolicy | None = None) -> np.ndarray:
    """(N,) bool: the estimated fingerprints that join (radius finite and at most the policy's)."""
    p = policy or EstimatedPolicy()
    u = np.asarray(uncertainty_m, dtype=float)
    return np.isfinite(u) & (u <= p.max_uncertainty_m)


def join_estimated(map_table: FingerprintTable, estimated: FingerprintTable, uncertainty_m: np.ndarray,
                   policy: EstimatedPolicy | None = None) -> FingerprintTable:
    """``map_table``'s rows, then the rows of ``estimated`` that :func:`estimated_keep` keeps."""
    u = np.asarray(uncertainty_m, dtype=float)
    if u.shape != (len(estimated),):
        raise InputError(f"{u.shape[0] if u.ndim else 0} uncertainties for {len(estimated)} estimated "
                         "fingerprints: expected one each", field="uncertainty_m")
    keep = estimated_keep(u, policy)
    if not keep.any():
        return map_table
    return stack_tables([map_table, estimated.subset(keep)])
