"""The map page in Debian's chromium (Playwright): replay a walk, the red dot ends where it should."""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from tests.helpers.browser import app_server, chromium_page
from tests.helpers.sites import make_site

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.fixture
def live_server(data_dir):
    """The app on a free loopback port, in a thread of this process."""
    make_site(data_dir, floors=(0, 1))
    with app_server(data_dir) as base:
        yield base


def test_replay_moves_the_dot_to_the_end_of_the_walk(live_server, tmp_path):
    limit = 60
    walk = httpx.get(f"{live_server}/api/v1/sites/demo/walk?limit={limit}", timeout=60).json()["scans"]
    info = httpx.get(f"{live_server}/api/v1/sites/demo", timeout=60).json()
    with chromium_page() as (page, errors):
        page.goto(f"{live_server}/map/?site=demo&speed=0&limit={limit}")
        page.wait_for_selector("body[data-ready='1']", timeout=20_000)
        assert page.locator("#floor option").count() == 2  # the floor selector offers both floors
        # no plan of its own: the page says why and which command makes one
        note = page.locator("#plannote")
        assert note.is_visible() and "dungeon map" in note.text_content() and "--map" in note.text_content()
        page.click("#replay")
        page.wait_for_selector("body[data-replay='done']", timeout=60_000)
        dot = page.locator("#dot")
        x, y = float(dot.get_attribute("data-x")), float(dot.get_attribute("data-y"))
        u, v = float(dot.get_attribute("data-u")), float(dot.get_attribute("data-v"))
        index = int(dot.get_attribute("data-index"))
        floor = int(dot.get_attribute("data-floor"))
        shown_floor = int(page.locator("#floor").input_value())
        # canvas really shows the plan with a red dot at (u, v)
        rgba = page.evaluate(
            "([u, v]) => Array.from(document.getElementById('map').getContext('2d')"
            ".getImageData(Math.round(u), Math.round(v), 1, 1).data)", [u, v])
        page.screenshot(path=str(tmp_path / "map.png"), full_page=True)
    assert not errors, errors
    assert index == len(walk) - 1
    last = walk[-1]
    err = np.hypot(x - last["truth"]["x"], y - last["truth"]["y"])
    assert err < 3.0, (x, y, last["truth"])
    assert floor == last["floor"] == shown_floor  # the page followed the walk onto its floor
    m = np.array(info["floorplans"][str(floor)]["world_to_pixel"])
    assert np.allclose(m[:2, :2] @ [x, y] + m[:2, 2], [u, v], atol=1e-6)
    assert rgba[0] > 200 and rgba[1] < 90 and rgba[2] < 90  # the dot is red
    assert (tmp_path / "map.png").stat().st_size > 10_000
    print(f"\nscreenshot: {tmp_path / 'map.png'}; dot error {err:.2f} m")
