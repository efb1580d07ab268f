"""Bulk (numpy) parsing of MS Indoor 2020 trace bytes: compact WiFi rows and IMU arrays.

Used by :mod:`dungeon.recordings.ms_trace`. The bulk parsers return ``None`` when a file is not in
the plain shape they handle (odd rows, anything invalid); the caller then parses it row by row,
which also words the error. On plain files they give exactly what the row-by-row parser gives.
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dungeon.recordings.wifi_csv import BSSID_RE
from dungeon.types import Reading, Scan

_WIFI = b"TYPE_WIFI\t"
_WAYPOINT = b"TYPE_WAYPOINT\t"
_NUM = rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?"


@dataclass
class WifiRows:
    """The WiFi readings of one trace as arrays (one entry per reading); scans are row ranges."""

    scan_times: np.ndarray  # (S,) float64 UTC s
    scan_starts: np.ndarray  # (S+1,) int64 row offsets
    devices: list[str]  # (S,)
    bssids: list[str]  # distinct lower-case BSSIDs
    bssid_idx: np.ndarray  # (N,) int64 into bssids
    ssids: list[str]  # distinct SSIDs
    ssid_idx: np.ndarray  # (N,) int64 into ssids
    rssi: np.ndarray  # (N,) float64 dBm
    freq: np.ndarray  # (N,) int64 MHz, -1 when unknown
    last_seen: np.ndarray  # (N,) float64 UTC s, NaN when unknown

    @property
    def n_scans(self) -> int:
        """Number of scans."""
        return len(self.scan_times)

    def scans(self) -> list[Scan]:
        """The rows as :class:`Scan` objects (built on demand: they are large)."""
        bl = np.asarray(self.bssids + [""], dtype=object)[self.bssid_idx].tolist()
        sl = np.asarray(self.ssids + [""], dtype=object)[self.ssid_idx].tolist()
        fl = [None if f < 0 else f for f in self.freq.tolist()]
        ll = [None if x != x else x for x in self.last_seen.tolist()]
        readings = list(map(Reading, bl, self.rssi.tolist(), sl, fl, ll))
        st = self.scan_starts.tolist()
        return [Scan(time=t, readings=tuple(readings[st[i]:st[i + 1]]), device=self.devices[i])
                for i, t in enumerate(self.scan_times.tolist())]

    @classmethod
    def from_scans(cls, scans: Sequence[Scan]) -> "WifiRows":
        """Arrays from :class:`Scan` objects."""
        bss: dict[str, int] = {}
        ss: dict[str, int] = {}
        bi, si, rs, fq, ls, starts = [], [], [], [], [], [0]
        for s in scans:
            for r in s.readings:
                bi.append(bss.setdefault(r.bssid, len(bss)))
                si.append(ss.setdefault(r.ssid, len(ss)))
                rs.append(r.rssi)
                fq.append(-1 if r.freq is None else r.freq)
                ls.append(np.nan if r.last_seen is None else r.last_seen)
            starts.append(len(bi))
        return cls(
            scan_times=np.asarray([s.time for s in scans], dtype=float), scan_starts=np.asarray(starts, dtype=np.int64),
            devices=[s.device for s in scans], bssids=list(bss), bssid_idx=np.asarray(bi, dtype=np.int64),
            ssids=list(ss), ssid_idx=np.asarray(si, dtype=np.int64), rssi=np.asarray(rs, dtype=float),
            freq=np.asarray(fq, dtype=np.int64), last_seen=np.asarray(ls, dtype=float),
        )


class _Lines:
    """Line spans of a byte buffer and the position of each line's first tab."""

    def __init__(self, data: bytes):
        arr = np.frombuffer(data, dtype=np.uint8)
        self.n = len(arr)
        self.arr = np.concatenate((arr, np.zeros(256, dtype=np.uint8)))  # padded: windows never run off
        nl = np.flatnonzero(arr == 10)
        self.starts = np.concatenate(([0], nl + 1)).astype(np.int64)
        self.ends = np.concatenate((nl, [self.n])).astype(np.int64)
        # first tab: at the width of the first row's time field on nearly every row; found one by one elsewhere
        first = data.find(b"\n#") if data[:1] == b"#" else -1
        row0 = data.find(b"\n", first + 1) + 1 if first >= 0 else 0
        while 0 < row0 < self.n and data[row0:row0 + 1] == b"#":
            row0 = data.find(b"\n", row0) + 1
        w0 = max(data.find(b"\t", row0) - row0, 0)
        self.ft = np.minimum(self.starts + w0, self.ends)
        miss = np.flatnonzero(self.arr[self.ft] != 9)
        if len(miss) > 5000:
            tabs = np.concatenate((np.flatnonzero(arr == 9), [self.n]))
            self.ft = tabs[np.searchsorted(tabs, self.starts)]
        else:
            for i in miss.tolist():
                j = data.find(b"\t", int(self.starts[i]), int(self.ends[i]))
                self.ft[i] = j if j >= 0 else self.ends[i]
        self.has_tab = (self.ft < self.ends) & (self.arr[self.starts] != ord("#"))

    def typed(self, marker: bytes) -> np.ndarray:
        """Indices of the lines whose second field is ``marker`` (which ends with a tab)."""
        cand = np.flatnonzero(self.has_tab & (self.arr[self.ft + 1] == marker[0]) & (self.arr[self.ft + 6] == marker[5]))
        if not len(cand):
            return cand
        win = self.arr[self.ft[cand, None] + 1 + np.arange(len(marker))]
        return cand[(win == np.frombuffer(marker, dtype=np.uint8)).all(axis=1)]

    def gather(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fields [a, b) (at most 250 bytes) as a zero-padded (n, W) uint8 array, and the inside mask."""
        w = int((b - a).max()) if len(a) else 0
        inside = np.arange(w)[None, :] < (b - a)[:, None]
        g = np.lib.stride_tricks.sliding_window_view(self.arr, max(w, 1))[a][:, :w] * inside
        return g, inside


def _horner(g: np.ndarray, inside: np.ndarray) -> np.ndarray:
    d = g.astype(np.int64) - 48
    w = g.shape[1]
    if w and inside[:, -1].all():  # every field has the full width
        return d @ (10 ** np.arange(w - 1, -1, -1, dtype=np.int64))
    v = np.zeros(len(g), dtype=np.int64)
    for j in range(w):
        v = np.where(inside[:, j], v * 10 + d[:, j], v)
    return v


def _digits(lines: _Lines, a: np.ndarray, b: np.ndarray, *, optional: bool) -> np.ndarray | None:
    """ASCII-digit fields as int64 (-1 where not all digits if ``optional``); None when unsure."""
    if not len(a):
        return np.zeros(0, dtype=np.int64)
    L = b - a
    if L.max() > 18 or (not optional and L.min() < 1):
        return None
    g, inside = lines.gather(a, b)
    if (g >= 128).any():
        return None  # non-ASCII: str.isdigit / int() accept more than ASCII digits
    isd = ((g >= 48) & (g <= 57)) | ~inside
    ok = isd.all(axis=1) & (L > 0)
    if not optional and not ok.all():
        return None
    return np.where(ok, _horner(g, inside), -1)


def _unique(lines: _Lines, a: np.ndarray, b: np.ndarray) -> tuple[list[bytes], np.ndarray] | None:
    """Distinct byte strings of fields [a, b) and each field's index among them."""
    L = b - a
    if not len(L):
        return [], np.zeros(0, dtype=np.int64)
    if L.max() > 250:
        return None
    g, _ = lines.gather(a, b)
    w8 = -(-g.shape[1] // 8) * 8
    if w8 != g.shape[1]:
        g = np.concatenate((g, np.zeros((len(g), w8 - g.shape[1]), dtype=np.uint8)), axis=1)
    words = g.view(np.uint64)  # (n, w8 / 8): the bytes 8 at a time
    if w8 <= 8 and int(L.max()) <= 7:  # exact: the bytes and the length packed in 64 bits
        h = (words[:, 0] if w8 else np.zeros(len(L), np.uint64)) | (L.astype(np.uint64) << np.uint64(56))
        exact = True
    else:  # a 64-bit hash, checked below
        h = L.astype(np.uint64)
        with np.errstate(over="ignore"):
            for j in range(words.shape[1]):
                h = (h ^ words[:, j]) * np.uint64(0x100000001B3)
        exact = False
    _, first, inv = np.unique(h, return_index=True, return_inverse=True)
    inv = inv.reshape(-1).astype(np.int64)
    rep = first[inv]
    if not exact and not ((L == L[rep]).all() and (words == words[rep]).all()):
        return None  # a hash collision: let the row parser decide
    return [g[i, :n].tobytes() for i, n in zip(first.tolist(), L[first].tolist())], inv


def _first_last(keys: np.ndarray, vals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct keys in first-occurrence order and the value at each key's last occurrence."""
    u, first = np.unique(keys, return_index=True)
    _, last_rev = np.unique(keys[::-1], return_index=True)
    order = np.argsort(first)
    return u[order], vals[len(keys) - 1 - last_rev][order]


def fast_wifi(
    data: bytes, device: str,
) -> tuple[WifiRows, dict[str, int], list[tuple[int, int, int]], int | None, int | None] | None:
    """(rows, BSSID -> MHz, waypoint (line index, start, end), first WiFi line index, its time) or None."""
    lines = _Lines(data)
    wl = lines.typed(_WIFI)
    wp = lines.typed(_WAYPOINT)
    if data.count(b"\tTYPE_W") != len(wl) + len(wp):
        return None  # markers elsewhere in a line (or in comments): the row parser decides
    arr = lines.arr
    s = lines.starts[wl]
    e = lines.ends[wl].copy()
    while True:  # rstrip("\r")
        m = (e > s) & (arr[np.maximum(e - 1, 0)] == 13)
        if not m.any():
            break
        e[m] -= 1
    if len(wl) and (e - s).max() > 250:
        return None
    g, _ = lines.gather(s, e)
    flat = np.flatnonzero(g == 9)  # row-major: each row's tabs in order (g is 0 past the row's end)
    rows = flat // max(g.shape[1], 1)
    tabs = np.concatenate((s[rows] + flat % max(g.shape[1], 1), [lines.n]))  # the WiFi rows' tabs, a sentinel
    nt = np.bincount(rows, minlength=len(wl))
    t1 = np.cumsum(nt)
    t0 = t1 - nt
    if len(wl) and nt.min() < 5:
        return None
    seven = nt >= 6
    r = t1 - np.where(seven, 4, 3)
    tp = lambda k: tabs[np.minimum(k, len(tabs) - 1)]  # noqa: E731
    t = _digits(lines, s, tabs[t0], optional=False)
    if t is None or (len(t) > 1 and (np.diff(t) < 0).any()):
        return None
    b_u = _unique(lines, tp(r) + 1, tp(r + 1))
    ss_u = _unique(lines, tp(t0 + 1) + 1, tp(r))
    rs_u = _unique(lines, tp(r + 1) + 1, tp(r + 2))
    fq_u = _unique(lines, tp(r + 2) + 1, np.where(seven, tp(r + 3), e))
    seen = _digits(lines, np.where(seven, tp(r + 3) + 1, e), e, optional=True)
    if b_u is None or ss_u is None or rs_u is None or fq_u is None or seen is None:
        return None
    low: dict[str, int] = {}
    bmap = []
    for raw in b_u[0]:
        text = raw.decode("utf-8", errors="replace")
        if not BSSID_RE.match(text):
            return None
        bmap.append(low.setdefault(text.lower(), len(low)))
    rvals = []
    for raw in rs_u[0]:
        try:
            v = float(raw.decode("utf-8", errors="replace"))
        except ValueError:
            return None
        if not -120 <= v <= 0:
            return None
        rvals.append(v)
    fvals = []
    for raw in fq_u[0]:
        text = raw.decode("utf-8", errors="replace")
        if text.isdigit() and not text.isascii():
            return None
        fvals.append(int(text) if text.isdigit() else -1)
    bidx = np.asarray(bmap, dtype=np.int64)[b_u[1]] if len(wl) else np.zeros(0, np.int64)
    freq = np.asarray(fvals, dtype=np.int64)[fq_u[1]] if len(wl) else np.zeros(0, np.int64)
    rssi = np.asarray(rvals, dtype=float)[rs_u[1]] if len(wl) else np.zeros(0)
    n = len(t)
    starts = np.concatenate(([0], np.flatnonzero(np.diff(t) != 0) + 1, [n])) if n else np.zeros(1, np.int64)
    bss = list(low)
    rows = WifiRows(
        scan_times=t[starts[:-1]] / 1000.0, scan_starts=starts.astype(np.int64), devices=[device] * (len(starts) - 1),
        bssids=bss, bssid_idx=bidx, ssids=[x.decode("utf-8", errors="replace") for x in ss_u[0]], ssid_idx=ss_u[1],
        rssi=rssi, freq=freq, last_seen=np.where(seen >= 0, seen / 1000.0, np.nan),
    )
    freqs: dict[str, int] = {}
    known = freq >= 0
    if known.any():
        ks, vs = _first_last(bidx[known], freq[known])
        freqs = {bss[k]: v for k, v in zip(ks.tolist(), vs.tolist())}
    wps = list(zip(wp.tolist(), lines.starts[wp].tolist(), lines.ends[wp].tolist()))
    return rows, freqs, wps, (int(wl[0]) if n else None), (int(t[0]) if n else None)


def fast_imu(data: bytes, types: Sequence[str]) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
    """IMU rows by type, parsed in bulk (None when unsure: the row parser decides)."""
    if b"\r" in data:
        return None
    lines = _Lines(data)
    out = {}
    for name in types:
        tb = name.encode()
        idx = lines.typed(tb + b"\t")
        if data.count(b"\t" + tb + b"\t") != len(idx):
            return None  # the type name elsewhere in a row: the row parser decides
        if not len(idx):
            continue
        a, e = lines.starts[idx].tolist(), lines.ends[idx].tolist()
        block = b"\n".join([data[i:j] for i, j in zip(a, e)])
        if not re.fullmatch(rb"(?:\d{1,15}\t" + re.escape(tb) + rb"(?:\t" + _NUM + rb")+\n?)*", block):
            return None
        block = block.replace(b"\t" + tb, b"")
        try:
            vals = np.loadtxt(io.BytesIO(block), delimiter="\t", dtype=float, ndmin=2)
        except ValueError:  # ragged rows
            return None
        out[name] = (int(idx[0]), vals[:, 0].astype(np.int64), np.ascontiguousarray(vals[:, 1:]))
    return {k: (v[1], v[2]) for k, v in sorted(out.items(), key=lambda kv: kv[1][0])}  # in file order
