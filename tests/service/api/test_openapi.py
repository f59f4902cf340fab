"""The committed spec is the app's spec, and it declares every status a route can answer with."""

from __future__ import annotations

import json

import pytest

from gspr_service.openapi import SPEC_PATH, render_spec

METHODS = ("get", "post", "put", "delete")


@pytest.fixture(scope="module")
def spec() -> dict:
    return json.loads(render_spec())


def test_committed_spec_matches_the_app(spec):
    committed = json.loads(SPEC_PATH.read_text())
    assert committed == spec, "openapi/openapi.json drifted from the app: run python -m gspr_service.openapi"


def _operations(spec):
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            if method in METHODS:
                yield path, method, op


def test_every_status_is_declared(spec):
    for path, method, op in _operations(spec):
        codes = set(op["responses"])
        where = f"{method.upper()} {path}"
        if path in ("/healthz", "/readyz", "/metrics"):
            continue
        assert "401" in codes, where
        if path.startswith("/v1/admin"):
            assert "403" in codes, where
        if "{" in path:
            assert {"404", "422"} <= codes, where
        if method in ("post", "put"):
            assert {"413", "422"} <= codes, where
        if method == "post":
            assert "409" in codes, where  # Idempotency-Key still in progress
        for code, resp in op["responses"].items():
            if code.startswith(("4", "5")) and code != "503":
                schema = resp["content"]["application/json"]["schema"]
                assert schema == {"$ref": "#/components/schemas/ErrorResponse"}, (where, code)


def test_window_bodies_are_documented_in_both_encodings(spec):
    raw = [(p, m, op) for p, m, op in _operations(spec) if p.endswith(("/queries", "/windows", "/windows/{index}"))]
    assert len(raw) == 3
    for path, method, op in raw:
        content = op["requestBody"]["content"]
        assert set(content) == {"application/msgpack", "application/json"}, path
        assert content["application/msgpack"]["schema"]["format"] == "binary"
        json_schema = content["application/json"]["schema"]
        assert "WindowWire" in json.dumps(json_schema), path
        assert "415" in op["responses"]
    schemas = spec["components"]["schemas"]
    assert {"WindowWire", "FrameWire", "CameraWire", "NDArrayWire", "BoxesWire"} <= set(schemas)
    assert schemas["FrameWire"]["properties"]["lidar"] == {"$ref": "#/components/schemas/NDArrayWire",
                                                           "description": schemas["FrameWire"]["properties"]
                                                           ["lidar"]["description"]}


def test_security_schemes_are_declared(spec):
    schemes = spec["components"]["securitySchemes"]
    assert schemes["APIKeyHeader"] == {"type": "apiKey", "in": "header", "name": "X-API-Key",
                                       "description": "client or admin API key"}
