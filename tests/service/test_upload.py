"""Maintainer upload of a survey's two recordings (simulated WiFi CSV + zipped MultiScan folder)."""

from __future__ import annotations

import io
import zipfile

import httpx
import pytest

from dungeon.fingerprints.store import SiteStore
from dungeon.service.app import create_app
from dungeon.service.settings import ServiceSettings
from dungeon.service.tokens import TokenStore

pytestmark = pytest.mark.anyio


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture(scope="module")
def day0(tmp_path_factory):
    from dungeon.simulate.scenario import simulate_scenario

    sc = simulate_scenario(tmp_path_factory.mktemp("sim"), seed=3, days=(0,), minutes=0.5)
    return sc.days[0]


def zipped(folder) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(folder.iterdir()):
            z.write(f, f"{folder.name}/{f.name}")
    return buf.getvalue()


@pytest.mark.slow
async def test_upload_recordings_creates_and_publishes_the_first_survey(data_dir, day0):
    token, _ = TokenStore(data_dir).create("ops")
    auth = {"Authorization": f"Bearer {token}"}
    app = create_app(ServiceSettings(data_dir=data_dir, version_check_s=0.0))
    files = {"wifi": (day0.wifi_csv.name, day0.wifi_csv.read_bytes()), "multiscan": ("rec.zip", zipped(day0.recording))}
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t", timeout=300) as c:
        r = await c.post("/api/v1/sites/sim/surveys", headers=auth, files=files, data={"tz": "America/New_York"})
        assert r.status_code == 201, r.text
        body = r.json()
        assert body["frame"] == "site" and body["version"] == 1 and body["fingerprints"] > 5
        again = await c.post("/api/v1/sites/sim/surveys", headers=auth, files=files)
        assert again.status_code == 409, again.text
        # a wrong timezone moves the WiFi capture hours away from the camera: refused, site unchanged
        bad = await c.post("/api/v1/sites/other/surveys", headers=auth, files=files, data={"tz": "Asia/Tokyo"})
        assert 400 <= bad.status_code < 500 and "overlap" in bad.text.lower(), bad.text
        surveys = (await c.get("/api/v1/sites/sim/surveys", headers=auth)).json()["surveys"]
        info = (await c.get("/api/v1/sites/sim")).json()
    assert [s["format"] for s in surveys] == ["multiscan+wifi-csv"]
    assert info["fingerprints"] == body["fingerprints"] and info["current_version"] == 1
    assert not (data_dir / "other.sqlite").exists()
    with SiteStore.open(data_dir, "sim", readonly=True) as st:
        assert len(st.load_table()) == body["fingerprints"]


def zipped_tree(folder) -> bytes:
    """A folder with its sub-folders (a Stray Scanner dataset has depth/ and confidence/), zipped."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(folder.rglob("*")):
            if f.is_file():
                z.write(f, f"{folder.name}/{f.relative_to(folder)}")
    return buf.getvalue()


async def test_upload_a_stray_scanner_recording_with_its_start(data_dir, tmp_path):
    """An App Store app's export without a date: refused (4xx, nothing written) until `lidar_start` is sent."""
    from dungeon.simulate.scenario import simulate_scenario

    d = simulate_scenario(tmp_path / "sim", seed=3, days=(0,), minutes=0.5, walk={"fps": 2.0},
                          building={"width": 30.0, "depth": 20.0, "corridors_x": 1, "corridors_y": 2},
                          lidar_app="strayscanner").days[0]
    token, _ = TokenStore(data_dir).create("ops")
    auth = {"Authorization": f"Bearer {token}"}
    app = create_app(ServiceSettings(data_dir=data_dir, version_check_s=0.0))
    files = {"wifi": (d.wifi_csv.name, d.wifi_csv.read_bytes()), "multiscan": ("stray.zip", zipped_tree(d.recording))}
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t", timeout=300) as c:
        r = await c.post("/api/v1/sites/lab/surveys", headers=auth, files=files, data={"tz": "America/New_York"})
        assert 400 <= r.status_code < 500 and "--lidar-start" in r.text, r.text
        assert not (data_dir / "lab.sqlite").exists()
        r = await c.post("/api/v1/sites/lab/surveys", headers=auth, files=files,
                         data={"tz": "America/New_York", "lidar_start": d.lidar_start})
        assert r.status_code == 201, r.text
        body = r.json()
    assert body["lidar_app"] == "strayscanner" and body["lidar_clock"]["method"] == "given_start"
    assert body["frame"] == "site" and body["version"] == 1 and body["fingerprints"] > 5
