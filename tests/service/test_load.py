"""A short bounded load (bench/_loadgen.py, the code of bench/service_load.py) against a real uvicorn server:
every answer well-formed, no errors, and the writes made during the load all stored."""

from __future__ import annotations

import asyncio

import httpx
import numpy as np
import pytest

from gspr.client import Client
from gspr.data.codec import encode_window
from gspr_service.background import BackgroundServer
from bench._loadgen import (
    MIXED_MIX,
    BadAnswer,
    LoadConfig,
    LoadTarget,
    check_descriptor_answer,
    post_places,
    run_load,
    sample_place_ids,
)
from gspr_service.main import create_app
from tests.factories import make_window
from tests.service.conftest import (
    ADMIN_KEY,
    CLIENT_KEY,
    MSGPACK,
    make_settings,
    wait_until,
)

DIM, PLACES, K = 8, 300, 5


def test_mixed_load_has_no_errors_and_every_answer_is_well_formed(tmp_path):
    from tests.service.jobs.work_functions import range_histogram

    app = create_app(make_settings(tmp_path, descriptor_dim=DIM), range_histogram)
    with BackgroundServer(app) as server, httpx.Client(base_url=server.url, timeout=30,
                                                       headers={"X-API-Key": ADMIN_KEY}) as http:
        http.post("/v1/admin/maps", json={"name": "m"}).raise_for_status()
        for name in ("db", "writes", "uploads"):
            http.post("/v1/admin/maps/m/traversals", json={"name": name}).raise_for_status()
        vectors = np.random.default_rng(0).standard_normal((PLACES, DIM))
        admin = Client(server.url, ADMIN_KEY)
        post_places(admin, "m", "db", vectors / np.linalg.norm(vectors, axis=1, keepdims=True), batch=100)
        job_id = http.put("/v1/admin/maps/m/traversals/uploads/windows/0", content=encode_window(make_window()),
                          headers={"content-type": MSGPACK}).json()["job_id"]
        wait_until(lambda: http.get(f"/v1/jobs/{job_id}").json()["status"] == "succeeded")
        place_ids = sample_place_ids(admin, "m", 100)
        admin.close()
        assert len(place_ids) >= 50 and all(isinstance(p, int) for p in place_ids)

        target = LoadTarget(url=server.url, map="m", client_key=CLIENT_KEY, dim=DIM, k=K, place_ids=place_ids,
                            job_ids=(job_id,), admin_key=ADMIN_KEY, write_traversal="writes", write_start=0)
        result = asyncio.run(run_load(target, LoadConfig(clients=6, seconds=3.0, timeout_s=10.0, mix=MIXED_MIX)))

        assert result.errors == 0, result.error_samples
        assert set(result.by_kind) == set(MIXED_MIX)
        assert all(s.requests > 0 for s in result.by_kind.values()), result.by_kind
        assert result.requests == sum(s.requests for s in result.by_kind.values())
        assert result.latency.p50_ms <= result.latency.p99_ms <= result.latency.max_ms
        writes = http.get("/v1/admin/maps/m/traversals/writes").json()
        assert writes["places"] == result.by_kind["write"].requests  # every write answered 2xx is stored


def _hit(d: float, pid: int = 1) -> dict:
    return {"place_id": pid, "distance": d, "score": 1 - d / 2}


@pytest.mark.parametrize("places, why", [
    ([_hit(0.1), _hit(0.3)], "expected 3 places"),
    ([_hit(0.1), _hit(0.3), _hit(0.2)], "not sorted"),
    ([_hit(0.1), _hit(0.2), {**_hit(0.3), "score": 0.5}], "score"),
    ([_hit(0.1), _hit(0.2), {"distance": 0.3}], "malformed"),
])
def test_malformed_descriptor_answers_are_errors(places, why):
    check_descriptor_answer({"places": [_hit(0.1), _hit(0.2), _hit(0.2)]}, 3)
    with pytest.raises(BadAnswer, match=why):
        check_descriptor_answer({"places": places}, 3)


def test_a_mix_needing_what_the_target_lacks_is_refused():
    with pytest.raises(ValueError, match="target.job_ids"):
        asyncio.run(run_load(LoadTarget(url="http://127.0.0.1:9", map="m", client_key="c", dim=DIM, place_ids=(1,),
                                        admin_key="a", write_traversal="w"),
                             LoadConfig(clients=1, seconds=1, mix=MIXED_MIX)))
    with pytest.raises(ValueError, match="mix"):
        LoadConfig(mix={"descriptor": 1.0, "uploads": 1.0})
