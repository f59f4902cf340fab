"""A map's verification thresholds over the admin API: defaults until stored, a calibration file accepted as
it is, nonsense refused naming the field, gone with the map."""

from __future__ import annotations

import json

from gspr.verify import VerifyThresholds
from tests.service.conftest import ADMIN, CLIENT


def test_thresholds_default_then_stored_then_deleted_with_the_map(client, tmp_path):
    assert client.post("/v1/admin/maps", json={"name": "thr"}, headers=ADMIN).status_code == 201
    r = client.get("/v1/admin/maps/thr/verification", headers=ADMIN)
    assert r.status_code == 200 and r.json()["stored"] is False
    assert r.json()["unknown_fitness"] == VerifyThresholds().unknown_fitness

    calibrated = VerifyThresholds(unknown_fitness=0.47, confident_fitness=0.671, source="val town 7").to_dict()
    r = client.put("/v1/admin/maps/thr/verification", content=json.dumps(calibrated),
                   headers={**ADMIN, "content-type": "application/json"})
    assert r.status_code == 200, r.text
    got = client.get("/v1/admin/maps/thr/verification", headers=ADMIN).json()
    assert got["stored"] and got["unknown_fitness"] == 0.47 and got["source"] == "val town 7"

    bad = {**calibrated, "confident_fitness": 0.2}
    r = client.put("/v1/admin/maps/thr/verification", json=bad, headers=ADMIN)
    assert r.status_code == 422 and r.json()["error"]["field"] == "body.confident_fitness"
    r = client.put("/v1/admin/maps/thr/verification", json={**calibrated, "max_rmse_m": -1}, headers=ADMIN)
    assert r.status_code == 422
    assert client.put("/v1/admin/maps/thr/verification", json=calibrated, headers=CLIENT).status_code == 403

    assert client.delete("/v1/admin/maps/thr", headers=ADMIN).status_code == 204
    assert client.post("/v1/admin/maps", json={"name": "thr"}, headers=ADMIN).status_code == 201
    assert client.get("/v1/admin/maps/thr/verification", headers=ADMIN).json()["stored"] is False


def test_descriptor_query_with_a_geometry_is_verified(client):
    """The fast path stays as it is without a geometry; with one, hits carry their verification (here the
    places were described elsewhere and have no stored geometry: unverified, with the reason)."""
    import base64

    import numpy as np

    from gspr.verify import LocalMap, encode_geometry

    assert client.post("/v1/admin/maps", json={"name": "fast"}, headers=ADMIN).status_code == 201
    assert client.post("/v1/admin/maps/fast/traversals", json={"name": "d"}, headers=ADMIN).status_code == 201
    eye = np.eye(4).reshape(-1).tolist()
    places = [{"window_index": i, "timestamp": float(i), "pose": eye, "descriptor": np.eye(8)[i].tolist()}
              for i in range(3)]
    assert client.post("/v1/admin/maps/fast/traversals/d/places", json={"places": places},
                       headers=ADMIN).status_code in (200, 201)
    plain = client.post("/v1/maps/fast/queries:descriptor", json={"descriptor": np.eye(8)[1].tolist()},
                        headers=CLIENT).json()
    assert plain["match"] is None and plain["places"][0]["verification"] is None

    pts = np.random.default_rng(0).uniform(-20, 20, (400, 3)).astype(np.float32)
    geometry = base64.b64encode(encode_geometry(LocalMap(pts, 0.3))).decode()
    r = client.post("/v1/maps/fast/queries:descriptor", json={"descriptor": np.eye(8)[1].tolist(),
                                                              "geometry": geometry}, headers=CLIENT)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["match"] == "unknown"
    assert all(not h["verification"]["verified"] and "no geometry" in h["verification"]["reason"]
               for h in body["places"])
    for bad in ("not base64!", base64.b64encode(b"GSPG-corrupt").decode()):
        r = client.post("/v1/maps/fast/queries:descriptor", json={"descriptor": np.eye(8)[1].tolist(),
                                                                  "geometry": bad}, headers=CLIENT)
        assert r.status_code == 422 and r.json()["error"]["field"] == "body.geometry"


def test_a_registration_without_inliers_answers_valid_json(tmp_path):
    """Two clouds far apart: no inliers, so RMSE and covariance are not finite; the hit says so with nulls
    (a JSON answer has no infinity), never a 500."""
    import json as _json

    import numpy as np
    from sqlalchemy import select

    from gspr.verify import LocalMap, encode_geometry
    from gspr_service.jobs.verification import verify_hits
    from gspr_service.store.db import make_engine, make_sessionmaker
    from gspr_service.store.migrate import upgrade
    from gspr_service.store.models import Map, Traversal
    from gspr_service.store.places import NewPlace, insert_place_once

    engine = make_engine(f"sqlite:///{tmp_path / 'v.sqlite'}")
    upgrade(engine)
    rng = np.random.default_rng(0)
    far = encode_geometry(LocalMap(rng.uniform([200, 200, 1], [240, 240, 5], (300, 3)).astype(np.float32), 0.3))
    query = encode_geometry(LocalMap(rng.uniform([-10, -10, 1], [10, 10, 5], (300, 3)).astype(np.float32), 0.3))
    with make_sessionmaker(engine)() as s:
        m = Map(name="m", descriptor_dim=2, description="")
        s.add(m)
        s.flush()
        t = Traversal(map_id=m.id, name="d", role="database")
        s.add(t)
        s.flush()
        p, _ = insert_place_once(s, m, t, NewPlace(0, None, 0.0, np.eye(4), np.array([1.0, 0.0], np.float32), far))
        s.commit()
        hit = {"place_id": p.id, "pose": np.eye(4).reshape(-1).tolist(), "descriptor_distance_sq": 0.1}
        places, match, _ = verify_hits(s, m.id, [hit], query, None, 10)
        assert s.scalar(select(Map.id)) == m.id
    _json.dumps(places, allow_nan=False)  # raises on inf / nan
    assert match != "confident"
    engine.dispose()
