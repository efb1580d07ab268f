"""The README's "A first session", run verbatim in a fresh folder, ends on a map page (Debian's chromium)
that draws the LiDAR floor plan's walls, the site's fingerprints and a replayed walk's moving dot.

Each command line of the section's code block is run as written (``.venv/bin/dungeon`` is this
interpreter's ``python -m dungeon``, shell globs expanded by bash); ``dungeon serve`` is started with
the README's arguments on a free port instead of 8765, and the page opened is the URL the README names.
"""

from __future__ import annotations

import io
import re
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

from tests.helpers.browser import chromium_page
from tests.helpers.servers import serve

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def first_session() -> tuple[list[str], str]:
    """The README's first-session command lines (continuations joined, comments cut) and the URL it opens."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    m = re.search(r"^## A first session\n.*?^```\n(.*?)^```", text, flags=re.S | re.M)
    assert m, "README.md has no code block under '## A first session'"
    lines, buf = [], ""
    for ln in m.group(1).splitlines():
        buf += ln.rstrip()[:-1] + " " if ln.rstrip().endswith("\\") else ln
        if not ln.rstrip().endswith("\\"):
            lines.append(buf)
            buf = ""
    url = re.search(r"open (http://\S+)", m.group(1))
    assert url, "the first session names no page to open"
    return [re.split(r"\s+#\s", ln, maxsplit=1)[0].strip() for ln in lines if ln.strip()], url.group(1)


def test_the_first_session_ends_on_a_map_with_walls_fingerprints_and_a_moving_dot(tmp_path):
    commands, url = first_session()
    assert commands[-1].startswith(".venv/bin/dungeon serve"), "the session ends by serving the map page"
    dungeon = f"{sys.executable} -m dungeon"
    for cmd in commands[:-1]:
        assert cmd.startswith(".venv/bin/dungeon "), cmd
        run = subprocess.run(["bash", "-c", cmd.replace(".venv/bin/dungeon", dungeon, 1)], cwd=tmp_path,
                             capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, f"{cmd}\n{run.stderr[-3000:]}"
        assert "Traceback" not in run.stderr, run.stderr
    serve_args = commands[-1].split()[2:]
    data_dir = tmp_path / "dungeon-data"  # the default data directory of commands run in tmp_path
    assert data_dir.is_dir()
    with serve(data_dir, *serve_args) as server:
        site = httpx.get(f"{server.base}/api/v1/sites").json()["sites"][0]["name"]
        info = httpx.get(f"{server.base}/api/v1/sites/{site}").json()
        plan_png = httpx.get(f"{server.base}/api/v1/sites/{site}/floorplan.png")
        page_url = re.sub(r"^http://[^/]+", server.base, url)
        page_url += ("&" if "?" in page_url else "?") + "speed=50"
        with chromium_page(height=900) as (page, errors):
            page.goto(page_url)
            page.wait_for_selector("body[data-ready='1']", timeout=90_000)
            # the plan image the page loaded: its size, and how many of its pixels are walls (dark)
            img = page.evaluate(
                """() => { const c = document.getElementById('map'); const d = c.getContext('2d')
                     .getImageData(0, 0, c.width, c.height).data; let dark = 0;
                   for (let i = 0; i < d.length; i += 4) if (d[i] < 80 && d[i + 1] < 80 && d[i + 2] < 80) dark++;
                   return {w: c.width, h: c.height, dark: dark}; }""")
            note_hidden = page.locator("#plannote").is_hidden()
            page.wait_for_selector("body[data-replay='done']", timeout=120_000)
            dot = page.locator("#dot")
            index = int(dot.get_attribute("data-index"))
            u, v = float(dot.get_attribute("data-u")), float(dot.get_attribute("data-v"))
            page.screenshot(path=str(tmp_path / "first-session.png"), full_page=True)
            # the same page without the replay: every fingerprint is a grey dot on the plan
            page.goto(f"{server.base}/map/?site={site}")
            page.wait_for_selector("body[data-ready='1']", timeout=90_000)
            shown = int(page.evaluate("document.body.dataset.fingerprints"))
            points = httpx.get(f"{server.base}/api/v1/sites/{site}/fingerprints").json()["points"]
            m = info["floorplans"][str((info["floors"] or [-1])[0])]["world_to_pixel"]
            uv = [[m[0][0] * p["x"] + m[0][1] * p["y"] + m[0][2], m[1][0] * p["x"] + m[1][1] * p["y"] + m[1][2]]
                  for p in points]
            greys = page.evaluate(
                """(uv) => { const c = document.getElementById('map').getContext('2d');
                   return uv.map(([u, v]) => Array.from(c.getImageData(Math.round(u), Math.round(v), 1, 1).data)); }""",
                uv)
    assert not errors, errors
    plan = info["floorplans"][str((info["floors"] or [-1])[0])]
    # the site's own LiDAR plan, not a stand-in, and the page says nothing is missing
    assert plan["source"] == "asset" and plan["missing"] is None, plan
    assert plan_png.headers["x-floorplan-source"] == "asset"
    assert note_hidden
    # the canvas is the plan image, and it has walls: dark pixels
    png = np.asarray(Image.open(io.BytesIO(plan_png.content)).convert("L"))
    assert (img["w"], img["h"]) == (png.shape[1], png.shape[0])
    assert (png < 80).sum() > 200, "the plan has no wall pixels"
    assert img["dark"] >= 0.8 * (png < 80).sum()
    # fingerprints drawn (grey), and a replayed walk moved the dot over the whole walk
    assert shown == len(points) == info["fingerprints"] >= 20
    grey = [90 <= r <= 170 and abs(r - b) < 25 and abs(r - g) < 25 for r, g, b, _ in greys]
    assert np.mean(grey) > 0.9, greys
    assert index >= 15 and 0 <= u < img["w"] and 0 <= v < img["h"]
    print(f"\nscreenshot: {tmp_path / 'first-session.png'}")

