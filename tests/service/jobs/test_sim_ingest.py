"""Simulated drives (gspr.sim) through the service: dataset ingest, window uploads and queries with real
windows (six JPEG cameras with label PNGs, a 32-beam LiDAR, boxes), described by the test work function."""

from __future__ import annotations

import numpy as np

from gspr.data.codec import encode_window
from gspr.data.dataset import Dataset
from tests.service.conftest import ADMIN, CLIENT, MSGPACK, make_settings, running_client, wait_until
from tests.service.jobs.work_functions import range_histogram


def test_sim_drive_ingest_and_query(sim_dataset, tmp_path):
    ds = Dataset(sim_dataset)
    day, night = list(ds.traversals)
    settings = make_settings(tmp_path, dataset_roots=[sim_dataset.parent])
    with running_client(settings, range_histogram) as c:
        c.post("/v1/admin/maps", json={"name": "sim"}, headers=ADMIN)
        r = c.post("/v1/admin/maps/sim/traversals", headers=ADMIN,
                   json={"name": "day", "source": {"path": str(sim_dataset), "traversal": day}})
        assert r.status_code == 201 and r.json()["expected_windows"] == 3
        t = wait_until(lambda: (j := c.get("/v1/admin/maps/sim/traversals/day", headers=ADMIN).json())["progress"] == 1
                       and j, timeout=60)
        assert t["windows"]["succeeded"] == 3 and t["failed_windows"] == []
        place = c.get("/v1/maps/sim/places/1", headers=CLIENT).json()
        np.testing.assert_allclose(np.reshape(place["pose"], (4, 4)), ds.traversals[day].records[1].gt_pose)

        # the other drive, uploaded window by window as a vehicle fleet would (global poses)
        c.post("/v1/admin/maps/sim/traversals", json={"name": "night", "role": "query"}, headers=ADMIN)
        for i, window in enumerate(ds.windows(night)):
            r = c.put(f"/v1/admin/maps/sim/traversals/night/windows/{i}", content=encode_window(window),
                      headers={**ADMIN, "content-type": MSGPACK})
            assert r.status_code == 202, r.text
        wait_until(lambda: c.get("/v1/admin/maps/sim/traversals/night", headers=ADMIN).json()["places"] == 3, timeout=60)
        rec = c.get("/v1/maps/sim/metrics/recall", params={"traversal": "night"}, headers=CLIENT).json()
        assert rec["queries"] == 3 and set(rec["recall"]) == {"1", "5", "10"}

        # a vehicle's query: relative poses, JSON this time
        window = ds.window(day, 2).as_query()
        r = c.post("/v1/maps/sim/queries?k=2&wait=30", content=encode_window(window, "json"),
                   headers={**CLIENT, "content-type": "application/json"})
        assert r.status_code == 200, r.text
        hits = r.json()["result"]["places"]
        assert hits[0]["traversal"] == "day" and hits[0]["window_index"] == 1 and hits[0]["distance"] < 1e-9
