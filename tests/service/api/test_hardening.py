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
BODY_READ_TIMEOUT = 1.0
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
    with serve_process(root, GSPR_MAX_BODY_BYTES=str(BODY_LIMIT), GSPR_BODY_READ_TIMEOUT_SECONDS=str(BODY_READ_TIMEOUT),
                       GSPR_SQLITE_BUSY_TIMEOUT_SECONDS="2",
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


def _idempotency_rows(server: LiveServer) -> int:
    import sqlite3

    db = next(server.data_dir.glob(f"data-{server.port}/gspr.sqlite"))
    with sqlite3.connect(db) as conn:
        return conn.execute("SELECT count(*) FROM idempotency_keys").fetchone()[0]


UNAUTHENTICATED = [("POST", "/v1/admin/maps", {"Content-Type": "application/json"}),
                   ("POST", f"/v1/maps/{MAP}/queries:descriptor", {"Content-Type": "application/json"}),
                   ("POST", f"/v1/maps/{MAP}/queries", {"Content-Type": MSGPACK, "Idempotency-Key": "k1"}),
                   ("PUT", f"/v1/admin/maps/{MAP}/traversals/t/windows/0", {"Content-Type": MSGPACK,
                                                                             "X-API-Key": CLIENT["X-API-Key"]})]


@pytest.mark.slow
@pytest.mark.parametrize("method,path,headers", UNAUTHENTICATED, ids=[p for _, p, _ in UNAUTHENTICATED])
def test_unauthenticated_bodies_are_refused_before_they_are_read(server, method, path, headers):
    before = _idempotency_rows(server)
    reset_peak(server.pid)
    rss = rss_mb(server.pid)
    status, took = attacks.raw_request(server.url, method, path, headers, body_len=15 * 2**20)
    assert status == (403 if "X-API-Key" in headers else 401)
    assert took < 0.05, f"refused after {took * 1000:.0f} ms"
    assert rss_mb(server.pid, "VmHWM") - rss < 20
    assert _idempotency_rows(server) == before


@pytest.mark.slow
def test_healthz_answers_while_unauthenticated_bodies_arrive(server, http):
    import concurrent.futures

    def hostile(i: int) -> int:
        return attacks.raw_request(server.url, "POST", "/v1/admin/maps",
                                   {"Content-Type": "application/json", "Idempotency-Key": f"h{i}"},
                                   body_len=57 * 2**20)[0]

    with concurrent.futures.ThreadPoolExecutor(8) as pool:
        futures = [pool.submit(hostile, i) for i in range(32)]
        latencies = []
        while not all(f.done() for f in futures) or len(latencies) < 20:
            start = time.perf_counter()
            assert http.get("/healthz").status_code == 200
            latencies.append(time.perf_counter() - start)
        assert [f.result() for f in futures] == [401] * 32
    latencies.sort()
    assert latencies[int(0.99 * (len(latencies) - 1))] < 0.1, latencies[-5:]


@pytest.mark.slow
def test_a_body_that_stops_arriving_gets_408(server):
    status, took = attacks.raw_request(server.url, "POST", f"/v1/maps/{MAP}/queries",
                                       {**CLIENT, "Content-Type": MSGPACK}, body_len=1000, sent=10, timeout=10)
    assert status == 408 and took < BODY_READ_TIMEOUT + 2


@pytest.mark.slow
def test_large_json_documents_are_refused_from_the_header(server):
    status, took = attacks.raw_request(server.url, "POST", "/v1/admin/maps", {**ADMIN, "Content-Type": "application/json"},
                                       body_len=15 * 2**20)
    assert status == 413 and took < 0.05


def test_window_routes_are_the_ones_documented_with_a_window_body():
    """The body limits tell window bodies (large, decoded in a thread) from JSON documents by path: every
    route documented with a window body, and no other, must match."""
    from gspr_service.api.middleware import takes_window_body
    from gspr_service.main import create_app
    from tests.service.conftest import make_settings

    spec = create_app(make_settings(Path(tempfile.mkdtemp()))).openapi()
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            content = (op.get("requestBody") or {}).get("content", {})
            window = any("WindowWire" in str(c.get("schema")) for c in content.values())
            concrete = path.replace("{map}", "m").replace("{traversal}", "t").replace("{index}", "0")
            assert takes_window_body(concrete) == window, (method, path)


#: the SQLite busy timeout of the batch test's server: shorter than the batch takes to decode on any machine here
TIGHT_BUSY_TIMEOUT_S = 0.5


@pytest.fixture(scope="module")
def tight_server() -> Iterator[LiveServer]:
    root = Path(tempfile.mkdtemp(prefix="gspr-test-busy-"))
    with serve_process(root, GSPR_MAX_BODY_BYTES=str(BODY_LIMIT), GSPR_PIPELINE_PRESET="lidar-only",
                       GSPR_SQLITE_BUSY_TIMEOUT_SECONDS=str(TIGHT_BUSY_TIMEOUT_S)) as s:
        with httpx.Client(base_url=s.url, timeout=60) as http:
            assert http.post("/v1/admin/maps", json={"name": MAP}, headers=ADMIN).status_code == 201
        yield s
    shutil.rmtree(root, ignore_errors=True)


@pytest.mark.slow
def test_an_admin_batch_does_not_hold_the_write_lock_while_it_decodes(tight_server):
    """40 windows of large JPEGs decode for a second or more; client query submissions meanwhile must not wait on
    the database (a write lock held while decoding outlasts the server's short busy timeout and gives them 503)."""
    import threading

    server = tight_server
    http = httpx.Client(base_url=server.url, timeout=60)
    assert http.post(f"/v1/admin/maps/{MAP}/traversals", json={"name": "batch"}, headers=ADMIN).status_code == 201
    batch = attacks.ingest_batch(40)
    query = attacks.pack(attacks.query_wire())
    result: dict = {}

    def upload() -> None:
        with httpx.Client(base_url=server.url, timeout=120) as admin:
            start = time.perf_counter()
            result["batch"] = admin.post(f"/v1/admin/maps/{MAP}/traversals/batch/windows", content=batch,
                                         headers={**ADMIN, "content-type": MSGPACK})
            result["seconds"] = time.perf_counter() - start

    uploader = threading.Thread(target=upload)
    uploader.start()
    codes = []
    while uploader.is_alive():
        codes.append(http.post(f"/v1/maps/{MAP}/queries", **_query(query)).status_code)
        time.sleep(0.05)
    uploader.join()
    assert result["batch"].status_code == 202, result["batch"].text
    assert len(result["batch"].json()["windows"]) == 40
    assert result["seconds"] > TIGHT_BUSY_TIMEOUT_S, "the batch decoded faster than the busy timeout: it proves nothing"
    assert codes and set(codes) == {202}, codes
    http.close()


def test_api_keys_are_redacted_from_the_access_log(caplog):
    import logging

    from gspr_service.core.logs import install_redaction

    install_redaction()
    log = logging.getLogger("uvicorn.access")
    with caplog.at_level(logging.INFO, logger="uvicorn.access"):
        log.info('%s - "%s %s HTTP/%s" %d', "127.0.0.1:5", "GET",
                 "/v1/maps/m/dashboard?traversal=q&api_key=s3cret&radius=9", "1.1", 200)
    assert "s3cret" not in caplog.text
    assert "api_key=REDACTED&radius=9" in caplog.text


def test_metrics_can_be_put_behind_a_key(tmp_path):
    from tests.service.conftest import make_settings, running_client

    with running_client(make_settings(tmp_path, metrics_key="scrape-me")) as c:
        assert c.get("/metrics").status_code == 401
        assert c.get("/metrics", headers=CLIENT).status_code == 401
        assert c.get("/metrics", headers={"X-API-Key": "scrape-me"}).status_code == 200
        assert c.get("/metrics", headers=ADMIN).status_code == 200
        assert c.get("/healthz").status_code == 200


@pytest.mark.slow
def test_a_keyed_retry_right_after_the_answer_replays_it(server, http):
    """The record is stored before the answer is sent: the same keyed POST the moment a 202 (or 201) arrives
    replays it (the attack found 409s in 9 of 20 query retries and 8 of 10 map creations)."""
    from gspr.data.codec import encode_window
    from tests.factories import make_window

    for i in range(10):
        body = encode_window(make_window(seed=300 + i).as_query())
        keyed = {**CLIENT, "content-type": MSGPACK, "Idempotency-Key": f"at-once-{i}"}
        first = http.post(f"/v1/maps/{MAP}/queries", content=body, headers=keyed)
        again = http.post(f"/v1/maps/{MAP}/queries", content=body, headers=keyed)
        assert (first.status_code, again.status_code) == (202, 202), again.text
        assert again.headers["idempotent-replayed"] == "true" and again.json()["id"] == first.json()["id"]
        keyed = {**ADMIN, "Idempotency-Key": f"map-at-once-{i}"}
        made = http.post("/v1/admin/maps", json={"name": f"at-once-{i}"}, headers=keyed)
        remade = http.post("/v1/admin/maps", json={"name": f"at-once-{i}"}, headers=keyed)
        assert (made.status_code, remade.status_code) == (201, 201) and remade.headers["idempotent-replayed"] == "true"
