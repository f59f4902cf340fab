"""Bad input is a 4xx naming the field, never a 500."""

from __future__ import annotations

import json
import re

import msgpack
import numpy as np
import pytest

from gspr.data.codec import encode_window, window_to_wire
from tests.factories import make_window, replace_at, tree_paths
from tests.service.conftest import ADMIN, CLIENT, MSGPACK


@pytest.fixture(scope="module", autouse=True)
def _map(client):
    client.post("/v1/admin/maps", json={"name": "val"}, headers=ADMIN)
    client.post("/v1/admin/maps/val/traversals", json={"name": "db"}, headers=ADMIN)


def _error(r, status):
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and set(body["error"]) == {"field", "message"}
    return body["error"]["field"], body["error"]["message"]


def _query(client, content, content_type=MSGPACK, params=""):
    return client.post(f"/v1/maps/val/queries{params}", content=content, headers={**CLIENT, "content-type": content_type})


def test_window_errors_name_the_field(client):
    wire = window_to_wire(make_window().as_query(), binary=True)
    wire["frames"][1]["lidar"]["shape"] = [7, 4]
    field, message = _error(_query(client, msgpack.packb(wire)), 422)
    assert field == "frames[1].lidar.data" and "bytes" in message

    wire = window_to_wire(make_window().as_query(), binary=False)
    wire["frames"][0]["cameras"][0]["K"]["data"] = "***"
    field, _ = _error(_query(client, json.dumps(wire), "application/json"), 422)
    assert field == "frames[0].cameras[0].K.data"

    w = make_window().as_query()
    w.frames[0].ego_pose = np.full((4, 4), 2.0)
    field, _ = _error(_query(client, encode_window(w)), 422)
    assert field.startswith("frames[0].ego_pose")


def test_malformed_bodies_are_422_not_500(client):
    assert _error(_query(client, b"\xc1\x00garbage"), 422)[0] == "body"
    assert _error(_query(client, b"{not json", "application/json"), 422)[0] == "body"
    assert _error(_query(client, msgpack.packb([1, 2, 3])), 422)[0] == "body"
    rng = np.random.default_rng(0)
    for _ in range(20):
        r = _query(client, rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8).tobytes())
        assert 400 <= r.status_code < 500, r.text


def test_mutated_windows_are_always_4xx(client):
    """Random damage to a valid wire tree (wrong types, missing keys, absurd shapes) is never a 500."""
    rng = np.random.default_rng(1)
    base = window_to_wire(make_window().as_query(), binary=True)
    junk = [None, -1, 1.5, "x", b"\x00", [], {}, [[1]], True, 2**62, {"dtype": ["float32"], "shape": [1], "data": b""},
            {"dtype": "float32", "shape": [2**40, 2**40], "data": b""}, {"dtype": "uint8", "shape": [2**62, 8], "data": b""}]

    all_paths = list(tree_paths(base))
    rejected = 0
    for _ in range(150):
        tree = msgpack.unpackb(msgpack.packb(base))
        path = all_paths[rng.integers(len(all_paths))]
        replace_at(tree, path, junk[rng.integers(len(junk))])
        r = _query(client, msgpack.packb(tree))
        assert r.status_code in (202, 422), (path, r.text)  # some damage leaves a valid window (a float for an int)
        rejected += r.status_code == 422
    assert rejected > 100


def test_content_type_and_parameters(client):
    assert _error(_query(client, b"x", "text/plain"), 415)[0] == "Content-Type"
    assert _error(_query(client, encode_window(make_window().as_query()), params="?k=0"), 422)[0] == "query.k"
    assert _error(_query(client, encode_window(make_window().as_query()), params="?k=1000"), 422)[0] == "query.k"
    assert _error(_query(client, encode_window(make_window().as_query()), params="?wait=soon"), 422)[0] == "query.wait"
    r = client.post("/v1/maps/no-such/queries", content=encode_window(make_window()),
                    headers={**CLIENT, "content-type": MSGPACK})
    assert _error(r, 404)[0] == "map"
    r = client.get("/v1/maps/bad%20name/places/1", headers=CLIENT)
    assert _error(r, 422)[0] == "path.map"
    assert _error(client.get("/v1/jobs/" + "0" * 32, headers=CLIENT), 404)[0] == "job_id"
    assert _error(client.get("/v1/jobs/zzz", headers=CLIENT), 422)[0] == "path.job_id"
    assert _error(client.get("/v1/nowhere"), 404)[0] is None


def test_descriptor_query_validation(client):
    url = "/v1/maps/val/queries:descriptor"
    assert _error(client.post(url, json={"descriptor": [1.0] * 5}, headers=CLIENT), 422)[0] == "body.descriptor"
    assert _error(client.post(url, json={"descriptor": [0.0] * 8}, headers=CLIENT), 422)[0] == "body.descriptor"
    assert _error(client.post(url, json={"descriptor": [1.0] * 8, "k": 101}, headers=CLIENT), 422)[0] == "body.k"
    assert _error(client.post(url, json={"descriptor": "abc"}, headers=CLIENT), 422)[0] == "body.descriptor"
    assert _error(client.post(url, json={"descriptor": [1.0] * 8, "k": -1}, headers=CLIENT), 422)[0] == "body.k"
    assert _error(client.post(url, content=b"[", headers={**CLIENT, "content-type": "application/json"}), 422)[0] \
        .startswith("body")


def test_ingest_validation(client):
    base = "/v1/admin/maps/val/traversals/db"
    headers = {**ADMIN, "content-type": MSGPACK}
    r = client.put(f"{base}/windows/0", content=encode_window(make_window().as_query()), headers=headers)
    assert _error(r, 422)[0] == "body.pose_kind"

    assert client.put(f"{base}/windows/1", content=encode_window(make_window(seed=1)), headers=headers).status_code == 202
    assert client.put(f"{base}/windows/1", content=encode_window(make_window(seed=1)), headers=headers).status_code == 200
    r = client.put(f"{base}/windows/1", content=encode_window(make_window(seed=2)), headers=headers)
    assert _error(r, 409)[0] == "body"

    bad = window_to_wire(make_window(seed=3))
    bad["frames"][0]["lidar_to_ego"]["shape"] = [16]
    batch = msgpack.packb([window_to_wire(make_window(seed=4)), bad], use_bin_type=True)
    r = client.post(f"{base}/windows?start=5", content=batch, headers=headers)
    assert _error(r, 422)[0].startswith("body[1].frames[0].lidar_to_ego")
    r = client.get(base, headers=ADMIN).json()
    assert r["windows"]["queued"] + r["windows"]["running"] + r["windows"]["succeeded"] == 1  # the batch was atomic

    r = client.post(f"{base}/places", json={"places": [{"window_index": 0, "timestamp": 0, "pose": [0] * 16,
                                                           "descriptor": [1.0] * 8}]}, headers=ADMIN)
    field, message = _error(r, 422)
    assert field == "body.places.0.pose" and "rigid" in message
    r = client.post(f"{base}/places", json={"places": [{"window_index": 0, "timestamp": 0, "pose": [1.0] * 15,
                                                           "descriptor": [1.0] * 8}]}, headers=ADMIN)
    assert _error(r, 422)[0] == "body.places.0.pose"
    r = client.post("/v1/admin/maps/val/traversals", json={"name": "ds", "source": {"path": "/etc"}}, headers=ADMIN)
    field, message = _error(r, 422)
    assert field == "source.path" and "outside the dataset roots" in message
    r = client.post("/v1/admin/maps/val/traversals", json={"name": "db", "role": "query"}, headers=ADMIN)
    assert _error(r, 409)[0] == "name"


def test_a_sensor_frame_upload_is_refused_naming_the_extrinsic(client, nuscenes_window):
    """The real nuScenes sweep sent with lidar_to_ego = identity (the LiDAR frame as ego): its road lies 1.7 m
    below z = 0, where the models have never seen it; the answer says so instead of a wrong place."""
    w = nuscenes_window.as_query()
    w.frames[0].lidar_to_ego = np.eye(4)
    w.frames[0].cameras = []  # the test server's body limit: LiDAR only, every fourth return
    w.frames[0].lidar = np.ascontiguousarray(w.frames[0].lidar[::4])
    field, message = _error(_query(client, encode_window(w)), 422)
    assert field == "frames[0].lidar_to_ego" and re.search(r"the road lies at z = -1\.[6-9]\d m", message), message
