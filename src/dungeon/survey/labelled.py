"""Labelled fingerprints taken on the spot (`dungeon scan --label NAME --at X,Y,FLOOR`).

Each scan of this machine becomes one fingerprint at the given site-frame point, stored as a survey
of its own (format ``wifi-scan``, frame ``site``) and published like an import: merged into the
served version (newer fingerprints supersede older ones nearby, :mod:`dungeon.fingerprints.merge`).
``z`` is the median height of the site's fingerprints on that floor (0 when it has none).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dungeon.errors import InputError, NotFoundError
from dungeon.fingerprints.store import open_site_for_write, site_path
from dungeon.recordings.wifiscan import WifiScan
from dungeon.survey.ingest import ImportResult, publish_after
from dungeon.types import FingerprintTable


def parse_at(text: str) -> tuple[float, float, int]:
    """``"X,Y,FLOOR"`` (metres, metres, integer floor) -> (x, y, floor)."""
    parts = [p.strip() for p in text.split(",")]
    try:
        if len(parts) != 3:
            raise ValueError
        x, y, floor = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise InputError(f"expected X,Y,FLOOR (metres in the site frame, an integer floor), got {text!r}",
                         field="at") from None
    if not (np.isfinite(x) and np.isfinite(y)):
        raise InputError(f"X and Y must be finite, got {text!r}", field="at")
    return x, y, floor


def scans_table(scans: Sequence[WifiScan], x: float, y: float, z: float, floor: int) -> FingerprintTable:
    """One fingerprint per scan at (x, y, z) on ``floor``."""
    bssids = sorted({r.bssid for s in scans for r in s.readings})
    col = {b: i for i, b in enumerate(bssids)}
    rssi = np.full((len(scans), len(bssids)), np.nan)
    for i, s in enumerate(scans):
        for r in s.readings:
            rssi[i, col[r.bssid]] = r.rssi
    ssids = {r.bssid: r.ssid for s in scans for r in s.readings if r.ssid}
    return FingerprintTable(bssids, rssi=rssi, positions=np.tile([x, y, z], (len(scans), 1)),
                            floors=np.full(len(scans), floor), buildings=np.full(len(scans), -1),
                            times=np.array([s.time for s in scans]), ids=np.arange(len(scans)),
                            devices=[f"dungeon scan ({s.backend})" for s in scans], ssids=ssids)


def add_labelled_scans(data_dir: object, site: str, scans: Sequence[WifiScan], at: tuple[float, float, int],
                       label: str) -> ImportResult:
    """Store ``scans`` as labelled fingerprints at ``at`` in an existing site and publish them."""
    if not scans:
        raise InputError("no scans to store", field="count")
    if not site_path(data_dir, site).exists():  # type: ignore[arg-type]
        raise NotFoundError(f"no site {site!r} in the data directory: labelled scans are added to an existing "
                            "site (make it with `dungeon ingest` or `dungeon import`)", field="site")
    x, y, floor = at
    with open_site_for_write(data_dir, site, create=False) as store:  # type: ignore[arg-type]
        with store.transaction():
            have = store.load_table() if store.current_version() is not None else None
            on_floor = have.positions[have.floors == floor, 2] if have is not None else np.empty(0)
            z = float(np.median(on_floor)) if on_floor.size else 0.0
            table = scans_table(scans, x, y, z, floor)
            sid = store.add_survey(label, "wifi-scan", [], device=table.devices[0] if table.devices else "",
                                   start_utc=float(table.times.min()), end_utc=float(table.times.max()),
                                   frame="site", meta={"label": label, "at": [x, y, floor],
                                                       "backend": scans[0].backend})
            freqs = {r.bssid: r.freq_mhz for s in scans for r in s.readings if r.freq_mhz}
            ids = store.add_fingerprints(sid, table, freqs=freqs)
            version = publish_after(store, [sid], ids, f"scan {label} at {x:g},{y:g} floor {floor}")
    return ImportResult(site, [sid], len(table), len(table.bssids), version, "site")
