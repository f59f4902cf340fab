"""Idempotency-Key: the same key and body replay the first response; another body is refused."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

from sqlalchemy import func, select

from gspr.data.codec import encode_window
from gspr_service.store.models import Job, Map
from tests.factories import make_window
from tests.service.conftest import ADMIN, CLIENT, CLIENT_KEY, MSGPACK


def _count(client, model, *where):
    with client.app.state.service.sessions() as s:
        return s.scalar(select(func.count()).select_from(model).where(*where))


def test_same_key_same_body_replays_the_response(client):
    headers = {**ADMIN, "Idempotency-Key": "create-idem-1"}
    first = client.post("/v1/admin/maps", json={"name": "idem-1"}, headers=headers)
    again = client.post("/v1/admin/maps", json={"name": "idem-1"}, headers=headers)
    assert first.status_code == again.status_code == 201
    assert again.json() == first.json() and again.headers["idempotent-replayed"] == "true"
    assert _count(client, Map, Map.name == "idem-1") == 1
    # without the key the second create is a genuine conflict
    assert client.post("/v1/admin/maps", json={"name": "idem-1"}, headers=ADMIN).status_code == 409


def test_same_key_different_body_is_422(client):
    headers = {**ADMIN, "Idempotency-Key": "create-idem-2"}
    assert client.post("/v1/admin/maps", json={"name": "idem-2"}, headers=headers).status_code == 201
    r = client.post("/v1/admin/maps", json={"name": "idem-2b"}, headers=headers)
    assert r.status_code == 422
    assert r.json()["error"]["field"] == "Idempotency-Key"
    assert _count(client, Map, Map.name == "idem-2b") == 0


def test_keys_are_per_caller(client):
    client.post("/v1/admin/maps", json={"name": "idem-3"}, headers=ADMIN)
    body = {"descriptor": [1.0] * 8}
    a = client.post("/v1/maps/idem-3/queries:descriptor", json=body, headers={**CLIENT, "Idempotency-Key": "k"})
    b = client.post("/v1/maps/idem-3/queries:descriptor", json=body, headers={**ADMIN, "Idempotency-Key": "k"})
    assert a.status_code == b.status_code == 200 and "idempotent-replayed" not in b.headers


def test_a_retried_query_upload_is_one_job(client):
    client.post("/v1/admin/maps", json={"name": "idem-4"}, headers=ADMIN)
    body = encode_window(make_window(seed=4).as_query())
    headers = {"X-API-Key": CLIENT_KEY, "content-type": MSGPACK, "Idempotency-Key": "upload-1"}
    first = client.post("/v1/maps/idem-4/queries", content=body, headers=headers)
    again = client.post("/v1/maps/idem-4/queries", content=body, headers=headers)
    assert first.status_code == again.status_code == 202
    assert first.json()["id"] == again.json()["id"]
    with client.app.state.service.sessions() as s:
        map_id = s.scalar(select(Map.id).where(Map.name == "idem-4"))
    assert _count(client, Job, Job.map_id == map_id) == 1


def test_bad_idempotency_key_is_named(client):
    r = client.post("/v1/admin/maps", json={"name": "idem-5"}, headers={**ADMIN, "Idempotency-Key": "x" * 300})
    assert r.status_code == 422 and r.json()["error"]["field"] == "Idempotency-Key"


def test_a_retry_while_the_first_request_waits_gets_its_job(client):
    """The first request blocks on ``wait`` (its job hangs in the worker); a retry meanwhile must not run it
    again: it gets the same job (the key's record names it from the job's own transaction)."""
    client.post("/v1/admin/maps", json={"name": "idem-6"}, headers=ADMIN)
    window = make_window(seed=6).as_query()
    window.meta["hang_attempts"] = "1"
    body = encode_window(window)
    headers = {"X-API-Key": CLIENT_KEY, "content-type": MSGPACK, "Idempotency-Key": "slow-1"}
    with ThreadPoolExecutor(1) as pool:
        first = pool.submit(client.post, "/v1/maps/idem-6/queries?wait=3", content=body, headers=headers)
        time.sleep(1.0)
        retry = client.post("/v1/maps/idem-6/queries?wait=3", content=body, headers=headers)
        assert retry.status_code == 202 and retry.headers["idempotent-replayed"] == "true"
        assert first.result().status_code == 202  # still running after 3 s
        assert retry.json()["id"] == first.result().json()["id"]
    replay = client.post("/v1/maps/idem-6/queries?wait=3", content=body, headers=headers)
    assert replay.status_code == 202 and replay.json()["id"] == first.result().json()["id"]
    with client.app.state.service.sessions() as s:
        map_id = s.scalar(select(Map.id).where(Map.name == "idem-6"))
    assert _count(client, Job, Job.map_id == map_id) == 1


def test_a_retry_right_after_the_response_replays_it(client):
    """The record is stored before the response is sent: a retry the moment the 202 arrives replays it."""
    client.post("/v1/admin/maps", json={"name": "idem-7"}, headers=ADMIN)
    for i in range(10):
        body = encode_window(make_window(seed=100 + i).as_query())
        headers = {"X-API-Key": CLIENT_KEY, "content-type": MSGPACK, "Idempotency-Key": f"fast-{i}"}
        first = client.post("/v1/maps/idem-7/queries", content=body, headers=headers)
        again = client.post("/v1/maps/idem-7/queries", content=body, headers=headers)
        assert (first.status_code, again.status_code) == (202, 202), again.text
        assert again.headers["idempotent-replayed"] == "true" and again.json()["id"] == first.json()["id"]
        made = client.post("/v1/admin/maps", json={"name": f"idem-7-{i}"}, headers={**ADMIN, "Idempotency-Key": f"m{i}"})
        remade = client.post("/v1/admin/maps", json={"name": f"idem-7-{i}"},
                             headers={**ADMIN, "Idempotency-Key": f"m{i}"})
        assert (made.status_code, remade.status_code) == (201, 201) and remade.headers["idempotent-replayed"] == "true"


def test_unauthenticated_keyed_requests_store_nothing(client):
    from gspr_service.store.models import IdempotencyKey

    before = _count(client, IdempotencyKey, IdempotencyKey.key.like("anon-%"))
    for i in range(20):
        r = client.post("/v1/admin/maps", json={"name": f"anon-{i}"}, headers={"Idempotency-Key": f"anon-{i}"})
        assert r.status_code == 401
        r = client.post("/v1/maps/x/queries:descriptor", json={"descriptor": [1.0]},
                        headers={"X-API-Key": "guess", "Idempotency-Key": f"anon-q{i}"})
        assert r.status_code == 401
    assert _count(client, IdempotencyKey, IdempotencyKey.key.like("anon-%")) == before == 0
