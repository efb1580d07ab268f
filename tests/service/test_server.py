"""The real server: `dungeon serve` (uvicorn) on 127.0.0.1, spoken to over HTTP, with real data."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from tests.helpers.servers import free_port, serve

EQUAD = "dungeonassistant/equad01_dataset.csv"


def dungeon(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dungeon", *args], capture_output=True, text=True, timeout=60)


@pytest.fixture
def server(data_dir):
    """`dungeon serve` on a free loopback port (a process of its own); its base URL."""
    with serve(data_dir) as running:
        yield running.base


def test_real_server_upload_locate_publish_rollback(server, data_dir, shared_data):
    made = dungeon("token", "create", "--name", "test", "--data-dir", str(data_dir), "--json")
    assert made.returncode == 0, made.stderr
    token = json.loads(made.stdout)["token"]
    auth = {"Authorization": f"Bearer {token}"}
    equad: Path = shared_data / EQUAD
    with httpx.Client(base_url=server, timeout=60) as c:
        assert c.get("/api/v1/sites").json() == {"sites": []}
        with open(equad, "rb") as fh:
            up = c.post("/api/v1/sites/equad/surveys", headers=auth, data={"format": "dungeon-csv"},
                        files={"table": (equad.name, fh, "text/csv")})
        assert up.status_code == 201, up.text
        assert up.json()["version"] == 1 and up.json()["fingerprints"] > 1800
        # the acceptance command's body, as curl sends it
        r = c.post("/api/v1/sites/equad/locate", content=b'{"readings":[{"bssid":"04:bd:88:1c:33:60","rssi":-61}]}',
                   headers={"content-type": "application/json"})
        assert r.status_code == 200, r.text
        b = r.json()
        assert b["site"] == "equad" and b["version"] == 1
        assert b["status"] in ("ok", "unknown")
        if b["known"]:
            assert b["pixel"] is not None and b["uncertainty_m"] > 0
        # a row of the table itself is located near where it was recorded
        info = c.get("/api/v1/sites/equad").json()
        walk = c.get("/api/v1/sites/equad/walk?limit=20").json()["scans"]
        near = c.post("/api/v1/sites/equad/locate", json={"readings": walk[10]["readings"]}).json()
        t = walk[10]["truth"]
        assert ((near["position"]["x"] - t["x"]) ** 2 + (near["position"]["y"] - t["y"]) ** 2) ** 0.5 < 10
        for k in range(3):
            assert info["extent"]["min"][k] <= near["position"]["xyz"[k]] <= info["extent"]["max"][k]
        # the same file again is refused, the site unchanged
        with open(equad, "rb") as fh:
            again = c.post("/api/v1/sites/equad/surveys", headers=auth, files={"table": (equad.name, fh)})
        assert again.status_code == 409 and "already imported" in again.json()["detail"]
        # rebuild -> version 2, roll back -> version 1
        v2 = c.post("/api/v1/sites/equad/versions", headers=auth, json={"note": "rebuild"})
        assert v2.status_code == 201 and v2.json()["version"] == 2
        assert c.post("/api/v1/sites/equad/locate", json={"readings": walk[10]["readings"]}).json()["version"] == 2
        # merging a survey that is already served is refused with a reason, nothing published
        m = c.post("/api/v1/sites/equad/versions", headers=auth, json={"merge": 1})
        assert m.status_code == 409 and "already in the current version" in m.json()["detail"]
        bad = c.post("/api/v1/sites/equad/versions", headers=auth, json={"surveys": [99]})
        assert bad.status_code == 404
        rb = c.post("/api/v1/sites/equad/rollback", headers=auth, json={"version": 1})
        assert rb.status_code == 200
        info = c.get("/api/v1/sites/equad").json()
        assert info["current_version"] == 1 and [v["id"] for v in info["versions"]] == [1, 2]
        assert c.post("/api/v1/sites/equad/rollback", json={"version": 1}).status_code == 401
        assert c.get("/api/v1/openapi.json").status_code == 200
    listed = dungeon("token", "list", "--data-dir", str(data_dir), "--json")
    assert json.loads(listed.stdout)["tokens"][0]["name"] == "test" and token not in listed.stdout


def test_serve_refuses_a_missing_data_dir(tmp_path):
    r = dungeon("serve", "--data-dir", str(tmp_path / "nope"), "--port", str(free_port()))
    assert r.returncode != 0 and "does not exist" in r.stderr and "Traceback" not in r.stderr
