"""The WiFi around this machine, read from the platform's own scanner (`dungeon scan`).

Three backends, each a command whose text output is parsed here:

- ``nmcli``: NetworkManager, ``nmcli -t -f BSSID,SSID,FREQ,SIGNAL device wifi list --rescan auto``.
  Terse output escapes ``:`` inside a field as ``\\:``. SIGNAL is a 0-100 % quality that
  NetworkManager derives from the supplicant's dBm linearly over -100..-40 dBm; it is mapped back
  as ``-100 + 0.6 * quality`` (so a reading is never stronger than -40 dBm here: expect a device
  offset against fingerprints recorded by an Android phone).
- ``iw``: ``iw dev`` for the wireless interface, then ``iw dev IF scan`` (needs root: without it
  the kernel's cached results, ``iw dev IF scan dump``). ``signal:`` is dBm.
- ``termux``: Android's Termux:API ``termux-wifi-scaninfo``: a JSON list of
  ``{"bssid", "ssid", "frequency_mhz", "rssi", ...}`` in dBm, or ``{"API_ERROR": ...}``.

Platforms that withhold BSSIDs (Android without location permission answers ``02:00:00:00:00:00``)
are refused with a message saying so: fingerprints are matched by BSSID.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

from dungeon.errors import InputError, NotFoundError, StageError

#: backend name -> the executable it needs
BACKENDS = {"nmcli": "nmcli", "iw": "iw", "termux": "termux-wifi-scaninfo"}
#: BSSIDs a platform answers when it hides the real ones
HIDDEN_BSSIDS = {"00:00:00:00:00:00", "02:00:00:00:00:00", "ff:ff:ff:ff:ff:ff"}
_MAC = re.compile(r"^[0-9a-f]{2}(:[0-9a-f]{2}){5}$")


@dataclass(frozen=True)
class Reading:
    """One access point heard: its BSSID (lower case), signal (dBm), SSID and frequency (MHz, 0 unknown)."""

    bssid: str
    rssi: float
    ssid: str = ""
    freq_mhz: int = 0


@dataclass(frozen=True)
class WifiScan:
    """One scan of this machine: when (UTC s), which backend, what was heard (strongest first)."""

    time: float
    backend: str
    readings: list[Reading] = field(default_factory=list)

    def as_body(self) -> dict:
        """The service's scan body: ``{"time", "device", "readings": [{"bssid", "rssi"}]}``."""
        return {"time": self.time, "device": f"dungeon scan ({self.backend})",
                "readings": [{"bssid": r.bssid, "rssi": r.rssi} for r in self.readings]}


#: runs a command, returns (exit code, stdout, stderr): injectable for recorded outputs
Runner = Callable[[Sequence[str]], tuple[int, str, str]]


def run_command(cmd: Sequence[str], timeout_s: float = 30.0) -> tuple[int, str, str]:
    """Run a scanner command (a real subprocess); (exit code, stdout, stderr)."""
    try:
        res = subprocess.run(list(cmd), capture_output=True, text=True, timeout=timeout_s)
    except FileNotFoundError:
        raise NotFoundError(f"{cmd[0]} is not installed", field="backend") from None
    except subprocess.TimeoutExpired:
        raise StageError(f"`{' '.join(cmd)}` did not answer within {timeout_s:g} s", field="backend") from None
    return res.returncode, res.stdout, res.stderr


def available(path: str | None = None) -> list[str]:
    """The backends whose executable is on ``PATH`` (default the environment's), in preference order."""
    p = os.environ.get("PATH", "") if path is None else path
    return [name for name, exe in BACKENDS.items() if shutil.which(exe, path=p)]


def choose_backend(wanted: str = "auto", path: str | None = None) -> str:
    """``wanted``, or the first available backend for ``auto``; a clear NotFoundError when there is none."""
    if wanted != "auto" and wanted not in BACKENDS:
        raise InputError(f"unknown backend {wanted!r}: expected auto, {', '.join(BACKENDS)}", field="backend")
    have = available(path)
    if wanted == "auto":
        if not have:
            raise NotFoundError(
                "no WiFi scanner on this machine: dungeon scan reads NetworkManager (nmcli), iw (Linux) or "
                "Termux:API's termux-wifi-scaninfo (Android); install one of them, or scan on a machine that has "
                "one (macOS and Windows hide BSSIDs from command-line tools)", field="backend")
        return have[0]
    if wanted not in have:
        raise NotFoundError(f"backend {wanted!r} needs `{BACKENDS[wanted]}`, which is not on PATH", field="backend")
    return wanted


def _split_terse(line: str) -> list[str]:
    """The fields of one ``nmcli -t`` line (``:`` separates, ``\\:`` and ``\\\\`` are escapes)."""
    out, cur, i = [], [], 0
    while i < len(line):
        c = line[i]
        if c == "\\" and i + 1 < len(line):
            cur.append(line[i + 1])
            i += 2
            continue
        if c == ":":
            out.append("".join(cur))
            cur = []
        else:
            cur.append(c)
        i += 1
    out.append("".join(cur))
    return out


def parse_nmcli(text: str) -> list[Reading]:
    """Readings from ``nmcli -t -f BSSID,SSID,FREQ,SIGNAL device wifi list`` output."""
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        f = _split_terse(line.strip())
        if len(f) != 4:
            raise InputError(f"expected 4 fields BSSID:SSID:FREQ:SIGNAL, got {len(f)}: {line!r}", path="nmcli", line=n)
        bssid, ssid, freq, signal = f
        try:
            quality = float(signal)
            mhz = int(float(freq.split()[0])) if freq.strip() else 0
        except ValueError:
            raise InputError(f"SIGNAL / FREQ not numbers: {line!r}", path="nmcli", line=n) from None
        out.append(Reading(bssid.lower(), round(-100.0 + 0.6 * max(0.0, min(100.0, quality)), 1), ssid, mhz))
    return out


def parse_iw_interfaces(text: str) -> list[str]:
    """The interface names of ``iw dev`` output."""
    return re.findall(r"^\s*Interface\s+(\S+)", text, flags=re.M)


def parse_iw(text: str) -> list[Reading]:
    """Readings from ``iw dev IF scan`` (or ``scan dump``) output: one ``BSS`` block per access point."""
    out: list[Reading] = []
    cur: dict | None = None

    def flush() -> None:
        if cur is not None and cur.get("rssi") is not None:
            out.append(Reading(cur["bssid"], cur["rssi"], cur.get("ssid", ""), cur.get("freq", 0)))

    for line in text.splitlines():
        m = re.match(r"^BSS ([0-9A-Fa-f:]{17})", line)
        if m:
            flush()
            cur = {"bssid": m.group(1).lower()}
            continue
        if cur is None:
            continue
        s = line.strip()
        if (m := re.match(r"^freq:\s*([\d.]+)", s)):
            cur["freq"] = int(float(m.group(1)))
        elif (m := re.match(r"^signal:\s*(-?[\d.]+)\s*dBm", s)):
            cur["rssi"] = float(m.group(1))
        elif s.startswith("SSID:") and "ssid" not in cur:
            cur["ssid"] = s[5:].strip()
    flush()
    return out


def parse_termux(text: str) -> list[Reading]:
    """Readings from ``termux-wifi-scaninfo`` output (JSON); its API_ERROR becomes a clear error."""
    try:
        data = json.loads(text or "null")
    except json.JSONDecodeError as exc:
        raise InputError(f"not JSON ({exc.msg} at line {exc.lineno})", path="termux-wifi-scaninfo") from None
    if isinstance(data, dict) and "API_ERROR" in data:
        raise StageError(f"Termux:API refused the scan: {data['API_ERROR']} (Android needs location on and "
                         "the Termux:API app's location permission to list WiFi)", field="backend")
    if not isinstance(data, list):
        raise InputError("expected a JSON list of access points", path="termux-wifi-scaninfo")
    out = []
    for i, ap in enumerate(data):
        try:
            out.append(Reading(str(ap["bssid"]).lower(), float(ap["rssi"]), str(ap.get("ssid") or ""),
                               int(ap.get("frequency_mhz") or 0)))
        except (KeyError, TypeError, ValueError):
            raise InputError(f"access point {i}: expected bssid and rssi, got {ap!r}",
                             path="termux-wifi-scaninfo", field="bssid") from None
    return out


def _checked(readings: list[Reading], backend: str) -> list[Reading]:
    """Readings with usable BSSIDs, strongest first, one per BSSID; the platform hiding them is an error."""
    if readings and all(r.bssid in HIDDEN_BSSIDS for r in readings):
        raise InputError(
            f"{backend} lists {len(readings)} networks but hides their BSSIDs ({readings[0].bssid}): fingerprints "
            "are matched by BSSID. On Android give Termux:API the location permission and turn location on; "
            "elsewhere scan as a user allowed to see them (e.g. root for iw)", field="bssid")
    best: dict[str, Reading] = {}
    for r in readings:
        if _MAC.match(r.bssid) and r.bssid not in HIDDEN_BSSIDS and -120.0 <= r.rssi <= 0.0:
            if r.bssid not in best or r.rssi > best[r.bssid].rssi:
                best[r.bssid] = r
    return sorted(best.values(), key=lambda r: -r.rssi)


def _scan_iw(run: Runner) -> list[Reading]:
    code, text, err = run(["iw", "dev"])
    if code != 0:
        raise StageError(f"`iw dev` failed: {err.strip() or text.strip()}", field="backend")
    ifaces = parse_iw_interfaces(text)
    if not ifaces:
        raise NotFoundError("iw finds no wireless interface on this machine", field="backend")
    code, text, err = run(["iw", "dev", ifaces[0], "scan"])
    if code != 0:  # an unprivileged user may not trigger a scan: the kernel's last results
        code2, text, err2 = run(["iw", "dev", ifaces[0], "scan", "dump"])
        if code2 != 0 or not text.strip():
            raise StageError(f"`iw dev {ifaces[0]} scan` failed ({err.strip()}) and there are no cached results: "
                             "run as root, or use nmcli", field="backend")
    return parse_iw(text)


def scan(backend: str = "auto", *, run: Runner = run_command, path: str | None = None,
         clock: Callable[[], float] = time.time) -> WifiScan:
    """One scan of the WiFi around this machine with ``backend`` (``auto``: the first available)."""
    name = choose_backend(backend, path)
    t = clock()
    if name == "iw":
        readings = _scan_iw(run)
    else:
        cmd = (["nmcli", "-t", "-f", "BSSID,SSID,FREQ,SIGNAL", "device", "wifi", "list", "--rescan", "auto"]
               if name == "nmcli" else ["termux-wifi-scaninfo"])
        code, text, err = run(cmd)
        if code != 0:
            raise StageError(f"`{' '.join(cmd)}` failed (exit {code}): {err.strip() or text.strip()}", field="backend")
        readings = parse_nmcli(text) if name == "nmcli" else parse_termux(text)
    readings = _checked(readings, name)
    if not readings:
        raise StageError(f"{name} heard no access point (is WiFi switched on?)", field="backend")
    return WifiScan(t, name, readings)
