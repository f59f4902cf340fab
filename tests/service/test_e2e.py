"""End to end over real HTTP against ``gspr serve`` in its own process."""

from __future__ import annotations

import socket

import httpx
import numpy as np
import pytest

from tests.service.conftest import ADMIN, CLIENT

DIM = 8


def _unit(v):
    return (v / np.linalg.norm(v)).astype(np.float32)


def test_ingest_a_drive_then_find_the_right_place_first(live_server):
    rng = np.random.default_rng(42)
    n = 12
    descriptors = [_unit(rng.normal(size=DIM)) for _ in range(n)]
    with httpx.Client(base_url=live_server.url, timeout=30) as http:
        assert http.post("/v1/admin/maps", json={"name": "e2e", "description": "tiny drive"}, headers=ADMIN).status_code == 201
        assert http.post("/v1/admin/maps/e2e/traversals", json={"name": "drive-1"}, headers=ADMIN).status_code == 201
        places = [{"window_index": i, "window_id": f"drive-1/{i}", "timestamp": 100.0 + i,
                   "pose": [1, 0, 0, 5.0 * i, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "descriptor": d.tolist()}
                  for i, d in enumerate(descriptors)]
        r = http.post("/v1/admin/maps/e2e/traversals/drive-1/places", json={"places": places}, headers=ADMIN)
        assert r.json() == {"created": n, "unchanged": 0}
        # resending the drive (a retry) changes nothing
        assert http.post("/v1/admin/maps/e2e/traversals/drive-1/places", json={"places": places},
                         headers=ADMIN).json() == {"created": 0, "unchanged": n}
        assert http.get("/v1/admin/maps/e2e", headers=ADMIN).json()["searchable"] == n

        for i in (0, 5, 11):
            noisy = descriptors[i] + 0.05 * rng.normal(size=DIM)
            r = http.post("/v1/maps/e2e/queries:descriptor", json={"descriptor": noisy.tolist(), "k": 3}, headers=CLIENT)
            assert r.status_code == 200
            hits = r.json()["places"]
            assert len(hits) == 3 and hits[0]["window_index"] == i and hits[0]["traversal"] == "drive-1"
            assert hits[0]["pose"][3] == pytest.approx(5.0 * i) and hits[0]["timestamp"] == pytest.approx(100.0 + i)
            assert hits[0]["distance"] <= hits[1]["distance"] <= hits[2]["distance"]
            place = http.get(f"/v1/maps/e2e/places/{hits[0]['place_id']}", headers=CLIENT).json()
            assert place["window_id"] == f"drive-1/{i}"

        # without the pipeline installed a window query is refused with a clear reason, not queued forever
        ready = http.get("/readyz").json()
        if not ready["checks"]["model"]["ok"]:
            r = http.post("/v1/maps/e2e/queries", content=b"\x80", headers={**CLIENT, "content-type": "application/msgpack"})
            assert r.status_code == 503 and r.json()["error"]["field"] == "model"


def _raw_request(port: int, head: bytes, body_chunks=()) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        s.sendall(head)
        for chunk in body_chunks:
            s.sendall(chunk)
        data = b""
        while b"\r\n\r\n" not in data or len(data) < data.index(b"\r\n\r\n") + 4 + _length(data):
            part = s.recv(65536)
            if not part:
                break
            data += part
        return data


def _length(data: bytes) -> int:
    for line in data.split(b"\r\n\r\n")[0].split(b"\r\n"):
        if line.lower().startswith(b"content-length:"):
            return int(line.split(b":")[1])
    return 0


def test_413_before_reading_a_body_declared_too_large(live_server):
    # headers promise a gigabyte that never comes: the answer must come without waiting for it
    head = (b"POST /v1/maps/e2e/queries HTTP/1.1\r\nHost: x\r\nContent-Type: application/msgpack\r\n"
            b"X-API-Key: " + CLIENT["X-API-Key"].encode() + b"\r\nContent-Length: 1000000000\r\n\r\n")
    reply = _raw_request(live_server.port, head)
    assert reply.startswith(b"HTTP/1.1 413")
    assert b'"field":"body"' in reply.replace(b" ", b"")


def test_413_while_streaming_a_body_without_length(live_server):
    chunk = b"x" * 8192

    def body():
        for _ in range(live_server.max_body_bytes // len(chunk) + 4):
            yield chunk

    with httpx.Client(base_url=live_server.url, timeout=30) as http:
        r = http.post("/v1/maps/e2e/queries", content=body(), headers={**CLIENT, "content-type": "application/msgpack"})
        assert r.status_code == 413 and r.json()["error"]["field"] == "body"
        small = http.post("/v1/admin/maps", json={"name": "after-413"}, headers=ADMIN)
        assert small.status_code == 201  # the server is fine afterwards
