"""The recall dashboard, rendered by headless Chromium from the live server."""

from __future__ import annotations

import re
import shutil
import subprocess

import cv2
import httpx
import numpy as np
import pytest

from gspr_service.web.dashboard import STYLE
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


def test_index_page_lists_maps_and_links_query_traversals(dashboard_map):
    key = CLIENT["X-API-Key"]
    r = httpx.get(f"{dashboard_map.url}/v1/dashboard", params={"api_key": key})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    row = re.search(r"<tr><td rowspan=\"2\">dash</td>.*?</tr>(<tr>.*?</tr>)", r.text)
    assert row, r.text
    # the database traversal is listed with its 20 places; the query traversal links to its page, key carried
    assert "<td>db</td><td>database</td><td class=\"num\">20</td>" in row.group(0)
    assert f'<a href="/v1/maps/dash/dashboard?traversal=q&amp;api_key={key}">q</a></td><td>query</td>' in r.text
    assert "<script" not in r.text
    assert httpx.get(f"{dashboard_map.url}/v1/dashboard").status_code == 401


def test_dashboard_page_shows_each_query(dashboard_map):
    url = f"{dashboard_map.url}/v1/maps/dash/dashboard?traversal=q&api_key={CLIENT['X-API-Key']}"
    html = httpx.get(url).text
    rows = re.findall(r'<tr class="q-(\w+)">(.*?)</tr>', html)
    assert [cls for cls, _ in rows] == ["hit"] * 15 + ["miss"] * 5
    cells = [re.findall(r"<td[^>]*>(.*?)</td>", row) for _, row in rows]
    # window, place, rank, top-1 score, metres off: a hit's top-1 is its own place, 1 m from the query
    assert cells[0][0] == "0" and cells[0][2] == "1" and cells[0][3] == "1.000" and cells[0][4] == "1.0"
    # a miss's top-1 is the place 7 along the 30 m loop: the chord, seen from the query 1 m east of its place
    for i, (window, _, rank, score, off, _) in enumerate(cells[15:], start=15):
        q = np.array([30 * np.cos(i * 2 * np.pi / N) + 1.0, 30 * np.sin(i * 2 * np.pi / N)])
        top = np.array([30 * np.cos((i + 7) % N * 2 * np.pi / N), 30 * np.sin((i + 7) % N * 2 * np.pi / N)])
        assert window == str(i) and score == "1.000" and rank != "1"
        assert float(off) == pytest.approx(np.linalg.norm(top - q), abs=0.05)
    # the curve stops at the database size (20 places), not at recall_curve_max_n (25)
    assert 'data-points="20"' in html and "N up to the 20 database places" in html
    # the map has metre ticks on both axes and a scale bar
    assert len(re.findall(r'class="tick-x"', html)) >= 3 and len(re.findall(r'class="tick-y"', html)) >= 3
    assert 'id="scale-bar"' in html and re.search(r">\d+ m</text></g>", html)
    assert '<a href="/v1/dashboard?api_key=' in html
    # the pose check is offered, not run: these places were posted without geometry, so it says why
    assert "pose error (m)" not in html and "/v1/maps/dash/dashboard?traversal=q&amp;verify=true&amp;api_key=" in html
    verified = httpx.get(url + "&verify=true").text
    assert "pose error (m)" in verified and "Verify each query" not in verified
    assert verified.count("<td title=\"no geometry stored for the query place\">") == N


def _longest_runs(mask: np.ndarray) -> np.ndarray:
    """Per row of a boolean image, the longest run of True pixels."""
    out = np.zeros(mask.shape[0], dtype=int)
    for r, row in enumerate(mask):
        edges = np.flatnonzero(np.diff(np.concatenate(([0], row.astype(np.int8), [0]))))
        if len(edges):
            out[r] = int((edges[1::2] - edges[0::2]).max())
    return out


def _screenshot(exe: str, url: str, shot, size: tuple[int, int]) -> np.ndarray:
    """Headless Chromium's screenshot of ``url`` (it stays in pytest's tmp dir for a look)."""
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run",
           f"--user-data-dir={shot.parent / 'profile'}", f"--window-size={size[0]},{size[1]}", "--hide-scrollbars",
           f"--screenshot={shot}", url]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (size[1], size[0])
    return img


def test_index_page_renders_in_headless_chromium(dashboard_map, tmp_path):
    img = _screenshot(_chromium(), f"{dashboard_map.url}/v1/dashboard?api_key={CLIENT['X-API-Key']}",
                      tmp_path / "index.png", (1000, 700))
    # the maps table was laid out (its rules: a header and at least the two rows of map "dash") and the query
    # traversal's link is drawn in the browser's link blue
    grey = np.abs(img.astype(int) - np.array([0xdd] * 3)).sum(axis=2) < 12
    assert int((_longest_runs(grey) > 200).sum()) >= 3
    link_blue = np.abs(img.astype(int) - np.array([0xee, 0, 0])).sum(axis=2) < 60  # BGR of #0000ee
    assert int(link_blue.sum()) >= 10  # one letter, "q", and its underline


def test_dashboard_page_renders_in_headless_chromium(dashboard_map, tmp_path):
    exe = _chromium()
    url = f"{dashboard_map.url}/v1/maps/dash/dashboard?traversal=q&api_key={CLIENT['X-API-Key']}"
    html = httpx.get(url).text
    assert html.count('class="hit"') == 15 and html.count('class="miss"') == 5 and "<script" not in html
    assert httpx.get(url.split("&api_key")[0]).status_code == 401

    img = _screenshot(exe, url, tmp_path / "dashboard.png", (1200, 1600))

    def pixels(hex_colour: str) -> int:
        bgr = np.array([int(hex_colour[i:i + 2], 16) for i in (5, 3, 1)])
        return int((np.abs(img.astype(int) - bgr).sum(axis=2) < 30).sum())

    # the SVG was drawn: hit and miss markers and the recall curve appear in their colours
    assert pixels(STYLE.hit) > 15 * 20 and pixels(STYLE.miss) > 5 * 20 and pixels(STYLE.database) > 200

    def near(hex_colour: str, tol: int = 12) -> np.ndarray:
        bgr = np.array([int(hex_colour[i:i + 2], 16) for i in (5, 3, 1)])
        return np.abs(img.astype(int) - bgr).sum(axis=2) < tol

    # the map's axes: one long horizontal and one long vertical line in the axis colour (text never makes
    # runs that long), at least the plot frame's width and height less the margins
    plot_w, plot_h = STYLE.width - 2 * STYLE.margin, STYLE.height - 2 * STYLE.margin
    axis = near(STYLE.axis)
    assert _longest_runs(axis).max() >= 0.95 * plot_w
    assert _longest_runs(axis.T).max() >= 0.95 * plot_h
    # the per-query table was laid out: a ruled row per query (20) plus its header, each wider than the
    # recall curve's grid lines drawn in the same grey
    rules = _longest_runs(near("#dddddd")) > plot_w + 40
    assert int(rules.sum()) >= N + 1, int(rules.sum())
