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
