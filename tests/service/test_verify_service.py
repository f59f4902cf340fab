"""Window queries are verified by default: each hit carries its registration (fitness, RMSE, relative transform,
the query's estimated global pose, covariance) and the answer its ``match``; a place stored without geometry
(an old map) is ranked unverified with its reason, never a 5xx."""

from __future__ import annotations

import base64
import contextlib
import sqlite3

import httpx
import numpy as np
import pytest

from gspr.data.codec import encode_window
from gspr.data.dataset import Dataset
from gspr.pipeline import DEFAULT_MODELS
from gspr.verify import encode_geometry, extract_geometry
from tests.service.conftest import ADMIN, CLIENT, serve_process, wait_until


def _query(http: httpx.Client, window) -> dict:
    r = http.post("/v1/maps/sim/queries?k=3", content=encode_window(window),
                  headers={**CLIENT, "content-type": "application/msgpack"})
    assert r.status_code == 202, r.text
    job = wait_until(lambda: (j := http.get(r.json()["url"], params={"wait": 5}, headers=CLIENT).json())
                     ["status"] in ("succeeded", "failed") and j, timeout=180)
    assert job["status"] == "succeeded", job["error"]
    return job["result"]


@pytest.mark.slow
def test_window_queries_are_verified_and_carry_a_pose(sim_dataset, tmp_path):
    ds = Dataset(sim_dataset)
    day = sorted(ds.traversals)[0]
    db = tmp_path / "gspr.sqlite"
    with serve_process(tmp_path, GSPR_DATABASE_URL=f"sqlite:///{db}", GSPR_PIPELINE_PRESET="lidar-only",
                       GSPR_MODEL_PATH=str(DEFAULT_MODELS["lidar-only"]),
                       GSPR_DATASET_ROOTS=str(sim_dataset.parent)) as server, \
            httpx.Client(base_url=server.url, timeout=60) as http:
        assert http.post("/v1/admin/maps", json={"name": "sim"}, headers=ADMIN).status_code == 201
        r = http.post("/v1/admin/maps/sim/traversals", headers=ADMIN,
                      json={"name": "day", "source": {"path": str(sim_dataset), "traversal": day}})
        assert r.status_code == 201
        wait_until(lambda: http.get("/v1/admin/maps/sim/traversals/day", headers=ADMIN).json()["places"] == 3,
                   timeout=240, interval=0.5)

        result = _query(http, ds.window(day, 2).as_query())
        top = result["places"][0]
        assert top["window_index"] == 1
        v = top["verification"]
        assert v["verified"] and v["fitness"] > 0.9 and v["rmse_m"] < 0.05, v
        assert len(v["relative_transform"]) == 16 and len(v["covariance"]) == 36
        assert result["match"] == "confident", result["match_reason"]
        # the same window: the relative transform is the identity, the estimated pose the place's
        np.testing.assert_allclose(np.reshape(v["relative_transform"], (4, 4)), np.eye(4), atol=0.02)
        np.testing.assert_allclose(np.reshape(v["estimated_pose"], (4, 4)), np.reshape(top["pose"], (4, 4)), atol=0.05)

        # the fast path with a compact cloud: retrieval (k = 1) returns the place whose descriptor is sent, and
        # the neighbour search the place nearer the verified pose, where the cloud was taken
        first = _query(http, ds.window(day, 1).as_query())
        sent = first["places"][0]
        assert sent["window_index"] == 0
        model_id = http.get("/v1/admin/maps/sim", headers=ADMIN).json()["model_id"]
        cloud = base64.b64encode(encode_geometry(extract_geometry(ds.window(day, 3)))).decode()
        r = http.post("/v1/maps/sim/queries:descriptor", headers=CLIENT, json={
            "descriptor": first["descriptor"], "k": 1, "model_id": model_id, "geometry": cloud})
        assert r.status_code == 200, r.text
        fast = r.json()
        assert len(fast["places"]) == 1
        top = fast["places"][0]
        assert top["window_index"] == 2 and top["verification"]["neighbour_of"] == sent["place_id"], fast
        assert top["verification"]["verified"] and top["descriptor_distance_sq"] > 0

        # an old map: geometry gone from the database -> ranked unverified with a reason
        with contextlib.closing(sqlite3.connect(db)) as conn:
            conn.execute("DELETE FROM place_geometry WHERE place_id = ?", (top["place_id"],))
            conn.execute("UPDATE place_geometry SET data = X'00'")  # and the others corrupt
            conn.commit()
        result = _query(http, ds.window(day, 2).as_query())
        assert all(not h["verification"]["verified"] for h in result["places"])
        reasons = {h["place_id"]: h["verification"]["reason"] for h in result["places"]}
        assert "no geometry" in reasons[top["place_id"]]
        assert all("geometry" in r for r in reasons.values())
        assert result["match"] == "unknown"
