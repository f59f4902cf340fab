"""The recall dashboard, rendered by headless Chromium from the live server."""

from __future__ import annotations

import shutil
import subprocess

import cv2
import httpx
import numpy as np
import pytest

from service.web.dashboard import STYLE
from tests.service.conftest import ADMIN, CLIENT

DIM = 8
N = 20


def _chromium() -> str:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("Chromium is not installed (apt-get install -y chromium; scripts/setup.sh test does it)")
    return exe


def _pose(x: float, y: float) -> list[float]:
    return [1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, 0, 0, 0, 0, 1]


@pytest.fixture(scope="module")
def dashboard_map(live_server):
    """A map of a 20-place loop and a query drive whose last 5 descriptors point at the wrong places."""
    rng = np.random.default_rng(3)
    desc = rng.normal(size=(N, DIM))
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    xy = [(30 * np.cos(a), 30 * np.sin(a)) for a in np.linspace(0, 2 * np.pi, N, endpoint=False)]
    db = [{"window_index": i, "timestamp": i, "pose": _pose(*xy[i]), "descriptor": desc[i].tolist()} for i in range(N)]
    queries = [{"window_index": i, "timestamp": 100 + i, "pose": _pose(xy[i][0] + 1.0, xy[i][1]),
                "descriptor": desc[i if i < 15 else (i + 7) % N].tolist()} for i in range(N)]
    with httpx.Client(base_url=live_server.url, timeout=30) as http:
        http.post("/v1/admin/maps", json={"name": "dash"}, headers=ADMIN).raise_for_status()
        for name, role, places in (("db", "database", db), ("q", "query", queries)):
            http.post("/v1/admin/maps/dash/traversals", json={"name": name, "role": role}, headers=ADMIN).raise_for_status()
            http.post(f"/v1/admin/maps/dash/traversals/{name}/places", json={"places": places},
                      headers=ADMIN).raise_for_status()
    return live_server


def test_recall_report_counts_hits_and_misses(dashboard_map):
    r = httpx.get(f"{dashboard_map.url}/v1/maps/dash/metrics/recall", params={"traversal": "q"}, headers=CLIENT)
    rec = r.json()
    assert rec["evaluated"] == N and rec["recall"]["1"] == pytest.approx(75.0)
    # the 5 wrong descriptors each point 7 places away (> 9 m): found only once N reaches the true place
    assert rec["curve"] == sorted(rec["curve"]) and rec["curve"][-1] <= 100.0


def test_dashboard_page_renders_in_headless_chromium(dashboard_map, tmp_path):
    exe = _chromium()
    url = f"{dashboard_map.url}/v1/maps/dash/dashboard?traversal=q&api_key={CLIENT['X-API-Key']}"
    html = httpx.get(url).text
    assert html.count('class="hit"') == 15 and html.count('class="miss"') == 5 and "<script" not in html
    assert httpx.get(url.split("&api_key")[0]).status_code == 401

    out = tmp_path  # the screenshot stays there for a look: pytest keeps the last runs' tmp dirs
    shot = out / "dashboard.png"
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={out / 'profile'}",
           "--window-size=1200,900", "--hide-scrollbars", f"--screenshot={shot}", url]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (900, 1200)

    def pixels(hex_colour: str) -> int:
        bgr = np.array([int(hex_colour[i:i + 2], 16) for i in (5, 3, 1)])
        return int((np.abs(img.astype(int) - bgr).sum(axis=2) < 30).sum())

    # the SVG was drawn: hit and miss markers and the recall curve appear in their colours
    assert pixels(STYLE.hit) > 15 * 20 and pixels(STYLE.miss) > 5 * 20 and pixels(STYLE.database) > 200
