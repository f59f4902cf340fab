"""The attacks of issue 20 replayed against a real ``gspr serve`` process: each must be refused with a 4xx naming
what is wrong, quickly, without the server's memory growing by more than a bounded amount."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path
from typing import Iterator

import httpx
import pytest

from tests.service.api import attacks
from tests.service.conftest import ADMIN, CLIENT, MSGPACK, LiveServer, serve_process

#: the most a hostile request may grow the server's resident memory (issue 20's target).
MAX_RSS_GROWTH_MB = 100
BODY_LIMIT = 16 * 1024 * 1024
MAP = "hard"


def rss_mb(pid: int, field: str = "VmRSS") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    raise KeyError(field)


def reset_peak(pid: int) -> None:
    """Set the process's peak RSS (VmHWM) back to its current RSS (Linux: ``5 > clear_refs``)."""
    Path(f"/proc/{pid}/clear_refs").write_text("5")


class Probe:
    """One hostile request with the server's peak RSS growth and the time it took."""

    def __init__(self, server: LiveServer):
        self.server = server

    def __call__(self, http: httpx.Client, method: str, url: str, **kw) -> tuple[httpx.Response, float, float]:
        reset_peak(self.server.pid)
        before = rss_mb(self.server.pid)
        start = time.perf_counter()
        r = http.request(method, url, **kw)
        took = time.perf_counter() - start
        return r, rss_mb(self.server.pid, "VmHWM") - before, took


@pytest.fixture(scope="module")
def server() -> Iterator[LiveServer]:
    root = Path(tempfile.mkdtemp(prefix="gspr-test-hard-"))
    with serve_process(root, GSPR_MAX_BODY_BYTES=str(BODY_LIMIT),
                       GSPR_PIPELINE_PRESET="lidar-only") as s:
        with httpx.Client(base_url=s.url, timeout=60) as http:
            assert http.post("/v1/admin/maps", json={"name": MAP}, headers=ADMIN).status_code == 201
        yield s
    shutil.rmtree(root, ignore_errors=True)


@pytest.fixture
def http(server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=60) as c:
        yield c


def _query(body: bytes) -> dict:
    return dict(content=body, headers={**CLIENT, "content-type": MSGPACK})


BOMBS = {
    "jpeg 30000^2": lambda: attacks.with_image(attacks.jpeg_declaring(30000, 30000)),
    "jpeg 60000^2": lambda: attacks.with_image(attacks.jpeg_declaring(60000, 60000)),
    "png labels 15000^2": lambda: attacks.with_labels(attacks.png_declaring(15000, 15000, grey=True)),
    "40 cameras of 4096x3072": lambda: attacks.many_cameras(40),
    "window over its pixel budget": attacks.over_pixel_budget,
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(BOMBS))
def test_decompression_bombs_are_refused_before_decoding(server, http, name):
    r, grown, took = Probe(server)(http, "POST", f"/v1/maps/{MAP}/queries", **_query(BOMBS[name]()))
    assert r.status_code == 422, r.text
    assert "limit" in r.json()["error"]["message"]
    assert grown <= MAX_RSS_GROWTH_MB, f"server RSS grew {grown:.0f} MB"
    assert took < 2.0


@pytest.mark.slow
def test_four_concurrent_bombs(server):
    import concurrent.futures

    body = attacks.with_image(attacks.jpeg_declaring(15000, 15000))
    reset_peak(server.pid)
    before = rss_mb(server.pid)
    with httpx.Client(base_url=server.url, timeout=60) as http, concurrent.futures.ThreadPoolExecutor(4) as pool:
        codes = list(pool.map(lambda _: http.post(f"/v1/maps/{MAP}/queries", **_query(body)).status_code, range(4)))
    assert codes == [422] * 4
    assert rss_mb(server.pid, "VmHWM") - before <= MAX_RSS_GROWTH_MB
