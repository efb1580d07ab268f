"""Build fingerprint tables: sparse scans -> a table (readings kept sparse), and a survey's paired windows."""

from __future__ import annotations

from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from dungeon.types import FingerprintTable, RssiMatrix

if TYPE_CHECKING:
    from dungeon.recordings.lidar import LidarRecording
    from dungeon.recordings.wifi_csv import WifiCapture
    from dungeon.survey.assemble import Survey


def table_from_scans(
    scans: Sequence[Mapping[str, float]],
    positions: np.ndarray,
    *,
    times: np.ndarray | None = None,
    floors: np.ndarray | None = None,
    survey_ids: np.ndarray | None = None,
    devices: Sequence[str] | None = None,
    ssids: Mapping[str, str] | None = None,
    bssids: Sequence[str] | None = None,
    meta: dict | None = None,
) -> FingerprintTable:
    """A FingerprintTable from sparse scans (BSSID -> dBm) and site-frame positions (readings stay sparse)."""
    cols = list(bssids) if bssids is not None else sorted({b for s in scans for b in s})
    n = len(scans)
    return FingerprintTable(
        bssids=cols, readings=RssiMatrix.from_scans(scans, cols),
        positions=np.asarray(positions, dtype=float).reshape(n, 3),
        floors=np.full(n, -1, np.int64) if floors is None else np.asarray(floors, np.int64),
        buildings=np.full(n, -1, np.int64),
        times=np.full(n, np.nan) if times is None else np.asarray(times, float),
        ids=np.arange(n, dtype=np.int64),
        survey_ids=None if survey_ids is None else np.asarray(survey_ids, np.int64),
        devices=None if devices is None else list(devices),
        ssids=dict(ssids or {}), meta=dict(meta or {}),
    )


#: the former name (the table's readings are no longer dense); callers may move to `table_from_scans`
dense_table = table_from_scans


def build_from_recordings(wifi: "WifiCapture", recording: "LidarRecording", **options: object) -> "Survey":
    """Assemble a survey (see :func:`dungeon.survey.assemble.assemble`) from parsed recordings."""
    from dungeon.survey.assemble import SurveyOptions, assemble

    return assemble(wifi, recording, SurveyOptions(**options))


def drop_unheard(table: FingerprintTable) -> FingerprintTable:
    """Remove rows that hear no AP at all."""
    return table.subset(table.heard_rows())
