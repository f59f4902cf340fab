"""Model identity at the service edge: maps record their model, and every path where descriptors meet a map
refuses another model's (fast path, described places, window ingest, dataset ingest, window queries), as does
start-up against a map bound to another model."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import update

from gspr.pipeline import Pipeline
from gspr_service.store.models import Map
from gspr.data.codec import encode_window
from tests.factories import make_window
from tests.service.conftest import ADMIN, CLIENT, MSGPACK, make_settings, running_client

DIM = 256
OTHER = "lidar-only-0123456789abcdef"


@pytest.fixture(scope="module")
def model_id() -> str:
    return Pipeline.load("fast-cpu").model_id


def _wire() -> bytes:
    return encode_window(make_window())


def _places(n: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        d = rng.normal(size=DIM)
        out.append({"window_index": i, "timestamp": float(i), "descriptor": (d / np.linalg.norm(d)).tolist(),
                    "pose": [1, 0, 0, 3.0 * i, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]})
    return out


def _rebind(client, name: str, model: str | None) -> None:
    """What a map built by another server looks like (this server never binds a map to another model)."""
    state = client.app.state.service
    with state.sessions() as s:
        s.execute(update(Map).where(Map.name == name).values(model_id=model))
        s.commit()


def test_maps_fast_path_and_described_places_check_the_model(tmp_path, model_id):
    with running_client(make_settings(tmp_path, descriptor_dim=DIM)) as c:
        assert c.get("/readyz").json()["checks"]["model"]["detail"].endswith(f"model {model_id}")
        r = c.post("/v1/admin/maps", json={"name": "m"}, headers=ADMIN)
        assert r.status_code == 201 and r.json()["model_id"] == model_id
        assert c.get("/v1/admin/maps/m", headers=ADMIN).json()["model_id"] == model_id
        r = c.post("/v1/admin/maps", json={"name": "x", "model_id": OTHER}, headers=ADMIN)
        assert r.status_code == 409 and model_id in r.json()["error"]["message"] and OTHER in r.json()["error"]["message"]

        assert c.post("/v1/admin/maps/m/traversals", json={"name": "d"}, headers=ADMIN).status_code == 201
        places = _places(4)
        r = c.post("/v1/admin/maps/m/traversals/d/places", json={"places": places, "model_id": OTHER}, headers=ADMIN)
        assert r.status_code == 409 and r.json()["error"]["field"] == "body.model_id"
        assert OTHER in r.json()["error"]["message"] and model_id in r.json()["error"]["message"]
        r = c.post("/v1/admin/maps/m/traversals/d/places", json={"places": places, "model_id": model_id},
                   headers=ADMIN)
        assert r.json() == {"created": 4, "unchanged": 0}

        query = {"descriptor": places[2]["descriptor"], "k": 2}
        r = c.post("/v1/maps/m/queries:descriptor", json={**query, "model_id": OTHER}, headers=CLIENT)
        assert r.status_code == 409, r.text
        err = r.json()["error"]
        assert err["field"] == "body.model_id" and OTHER in err["message"] and model_id in err["message"]
        r = c.post("/v1/maps/m/queries:descriptor", json={**query, "model_id": model_id}, headers=CLIENT)
        assert r.status_code == 200 and r.json()["places"][0]["window_index"] == 2
        # without a model id nothing could check it: refused on a map bound to a model
        r = c.post("/v1/maps/m/queries:descriptor", json=query, headers=CLIENT)
        assert r.status_code == 422 and r.json()["error"]["field"] == "body.model_id", r.text
        assert model_id in r.json()["error"]["message"]


def test_unbound_maps_adopt_a_model_on_first_use(tmp_path, model_id):
    with running_client(make_settings(tmp_path, descriptor_dim=DIM)) as c:
        c.post("/v1/admin/maps", json={"name": "old"}, headers=ADMIN)
        _rebind(c, "old", None)  # a map from before maps recorded their model
        assert c.get("/v1/admin/maps/old", headers=ADMIN).json()["model_id"] is None
        c.post("/v1/admin/maps/old/traversals", json={"name": "d"}, headers=ADMIN)
        r = c.post("/v1/admin/maps/old/traversals/d/places", json={"places": _places(1), "model_id": OTHER},
                   headers=ADMIN)
        assert r.status_code == 409  # binding it to another model than the server's would lock the server out
        r = c.put("/v1/admin/maps/old/traversals/d/windows/0", content=_wire(),
                  headers={**ADMIN, "content-type": MSGPACK})
        assert r.status_code == 202, r.text
        assert c.get("/v1/admin/maps/old", headers=ADMIN).json()["model_id"] == model_id


def test_ingest_and_queries_refuse_a_map_of_another_model_and_start_up_refuses_it(tmp_path, model_id,
                                                                                   sim_dataset):
    settings = make_settings(tmp_path, descriptor_dim=DIM, dataset_roots=[sim_dataset.parent])
    with running_client(settings) as c:
        c.post("/v1/admin/maps", json={"name": "m"}, headers=ADMIN)
        c.post("/v1/admin/maps/m/traversals", json={"name": "up"}, headers=ADMIN)
        _rebind(c, "m", OTHER)
        wire = {**ADMIN, "content-type": MSGPACK}
        for r in (c.put("/v1/admin/maps/m/traversals/up/windows/0", content=_wire(),
                        headers=wire),
                  c.post("/v1/admin/maps/m/traversals",
                         json={"name": "traversal_00", "source": {"path": str(sim_dataset)}}, headers=ADMIN),
                  c.post("/v1/maps/m/queries", content=_wire(), headers={**CLIENT, "content-type": MSGPACK})):
            assert r.status_code == 409, r.text
            assert OTHER in r.json()["error"]["message"] and model_id in r.json()["error"]["message"]
        assert c.get("/v1/admin/maps/m/traversals", headers=ADMIN).json()["traversals"][0]["name"] == "up"
    with pytest.raises(RuntimeError, match=f"maps bound to another model than this server's {model_id}: "
                                           f"'m' \\({OTHER}\\)"):
        with running_client(settings):
            pass


def test_uploads_into_a_dataset_traversal_are_refused(tmp_path, sim_dataset):
    from tests.service.jobs.work_functions import range_histogram

    settings = make_settings(tmp_path, dataset_roots=[sim_dataset.parent])
    with running_client(settings, range_histogram) as c:
        c.post("/v1/admin/maps", json={"name": "m"}, headers=ADMIN)
        r = c.post("/v1/admin/maps/m/traversals", json={"name": "traversal_00", "source": {"path": str(sim_dataset)}},
                   headers=ADMIN)
        assert r.status_code == 201, r.text
        before = r.json()["expected_windows"]
        r = c.put("/v1/admin/maps/m/traversals/traversal_00/windows/7", content=_wire(),
                  headers={**ADMIN, "content-type": MSGPACK})
        assert r.status_code == 409 and "ingested from the dataset" in r.json()["error"]["message"], r.text
        r = c.post("/v1/admin/maps/m/traversals/traversal_00/places", json={"places": [
            {"window_index": 9, "timestamp": 0.0, "descriptor": [1.0] * 8,
             "pose": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}]}, headers=ADMIN)
        assert r.status_code == 409
        t = c.get("/v1/admin/maps/m/traversals/traversal_00", headers=ADMIN).json()
        assert t["expected_windows"] == before and sum(t["windows"].values()) == before


def test_a_server_without_keys_is_not_ready_and_says_why(tmp_path):
    from tests.service.jobs.work_functions import range_histogram

    with running_client(make_settings(tmp_path, client_keys=[], admin_keys=[]), range_histogram) as c:
        r = c.get("/readyz")
        assert r.status_code == 503 and not r.json()["ready"]
        keys = r.json()["checks"]["keys"]
        assert not keys["ok"] and "GSPR_CLIENT_KEYS" in keys["detail"]
    with running_client(make_settings(tmp_path), range_histogram) as c:
        assert c.get("/readyz").json()["checks"]["keys"] == {"ok": True, "detail": "1 client, 1 admin"}


def test_a_model_for_another_pipeline_makes_the_server_not_ready(tmp_path):
    from gspr.pipeline import DEFAULT_MODELS

    settings = make_settings(tmp_path, descriptor_dim=DIM, pipeline_preset="fast-cpu",
                             model_path=DEFAULT_MODELS["lidar-only"])
    with running_client(settings) as c:
        r = c.get("/readyz")
        assert r.status_code == 503
        model = r.json()["checks"]["model"]
        assert not model["ok"] and "pipeline 'lidar-only'" in model["detail"] and "not 'fast-cpu'" in model["detail"]
        c.post("/v1/admin/maps", json={"name": "m"}, headers=ADMIN)
        assert c.get("/v1/admin/maps/m", headers=ADMIN).json()["model_id"] is None  # nothing to bind it to
        r = c.post("/v1/maps/m/queries", content=_wire(), headers={**CLIENT, "content-type": MSGPACK})
        assert r.status_code == 503 and r.json()["error"]["field"] == "model"
