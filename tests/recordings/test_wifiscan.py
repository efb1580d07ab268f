"""The scanner backends of `dungeon scan` on recorded outputs of nmcli, iw and Termux:API, run as real
subprocesses (fake executables on PATH that print the recordings, tests/helpers/scanners.py)."""

from __future__ import annotations

import pytest

from dungeon.errors import InputError, NotFoundError, StageError
from dungeon.recordings import wifiscan as ws
from tests.helpers.scanners import RECORDED, fake_bin


def _text(name: str) -> str:
    return (RECORDED / name).read_text(encoding="utf-8")


def test_nmcli_terse_output():
    r = ws.parse_nmcli(_text("nmcli.txt"))
    assert len(r) == 8
    assert r[0] == ws.Reading("04:bd:88:31:27:40", round(-100 + 0.6 * 72, 1), "AirPennNet", 2462)
    assert r[5].ssid == "Printer:Lab 2" and r[5].bssid == "4e:89:b0:77:2d:7f"  # escaped colons
    assert r[6].ssid == "" and r[6].freq_mhz == 5745  # a hidden SSID
    assert r[7].rssi == -40.0  # 100 % is NetworkManager's -40 dBm ceiling


def test_nmcli_bad_line_names_the_line():
    with pytest.raises(InputError, match=r"nmcli:2: .*4 fields"):
        ws.parse_nmcli("04\\:BD\\:88\\:31\\:27\\:40:AirPennNet:2462 MHz:72\ngarbage\n")


def test_iw_scan_output():
    r = ws.parse_iw(_text("iw_scan.txt"))
    assert [(x.bssid, x.rssi, x.freq_mhz, x.ssid) for x in r] == [
        ("04:bd:88:31:27:40", -57.0, 2462, "AirPennNet"), ("04:bd:88:31:27:50", -68.0, 5180, "AirPennNet"),
        ("04:bd:88:84:b5:40", -74.0, 2412, "AirPennNet"), ("62:45:b1:0a:11:02", -88.0, 5745, "")]
    assert ws.parse_iw_interfaces(_text("iw_dev.txt")) == ["wlp2s0"]


def test_termux_output_and_its_refusals():
    r = ws.parse_termux(_text("termux.json"))
    assert [(x.bssid, x.rssi) for x in r] == [("04:bd:88:31:27:40", -55.0), ("04:bd:88:31:27:41", -56.0),
                                              ("04:bd:88:84:b5:50", -81.0)]
    with pytest.raises(StageError, match="Location needs to be enabled"):
        ws.parse_termux(_text("termux_api_error.json"))


@pytest.mark.parametrize("tool,backend,first,n", [
    ("nmcli", "nmcli", ("04:bd:88:e4:5f:60", -40.0), 8),
    ("iw", "iw", ("04:bd:88:31:27:40", -57.0), 4),
    ("termux-wifi-scaninfo", "termux", ("04:bd:88:31:27:40", -55.0), 3),
])
def test_scan_runs_the_backend_found_on_path(tmp_path, monkeypatch, tool, backend, first, n):
    monkeypatch.setenv("PATH", fake_bin(tmp_path, tool))
    assert ws.available() == [backend]
    sc = ws.scan("auto", clock=lambda: 1700000000.0)
    assert sc.backend == backend and sc.time == 1700000000.0 and len(sc.readings) == n
    assert (sc.readings[0].bssid, sc.readings[0].rssi) == first  # strongest first
    assert [r.rssi for r in sc.readings] == sorted((r.rssi for r in sc.readings), reverse=True)
    body = sc.as_body()
    assert body["readings"][0] == {"bssid": first[0], "rssi": first[1]} and backend in body["device"]


def test_iw_as_root_triggers_a_scan(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", fake_bin(tmp_path, "iw", iw_root=True))
    assert len(ws.scan("iw").readings) == 4


def test_hidden_bssids_are_refused_with_the_reason(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", fake_bin(tmp_path, "termux-wifi-scaninfo", "termux_hidden.json"))
    with pytest.raises(InputError, match="hides their BSSIDs .*location permission"):
        ws.scan()


def test_no_scanner_says_which_ones_are_looked_for(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(NotFoundError, match="nmcli.*iw.*termux-wifi-scaninfo"):
        ws.scan()
    with pytest.raises(NotFoundError, match="needs `nmcli`"):
        ws.scan("nmcli")
    with pytest.raises(InputError, match="unknown backend 'netsh'"):
        ws.scan("netsh")
