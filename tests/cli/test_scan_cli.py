"""`dungeon scan` as a user runs it: a real subprocess whose PATH holds one fake scanner printing a
recorded output (tests/helpers/scanners.py), against a running `dungeon serve` (tests/helpers/servers.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import httpx
import pytest

from dungeon.fingerprints.store import SiteStore
from tests.helpers.scanners import env_with, fake_bin
from tests.helpers.servers import serve
from tests.helpers.sites import make_site


def dungeon(path: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dungeon", *args], capture_output=True, text=True,
                          env=env_with(path), timeout=300)


def test_help_lists_the_backends(tmp_path):
    res = dungeon(str(tmp_path), "scan", "--help")
    assert res.returncode == 0
    for word in ("nmcli", "iw", "termux", "--server", "--follow", "--label", "--at"):
        assert word in res.stdout, word


def test_no_scanner_is_a_clear_error(tmp_path):
    res = dungeon(str(tmp_path), "scan")
    assert res.returncode == 3 and "Traceback" not in res.stderr
    assert "no WiFi scanner on this machine" in res.stderr and "termux-wifi-scaninfo" in res.stderr


def test_hidden_bssids_are_a_clear_error(tmp_path):
    res = dungeon(fake_bin(tmp_path, "termux-wifi-scaninfo", "termux_hidden.json"), "scan")
    assert res.returncode == 2 and "hides their BSSIDs" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.parametrize("tool", ["nmcli", "iw", "termux-wifi-scaninfo"])
def test_scan_prints_what_it_hears(tmp_path, tool):
    res = dungeon(fake_bin(tmp_path, tool), "scan", "--json")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    assert d["readings"][0]["bssid"] == "04:bd:88:e4:5f:60" if tool == "nmcli" else "04:bd:88:31:27:40"
    assert len(d["readings"]) == {"nmcli": 8, "iw": 4, "termux-wifi-scaninfo": 3}[tool]


def test_usage_errors(tmp_path):
    path = fake_bin(tmp_path, "nmcli")
    for args, word in ((("--label", "x"), "--at"), (("--follow",), "--server"),
                       (("--server", "http://127.0.0.1:9"), "--site"),
                       (("--label", "x", "--at", "1,2", "--site", "s"), "X,Y,FLOOR")):
        res = dungeon(path, "scan", *args)
        assert res.returncode == 2 and word in res.stderr and "Traceback" not in res.stderr, (args, res.stderr)


@pytest.mark.slow
def test_label_then_locate_and_follow_against_a_running_service(tmp_path, data_dir):
    make_site(data_dir, floors=(0,))
    nmcli = fake_bin(tmp_path, "nmcli")
    # labelled fingerprints of this machine's recorded scan, at a known point of the site
    res = dungeon(nmcli, "scan", "--label", "desk", "--at", "12.5,6,0", "--site", "demo", "--data-dir",
                  str(data_dir), "--count", "2", "--interval", "0", "--json")
    assert res.returncode == 0, res.stderr
    stored = json.loads(res.stdout)
    assert stored["fingerprints"] == 2 and stored["access_points"] == 8 and stored["version"] == 2
    with SiteStore.open(data_dir, "demo", readonly=True) as st:
        t = st.load_table()
        mine = t.survey_ids == stored["surveys"][0]
        assert mine.sum() == 2 and (t.positions[mine, :2] == [12.5, 6.0]).all() and (t.floors[mine] == 0).all()
        assert st.survey(stored["surveys"][0])["format"] == "wifi-scan"
    with serve(data_dir) as server:
        once = dungeon(nmcli, "scan", "--server", server.base, "--site", "demo", "--json")
        assert once.returncode == 0, once.stderr
        placed = json.loads(once.stdout)
        follow = dungeon(nmcli, "scan", "--server", server.base, "--site", "demo", "--follow", "--count", "3",
                         "--interval", "0", "--json")
        assert follow.returncode == 0, follow.stderr
        steps = [json.loads(ln) for ln in follow.stdout.splitlines()]
        after = httpx.get(f"{server.base}/api/v1/sites/demo/sessions/{steps[0]['session']}")
        text = dungeon(nmcli, "scan", "--server", server.base, "--site", "demo")
        unknown = dungeon(nmcli, "scan", "--server", server.base, "--site", "nosuch")
    # the service places this machine where its labelled scans were taken
    assert placed["status"] == "ok" and placed["readings"] == 8
    assert abs(placed["x"] - 12.5) < 1.0 and abs(placed["y"] - 6.0) < 1.0 and placed["floor"] == 0
    # --follow: one tracking session, one answer per scan, ended afterwards
    assert [s["index"] for s in steps] == [0, 1, 2] and len({s["session"] for s in steps}) == 1
    assert abs(steps[-1]["x"] - 12.5) < 1.5 and abs(steps[-1]["y"] - 6.0) < 1.5
    assert after.status_code == 404
    assert text.returncode == 0 and "demo: x 12." in text.stdout
    assert unknown.returncode == 3 and "HTTP 404" in unknown.stderr and "Traceback" not in unknown.stderr
