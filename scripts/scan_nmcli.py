#!/usr/bin/env python3
"""Laptop scanner: scan WiFi with NetworkManager (`nmcli`) and post each scan to a tracking session.

Usage::

    python scripts/scan_nmcli.py --server http://127.0.0.1:8765 --site S [--token T] [--interval 3]

Creates a session, prints the map-page URL that follows it (``/map/?site=S&session=ID``), then
every ``--interval`` seconds runs ``nmcli -t -f BSSID,SIGNAL,FREQ dev wifi list --rescan yes``
and posts the readings. ``nmcli`` reports SIGNAL as 0-100 %; it is mapped to dBm as
``signal / 2 - 100`` (NetworkManager's own inverse mapping), so expect a device offset against
fingerprints recorded by an Android phone. Standard library only; stop with Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import time
import urllib.error
import urllib.request

LINE = re.compile(r"^((?:[0-9A-Fa-f]{2}\\:){5}[0-9A-Fa-f]{2}):(\d+):(\d+)")


def parse_nmcli(text: str) -> list[dict]:
    """Readings from `nmcli -t -f BSSID,SIGNAL,FREQ dev wifi list` output (colons escaped)."""
    out, seen = [], set()
    for line in text.splitlines():
        m = LINE.match(line.strip())
        if not m:
            continue
        bssid = m.group(1).replace("\\:", ":").lower()
        if bssid in seen:
            continue
        seen.add(bssid)
        out.append({"bssid": bssid, "rssi": max(-120.0, min(0.0, int(m.group(2)) / 2.0 - 100.0))})
    return out


def scan() -> list[dict]:
    """One nmcli scan."""
    res = subprocess.run(["nmcli", "-t", "-f", "BSSID,SIGNAL,FREQ", "dev", "wifi", "list", "--rescan", "yes"],
                         capture_output=True, text=True, timeout=30)
    if res.returncode != 0:
        raise SystemExit(f"nmcli failed: {res.stderr.strip()}")
    return parse_nmcli(res.stdout)


def post(url: str, body: dict, token: str | None) -> dict:
    """POST JSON, return the decoded answer (exit with the server's message on an error)."""
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json",
                                          **({"Authorization": f"Bearer {token}"} if token else {})})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return json.loads(r.read() or b"{}")
    except urllib.error.HTTPError as exc:
        raise SystemExit(f"{exc.code}: {exc.read().decode(errors='replace')}") from None
    except urllib.error.URLError as exc:
        raise SystemExit(f"cannot reach {url}: {exc.reason}") from None


def main() -> int:
    ap = argparse.ArgumentParser(description="Scan WiFi with nmcli and post to a DungeonAssistant tracking session.")
    ap.add_argument("--server", default="http://127.0.0.1:8765")
    ap.add_argument("--site", required=True)
    ap.add_argument("--token", default=None)
    ap.add_argument("--interval", type=float, default=3.0)
    ap.add_argument("--count", type=int, default=0, help="stop after this many scans (0 = never)")
    a = ap.parse_args()
    if not shutil.which("nmcli"):
        print("nmcli not found (install NetworkManager)", file=sys.stderr)
        return 2
    base = f"{a.server.rstrip('/')}/api/v1/sites/{a.site}"
    sess = post(f"{base}/sessions", {"device": "nmcli"}, a.token)["session_id"]
    print(f"follow it on {a.server.rstrip('/')}/map/?site={a.site}&session={sess}")
    n = 0
    try:
        while not a.count or n < a.count:
            readings = scan()
            step = post(f"{base}/sessions/{sess}/scans", {"readings": readings, "time": time.time(), "device": "nmcli"}, a.token)
            p = step["smoothed"]["position"]
            where = "unknown" if p is None else f"x={p['x']:.1f} y={p['y']:.1f} floor={step['smoothed']['floor']}"
            print(f"{len(readings)} APs -> {where} ({step['smoothed']['status']})")
            n += 1
            time.sleep(a.interval)
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
