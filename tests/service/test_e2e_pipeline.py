"""The full path over real HTTP: ``gspr serve`` runs the GSPR pipeline (``gspr.pipeline``, lidar-only preset:
LiDAR prior -> Gaussians -> GDG descriptor, without the minutes-long image fit) on a simulated drive."""

from __future__ import annotations

import httpx
import numpy as np
import pytest

from gspr.data.codec import encode_window
from gspr.data.dataset import Dataset
from gspr.pipeline import DEFAULT_MODELS
from tests.service.conftest import ADMIN, CLIENT, serve_process, wait_until


@pytest.fixture(scope="module")
def pipeline_server(sim_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("pipeline-server")
    with serve_process(root, GSPR_PIPELINE_PRESET="lidar-only", GSPR_MODEL_PATH=str(DEFAULT_MODELS["lidar-only"]),
                       GSPR_DATASET_ROOTS=str(sim_dataset.parent)) as server:
        yield server


def test_ingest_a_sim_drive_and_find_the_window_first(pipeline_server, sim_dataset):
    ds = Dataset(sim_dataset)
    day = next(iter(ds.traversals))
    with httpx.Client(base_url=pipeline_server.url, timeout=60) as http:
        ready = http.get("/readyz").json()
        assert ready["ready"], ready
        assert "lidar-only" in ready["checks"]["model"]["detail"]
        assert http.post("/v1/admin/maps", json={"name": "sim"}, headers=ADMIN).json()["descriptor_dim"] == 256
        r = http.post("/v1/admin/maps/sim/traversals", headers=ADMIN,
                      json={"name": "day", "source": {"path": str(sim_dataset), "traversal": day}})
        assert r.status_code == 201 and r.json()["expected_windows"] == 3
        t = wait_until(lambda: (j := http.get("/v1/admin/maps/sim/traversals/day", headers=ADMIN).json())
                       ["windows"]["succeeded"] + j["windows"]["failed"] == 3 and j, timeout=240, interval=0.5)
        assert t["failed_windows"] == [] and t["places"] == 3

        # the vehicle sends the middle window with poses relative to its current frame
        window = ds.window(day, 2).as_query()
        r = http.post("/v1/maps/sim/queries?k=3", content=encode_window(window),
                      headers={**CLIENT, "content-type": "application/msgpack"})
        assert r.status_code == 202 and r.headers["location"] == r.json()["url"]
        job = wait_until(lambda: (j := http.get(r.json()["url"], params={"wait": 5}, headers=CLIENT).json())
                         ["status"] in ("succeeded", "failed") and j, timeout=120)
        assert job["status"] == "succeeded", job["error"]
        result = job["result"]
        assert [h["window_index"] for h in result["places"]][0] == 1  # centre frame 2 is window 1
        assert len(result["descriptor"]) == 256
        assert np.linalg.norm(result["descriptor"]) == pytest.approx(1.0, abs=1e-5)
        assert result["n_gaussians"] > 0 and "prior" in result["timings"] and "descriptor" in result["timings"]
        place = http.get(f"/v1/maps/sim/places/{result['places'][0]['place_id']}", headers=CLIENT).json()
        np.testing.assert_allclose(np.reshape(place["pose"], (4, 4)), ds.traversals[day].records[2].gt_pose)
