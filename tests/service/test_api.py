"""The HTTP API through the ASGI app (httpx ASGITransport): locate, batch, sites, floor plans, tracking."""

from __future__ import annotations

import io

import httpx
import numpy as np
import pytest
from PIL import Image

from dungeon.fingerprints.store import SiteStore
from dungeon.service.app import create_app
from dungeon.service.settings import ServiceSettings
from tests.helpers.sites import BSSIDS, make_site, scan_json, walk_scans

pytestmark = pytest.mark.anyio


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"


@pytest.fixture
def site(data_dir):
    return make_site(data_dir)


def client(data_dir, **kw) -> httpx.AsyncClient:
    app = create_app(ServiceSettings(data_dir=data_dir, version_check_s=0.0, **kw))
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test")


async def test_locate_a_surveyed_scan(data_dir, site):
    row = 37
    async with client(data_dir) as c:
        r = await c.post("/api/v1/sites/demo/locate", json=scan_json(site.bssids, site.rssi[row]))
        assert r.status_code == 200, r.text
        body = r.json()
        info = (await c.get("/api/v1/sites/demo")).json()
    assert body["status"] == "ok" and body["known"] is True and body["version"] == 1
    p = np.array([body["position"][k] for k in "xyz"])
    assert np.linalg.norm(p[:2] - site.positions[row, :2]) < 3.0
    assert body["floor"] == site.floors[row]
    assert body["uncertainty_m"] > 0
    assert body["aps_heard"] == int(np.isfinite(site.rssi[row]).sum())
    assert body["neighbours"] and all(n["position"] is not None for n in body["neighbours"])
    # the pixel is the floor plan's world_to_pixel applied to the position
    m = np.array(info["floorplans"][str(body["floor"])]["world_to_pixel"])
    u, v, _ = m @ [p[0], p[1], 1.0]
    assert body["pixel"]["u"] == pytest.approx(u) and body["pixel"]["v"] == pytest.approx(v)


async def test_unknown_scan_is_explicit(data_dir, site):
    async with client(data_dir) as c:
        r = await c.post("/api/v1/sites/demo/locate", json={"readings": [{"bssid": "aa:aa:aa:aa:aa:aa", "rssi": -50}]})
        empty = await c.post("/api/v1/sites/demo/locate", json={"readings": []})
    for resp in (r, empty):
        assert resp.status_code == 200
        b = resp.json()
        assert b["status"] == "unknown" and b["known"] is False
        assert b["position"] is None and b["uncertainty_m"] is None and b["pixel"] is None


async def test_batch_matches_single(data_dir, site):
    rows = [0, 50, 100, 200]
    async with client(data_dir) as c:
        batch = await c.post("/api/v1/sites/demo/locate/batch",
                             json={"scans": [scan_json(site.bssids, site.rssi[i]) for i in rows]})
        singles = [(await c.post("/api/v1/sites/demo/locate", json=scan_json(site.bssids, site.rssi[i]))).json()
                   for i in rows]
    assert batch.status_code == 200, batch.text
    res = batch.json()["results"]
    assert len(res) == len(rows)
    for a, b in zip(res, singles):
        assert a["position"] == pytest.approx(b["position"]) and a["floor"] == b["floor"]


async def test_sites_info_and_rendered_floorplan(data_dir, site):
    async with client(data_dir) as c:
        sites = (await c.get("/api/v1/sites")).json()["sites"]
        info = (await c.get("/api/v1/sites/demo")).json()
        png0 = await c.get("/api/v1/sites/demo/floorplan.png?floor=0")
        png1 = await c.get("/api/v1/sites/demo/floorplan.png?floor=1")
    assert [s["name"] for s in sites] == ["demo"]
    assert info["floors"] == [0, 1] and info["current_version"] == 1
    assert info["fingerprints"] == len(site) and info["access_points"] == len(BSSIDS)
    assert info["extent"]["min"][0] == pytest.approx(site.positions[:, 0].min())
    assert info["extent"]["max"][1] == pytest.approx(site.positions[:, 1].max())
    assert [v["id"] for v in info["versions"]] == [1]
    for resp in (png0, png1):
        assert resp.status_code == 200 and resp.headers["content-type"] == "image/png"
        assert resp.headers["x-floorplan-source"] == "rendered"
        im = Image.open(io.BytesIO(resp.content))
        assert im.size == (info["floorplans"]["0"]["width"], info["floorplans"]["0"]["height"])
    # every fingerprint position falls inside the rendered image, and is drawn (a grey dot)
    m = np.array(info["floorplans"]["0"]["world_to_pixel"])
    im = np.asarray(Image.open(io.BytesIO(png0.content)).convert("L"))
    for x, y, _ in site.positions[::25]:
        u, v, _ = m @ [x, y, 1]
        assert 0 <= u < im.shape[1] and 0 <= v < im.shape[0]
        assert im[int(v), int(u)] < 200
    # the stand-in says why the site has no plan and which command makes one
    for f in ("0", "1"):
        why = info["floorplans"][f]["missing"]
        assert why.startswith("No floor plan") and "imported fingerprint tables" in why
        assert "dungeon map REC --out maps/demo" in why and "--map maps/demo" in why


async def test_fingerprints_endpoint(data_dir, site):
    async with client(data_dir) as c:
        every = (await c.get("/api/v1/sites/demo/fingerprints")).json()
        one = (await c.get("/api/v1/sites/demo/fingerprints?floor=1")).json()
        none = await c.get("/api/v1/sites/nosuch/fingerprints")
    assert every["version"] == 1 and len(every["points"]) == len(site)
    assert [p["x"] for p in every["points"]] == pytest.approx(site.positions[:, 0].tolist(), abs=1e-3)
    assert len(one["points"]) == int((site.floors == 1).sum()) > 0 and {p["floor"] for p in one["points"]} == {1}
    assert none.status_code == 404


def test_missing_reason_names_the_cause():
    from dungeon.service.floorplan import missing_reason

    ms = {"id": 1, "format": "multiscan+wifi-csv", "meta": {}}
    assert "survey 1 (MultiScan) was ingested without a LiDAR map" in missing_reason("lab", [ms])
    mapped = {**ms, "meta": {"map_dir": "/m"}}
    assert "no plan was drawn from it" in missing_reason("lab", [mapped])
    assert "imported fingerprint tables" in missing_reason("lab", [{"id": 1, "format": "uji", "meta": {}}])


async def test_stored_floorplan_asset_is_used(data_dir, site):
    img = Image.new("RGB", (400, 200), "white")
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    w2p = [[10.0, 0.0, 0.0], [0.0, -10.0, 200.0], [0.0, 0.0, 1.0]]
    with SiteStore.open(data_dir, "demo") as st:
        st.put_asset("floorplan.png", buf.getvalue(), "image/png", {"world_to_pixel": w2p})
    async with client(data_dir) as c:
        png = await c.get("/api/v1/sites/demo/floorplan.png")
        r = (await c.post("/api/v1/sites/demo/locate", json=scan_json(site.bssids, site.rssi[10]))).json()
    assert png.headers["x-floorplan-source"] == "asset" and png.content == buf.getvalue()
    assert r["pixel"]["u"] == pytest.approx(10 * r["position"]["x"])
    assert r["pixel"]["v"] == pytest.approx(200 - 10 * r["position"]["y"])


async def test_new_version_is_served_and_rollback(data_dir, site):
    async with client(data_dir) as c:
        v1 = (await c.post("/api/v1/sites/demo/locate", json=scan_json(site.bssids, site.rssi[300]))).json()
        with SiteStore.open(data_dir, "demo") as st:
            members = st.members()
            table = st.load_table()
            v2 = st.publish(members[table.floors == 0], "floor 0 only")
        r2 = (await c.post("/api/v1/sites/demo/locate", json=scan_json(site.bssids, site.rssi[300]))).json()
        with SiteStore.open(data_dir, "demo") as st:
            st.rollback(1)
        r3 = (await c.post("/api/v1/sites/demo/locate", json=scan_json(site.bssids, site.rssi[300]))).json()
    assert site.floors[300] == 1
    assert v1["version"] == 1 and v1["floor"] == 1
    assert r2["version"] == v2 and r2["floor"] == 0  # floor 1 is not in version 2
    assert r3["version"] == 1 and r3["floor"] == 1


async def test_tracking_session_smooths_a_walk(data_dir, site):
    times, truth, bodies = walk_scans(seed=11)
    async with client(data_dir) as c:
        s = await c.post("/api/v1/sites/demo/sessions", json={"device": "test"})
        assert s.status_code == 201
        sid = s.json()["session_id"]
        raw, smooth = [], []
        for b in bodies:
            r = await c.post(f"/api/v1/sites/demo/sessions/{sid}/scans", json=b)
            assert r.status_code == 200, r.text
            step = r.json()
            raw.append([step["raw"]["position"]["x"], step["raw"]["position"]["y"]])
            smooth.append([step["smoothed"]["position"]["x"], step["smoothed"]["position"]["y"]])
        track = (await c.get(f"/api/v1/sites/demo/sessions/{sid}")).json()
        back = await c.post(f"/api/v1/sites/demo/sessions/{sid}/scans", json={**bodies[0], "time": times[0] - 100})
        gone = await c.delete(f"/api/v1/sites/demo/sessions/{sid}")
        after = await c.post(f"/api/v1/sites/demo/sessions/{sid}/scans", json=bodies[0])
    e_raw = np.linalg.norm(np.array(raw) - truth, axis=1)
    e_smooth = np.linalg.norm(np.array(smooth) - truth, axis=1)
    assert e_smooth.mean() < e_raw.mean()
    assert track["scans"] == len(bodies) and len(track["track"]) == len(bodies)
    assert back.status_code == 422 and "time order" in back.json()["detail"]
    assert gone.status_code == 204 and after.status_code == 404


class FakeClock:
    """A session store's clock the test moves by hand (no real sleeps)."""

    def __init__(self, t: float = 1_700_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.mark.parametrize("store", ["memory", "sqlite"])
async def test_sessions_expire_and_are_bounded(data_dir, site, store):
    app = create_app(ServiceSettings(data_dir=data_dir, version_check_s=0.0, session_ttl_s=60.0, max_sessions=3,
                                     sessions=store))
    clock = app.state.sessions.store.clock = FakeClock()
    base = "/api/v1/sites/demo/sessions"
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test") as c:
        ids = [(await c.post(base)).json()["session_id"] for _ in range(4)]
        first = await c.get(f"{base}/{ids[0]}")  # evicted: the table holds 3
        kept = [(await c.get(f"{base}/{i}")).status_code for i in ids[1:]]
        clock.t += 59.0  # idle 59 s of 60: alive; a scan makes it fresh again
        scan = await c.post(f"{base}/{ids[3]}/scans", json=scan_json(site.bssids, site.rssi[5], time=10.0))
        clock.t += 59.0  # the others idle 118 s now, ids[3] only 59 s
        alive = await c.get(f"{base}/{ids[3]}")
        stale = await c.get(f"{base}/{ids[1]}")
        clock.t += 2.0  # ids[3] idle 61 s
        expired = await c.get(f"{base}/{ids[3]}")
        late = await c.post(f"{base}/{ids[3]}/scans", json=scan_json(site.bssids, site.rssi[6], time=20.0))
    assert first.status_code == 404 and kept == [200, 200, 200]
    assert scan.status_code == 200 and alive.status_code == 200
    assert stale.status_code == 404 and expired.status_code == 404 and "expired" in expired.json()["detail"]
    assert late.status_code == 404


async def test_walk_for_replay(data_dir, site):
    async with client(data_dir) as c:
        w = (await c.get("/api/v1/sites/demo/walk?limit=50")).json()
    scans = w["scans"]
    assert len(scans) == 50
    assert all(a["time"] <= b["time"] for a, b in zip(scans, scans[1:]))
    fid = scans[-1]["fingerprint_id"]
    with SiteStore.open(data_dir, "demo", readonly=True) as st:
        t = st.load_table()
    row = int(np.nonzero(t.ids == fid)[0][0])
    assert scans[-1]["truth"]["x"] == pytest.approx(t.positions[row, 0])
    assert len(scans[-1]["readings"]) == int(np.isfinite(t.rssi[row]).sum())


async def test_healthz_and_openapi(data_dir):
    async with client(data_dir) as c:
        h = await c.get("/healthz")
        o = await c.get("/api/v1/openapi.json")
        page = await c.get("/map/")
        js = await c.get("/map/map.js")
    assert h.json() == {"status": "ok"}
    paths = o.json()["paths"]
    for p in ("/api/v1/sites/{site}/locate", "/api/v1/sites/{site}/locate/batch", "/api/v1/sites/{site}/sessions",
              "/api/v1/sites/{site}/surveys", "/api/v1/sites/{site}/rollback", "/api/v1/sites/{site}/floorplan.png"):
        assert p in paths
    assert page.status_code == 200 and "<canvas" in page.text
    assert js.status_code == 200
    for text in (page.text, js.text):  # nothing loaded from elsewhere (no CDN)
        assert "http://" not in text and "https://" not in text and "//cdn" not in text
