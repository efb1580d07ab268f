"""Fast paths for the hot endpoints' wire format (the same content as the Pydantic models in `schemas`).

* :func:`fast_scan` reads the common exact shape ``{"readings": [{"bssid": "..", "rssi": -61}, ...]}``
  (any JSON whitespace; numbers without exponent) with two compiled regular expressions instead of a
  JSON parser + model validation, applying the same rules as `schemas.ScanIn` (BSSID pattern, lower
  case, RSSI in [-120, 0], at most 2000 readings, no BSSID twice). Anything else (other keys,
  escapes, exponents, a rule broken) returns None and the caller falls back to the Pydantic model,
  so error messages stay the same.
* :func:`locate_json` writes a `schemas.LocateOut` answer as bytes directly (floats as Python's
  shortest round-trip repr, NaN/inf as null), with per-engine cached fragments (site/version head,
  neighbour positions, the floor-plan transform).
"""

from __future__ import annotations

import json
import re
from typing import Any

from dungeon.localize.base import Estimate

_WS = rb"[ \t\n\r]*"
_MAC = rb"[0-9A-Fa-f]{2}(?::[0-9A-Fa-f]{2}){5}"
_NUM = rb"-?(?:0|[1-9][0-9]*)(?:\.[0-9]+)?"


def _reading(capture: bool) -> bytes:
    mac, num = (b"(" + _MAC + b")", b"(" + _NUM + b")") if capture else (_MAC, _NUM)
    return (rb"\{" + _WS + rb'"bssid"' + _WS + b":" + _WS + b'"' + mac + b'"' + _WS + b"," + _WS
            + rb'"rssi"' + _WS + b":" + _WS + num + _WS + rb"\}")


_R = _reading(False)
_BODY = re.compile(_WS + rb"\{" + _WS + rb'"readings"' + _WS + b":" + _WS + rb"\[" + _WS
                   + b"(?:" + _R + b"(?:" + _WS + b"," + _WS + _R + b")*)?" + _WS + rb"\]" + _WS + rb"\}" + _WS)
_READING = re.compile(_reading(True))

MAX_READINGS = 2000  # schemas.ScanIn.readings max_length
_BSSIDS: dict[bytes, str] = {}  # raw BSSID bytes -> validated lower-case str (bounded)
_BSSIDS_MAX = 200_000


def fast_scan(body: bytes) -> dict[str, float] | None:
    """BSSID -> dBm for a body of the common exact shape that `ScanIn` accepts, else None."""
    if _BODY.fullmatch(body) is None:
        return None
    pairs = _READING.findall(body)
    if len(pairs) > MAX_READINGS:
        return None
    cache = _BSSIDS
    out: dict[str, float] = {}
    for mac, num in pairs:
        b = cache.get(mac)
        if b is None:
            b = mac.decode("ascii").lower()
            if len(cache) < _BSSIDS_MAX:
                cache[mac] = b
        v = float(num)
        if not -120.0 <= v <= 0.0:
            return None
        out[b] = v
    if len(out) != len(pairs):  # a BSSID twice: the model's error message
        return None
    return out


def num(v: Any) -> str:
    """A JSON number for a finite value, else ``null``."""
    v = float(v)
    return repr(v) if v - v == 0.0 else "null"


class WireCache:
    """Per-engine pre-encoded fragments (an engine is one site at one version)."""

    def __init__(self, site: str, version: int, positions: list[list[float]], row_of: dict[int, int]) -> None:
        self.head = '{"site":%s,"version":%d,' % (json.dumps(site), int(version))
        self.positions, self.row_of = positions, row_of
        self.nb_pos: dict[int, str] = {}
        self.strings: dict[str, str] = {}
        self.pixel: dict[int, tuple[float, ...]] = {}

    def neighbour_position(self, fid: int) -> str:
        """``{"x":..,"y":..,"z":..}`` of a database fingerprint, or ``null``."""
        s = self.nb_pos.get(fid)
        if s is None:
            r = self.row_of.get(fid)
            if r is None:
                s = "null"
            else:
                x, y, z = self.positions[r][:3]
                s = '{"x":%s,"y":%s,"z":%s}' % (num(x), num(y), num(z))
            self.nb_pos[fid] = s
        return s

    def string(self, text: str) -> str:
        """A JSON string (cached: reasons repeat)."""
        s = self.strings.get(text)
        if s is None:
            s = json.dumps(text)
            if len(self.strings) < 1000:
                self.strings[text] = s
        return s


def locate_json(w: WireCache, est: Estimate, heard: int, pixel_of: Any, neighbours: bool = True) -> bytes:
    """The `LocateOut` answer as JSON bytes; ``pixel_of(floor, x, y) -> (u, v)``."""
    nbs = ""
    if neighbours and est.neighbours:
        nb = w.neighbour_position
        nbs = ",".join(['{"fingerprint_id":%d,"signal_distance":%s,"weight":%s,"position":%s}'
                        % (n.fingerprint_id, num(n.signal_distance), num(n.weight), nb(int(n.fingerprint_id)))
                        for n in est.neighbours])
    if est.known:
        x, y, z = est.position.tolist()
        if z - z != 0.0:
            z = 0.0
        floor = int(est.floor)
        u, v = pixel_of(floor, x, y)
        s = ('%s"status":"ok","known":true,"position":{"x":%s,"y":%s,"z":%s},"pixel":{"u":%s,"v":%s},'
             '"floor":%d,"building":%d,"uncertainty_m":%s,"reason":%s,"aps_heard":%d,"aps_used":%d,"neighbours":[%s]}'
             % (w.head, num(x), num(y), num(z), num(u), num(v), floor, int(est.building), num(est.uncertainty_m),
                w.string(est.reason), heard, int(est.aps_used), nbs))
    else:
        s = ('%s"status":"unknown","known":false,"position":null,"pixel":null,"floor":null,"building":null,'
             '"uncertainty_m":null,"reason":%s,"aps_heard":%d,"aps_used":%d,"neighbours":[%s]}'
             % (w.head, w.string(est.reason), heard, int(est.aps_used), nbs))
    return s.encode()
