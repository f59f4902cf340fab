"""API keys: 401 for missing or unknown keys, 403 for a client key on admin routes."""

from __future__ import annotations

import pytest

from tests.service.conftest import ADMIN, CLIENT


@pytest.mark.parametrize("headers,status", [({}, 401), ({"X-API-Key": "nope"}, 401), (CLIENT, 403), (ADMIN, 201)])
def test_admin_routes_need_an_admin_key(client, headers, status):
    r = client.post("/v1/admin/maps", json={"name": f"auth-{status}-{len(headers)}"}, headers=headers)
    assert r.status_code == status, r.text
    if status >= 400:
        assert r.json()["error"]["field"] == "X-API-Key"
    if status == 401:
        assert r.headers["www-authenticate"] == "ApiKey"


def test_client_routes_take_client_and_admin_keys(client):
    client.post("/v1/admin/maps", json={"name": "auth-q"}, headers=ADMIN)
    body = {"descriptor": [1.0] + [0.0] * 7}
    assert client.post("/v1/maps/auth-q/queries:descriptor", json=body).status_code == 401
    assert client.post("/v1/maps/auth-q/queries:descriptor", json=body, headers={"X-API-Key": "x"}).status_code == 401
    assert client.post("/v1/maps/auth-q/queries:descriptor", json=body, headers=CLIENT).status_code == 200
    assert client.post("/v1/maps/auth-q/queries:descriptor", json=body, headers=ADMIN).status_code == 200
    # deleting is admin work
    assert client.delete("/v1/admin/maps/auth-q", headers=CLIENT).status_code == 403
    assert client.delete("/v1/admin/maps/auth-q", headers=ADMIN).status_code == 204


def test_auth_comes_before_lookups(client):
    # an unauthenticated caller learns nothing about which maps exist
    assert client.get("/v1/admin/maps/no-such-map").status_code == 401
    assert client.get("/v1/admin/maps/no-such-map", headers=ADMIN).status_code == 404


def test_probes_and_metrics_are_open(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and set(ready.json()["checks"]) == {"database", "index", "model", "keys", "executor"}
    m = client.get("/metrics")
    assert m.status_code == 200 and "gspr_http_requests_total" in m.text and "gspr_jobs{" in m.text
