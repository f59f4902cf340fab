"""What an integrator reads in the spec: limits, headers, units, the place hit's fields, and a paged list of
a map's places that behaves as declared."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gspr_service.openapi import render_spec
from tests.service.conftest import ADMIN, CLIENT


@pytest.fixture(scope="module")
def spec() -> dict:
    return json.loads(render_spec())


def test_k_limit_headers_and_idempotency_key_are_declared(spec):
    paths = spec["paths"]
    k = next(p for p in paths["/v1/maps/{map}/queries"]["post"]["parameters"] if p["name"] == "k")
    assert k["schema"]["anyOf"][0]["maximum"] == 100
    body = spec["components"]["schemas"]["DescriptorQuery"]["properties"]["k"]
    assert body["anyOf"][0]["maximum"] == 100
    query = paths["/v1/maps/{map}/queries"]["post"]
    assert set(query["responses"]["202"]["headers"]) == {"Location", "Idempotent-Replayed"}
    posts = [op for ops in paths.values() for m, op in ops.items() if m == "post"]
    assert posts and all(any(p["name"] == "Idempotency-Key" and p["in"] == "header" for p in op["parameters"])
                         for op in posts)
    for path, ops in paths.items():
        for op in ops.values():
            if "401" in op["responses"]:
                assert "WWW-Authenticate" in op["responses"]["401"]["headers"]
            if "503" in op["responses"] and path != "/readyz":
                assert "Retry-After" in op["responses"]["503"]["headers"]


def test_units_and_the_hits_distance_are_named(spec):
    schemas = spec["components"]["schemas"]
    hit = schemas["PlaceHit"]["properties"]
    assert "squared Euclidean distance between the unit descriptors" in hit["descriptor_distance_sq"]["description"]
    assert hit["distance"].get("deprecated") is True
    assert "UNIX seconds" in hit["timestamp"]["description"] and "metres" in hit["pose"]["description"]
    assert "0 to 1" in schemas["TraversalOut"]["properties"]["progress"]["description"]
    assert "model_id" in schemas["MapOut"]["properties"] and "model_id" in schemas["DescriptorQuery"]["properties"]


def test_places_page_through_a_map(client):
    client.post("/v1/admin/maps", json={"name": "pages"}, headers=ADMIN)
    client.post("/v1/admin/maps/pages/traversals", json={"name": "d"}, headers=ADMIN)
    rng = np.random.default_rng(0)
    places = [{"window_index": i, "timestamp": float(i), "descriptor": rng.normal(size=8).tolist(),
               "pose": [1, 0, 0, float(i), 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]} for i in range(7)]
    assert client.post("/v1/admin/maps/pages/traversals/d/places", json={"places": places},
                       headers=ADMIN).json()["created"] == 7
    seen, start, pages = [], 0, 0
    while start is not None:
        page = client.get(f"/v1/maps/pages/places?start={start}&limit=3", headers=CLIENT).json()
        seen += page["places"]
        start, pages = page["next_start"], pages + 1
    assert pages == 3 and [p["window_index"] for p in seen] == list(range(7))
    assert [p["id"] for p in seen] == sorted(p["id"] for p in seen) and seen[0]["descriptor"] is None
    one = client.get("/v1/maps/pages/places?limit=1&descriptor=true", headers=CLIENT).json()
    assert len(one["places"][0]["descriptor"]) == 8 and one["next_start"] == one["places"][0]["id"] + 1
    assert client.get("/v1/maps/pages/places?limit=1001", headers=CLIENT).status_code == 422
    assert client.get("/v1/maps/pages/places").status_code == 401
    assert client.get("/v1/maps/nope/places", headers=CLIENT).status_code == 404


def test_hits_carry_both_distance_names(client):
    client.post("/v1/admin/maps", json={"name": "hits"}, headers=ADMIN)
    client.post("/v1/admin/maps/hits/traversals", json={"name": "d"}, headers=ADMIN)
    d = [1.0] + [0.0] * 7
    client.post("/v1/admin/maps/hits/traversals/d/places", json={"places": [
        {"window_index": 0, "timestamp": 0.0, "descriptor": d, "pose": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}]},
        headers=ADMIN)
    hit = client.post("/v1/maps/hits/queries:descriptor", json={"descriptor": [0.0, 1.0] + [0.0] * 6, "k": 1},
                      headers=CLIENT).json()["places"][0]
    assert hit["descriptor_distance_sq"] == pytest.approx(2.0) == hit["distance"]
    assert hit["score"] == pytest.approx(0.0)
    r = client.post("/v1/maps/hits/queries:descriptor", json={"descriptor": d, "k": 101}, headers=CLIENT)
    assert r.status_code == 422 and r.json()["error"]["field"] == "body.k"
