"""Stopping ``gspr serve`` in the middle of a dataset ingest and starting it again on the same database: the
ingest resumes (posting the traversal again) and ends with every window stored exactly once."""

from __future__ import annotations

import contextlib
import sqlite3

import httpx
import pytest

from gspr.pipeline import DEFAULT_MODELS
from tests.service.conftest import ADMIN, serve_process, wait_until
from tests.service.datasets import write_route_dataset

#: frames in the route: 10 windows of 3 frames (centres 1..10), enough that the stop lands mid-ingest.
FRAMES = 12


def _traversal(http: httpx.Client) -> dict:
    return http.get("/v1/admin/maps/route/traversals/day", headers=ADMIN).json()


def _stored(db) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """(window index, places) and (window index, jobs) rows for indices stored more than once, and counts."""
    with contextlib.closing(sqlite3.connect(db)) as conn:
        places = conn.execute("SELECT window_index, count(*) FROM places GROUP BY window_index").fetchall()
        jobs = conn.execute("SELECT window_index, count(*) FROM jobs WHERE window_index IS NOT NULL "
                            "GROUP BY window_index").fetchall()
    return places, jobs


@pytest.mark.slow
def test_ingest_resumes_after_a_restart_and_stores_every_window_once(tmp_path):
    dataset = write_route_dataset(tmp_path / "route", n_frames=FRAMES, traversals=("day",))
    db = tmp_path / "gspr.sqlite"
    env = dict(GSPR_DATABASE_URL=f"sqlite:///{db}", GSPR_PIPELINE_PRESET="lidar-only",
               GSPR_MODEL_PATH=str(DEFAULT_MODELS["lidar-only"]), GSPR_DATASET_ROOTS=str(tmp_path), GSPR_LEASE_SECONDS="3")
    source = {"name": "day", "source": {"path": str(dataset), "traversal": "day"}}

    with serve_process(tmp_path, **env) as server, httpx.Client(base_url=server.url, timeout=60) as http:
        assert http.post("/v1/admin/maps", json={"name": "route"}, headers=ADMIN).status_code == 201
        r = http.post("/v1/admin/maps/route/traversals", json=source, headers=ADMIN)
        assert r.status_code == 201, r.text
        expected = r.json()["expected_windows"]
        assert expected == FRAMES - 2
        wait_until(lambda: _traversal(http)["places"] >= 1, timeout=180, interval=0.2)
    # the server is stopped (SIGINT, as an operator's Ctrl-C or a container stop) with the ingest under way
    done_before, _ = _stored(db)
    assert 1 <= len(done_before) < expected, done_before

    with serve_process(tmp_path, **env) as server, httpx.Client(base_url=server.url, timeout=60) as http:
        r = http.post("/v1/admin/maps/route/traversals", json=source, headers=ADMIN)
        assert r.status_code == 200, r.text  # resumed, not created
        t = wait_until(lambda: (j := _traversal(http))["windows"]["succeeded"] + j["windows"]["failed"] == expected
                       and j, timeout=240, interval=0.5)
        assert t["failed_windows"] == [] and t["places"] == expected and t["progress"] == 1

    places, jobs = _stored(db)
    assert sorted(i for i, _ in places) == list(range(expected))  # every window ...
    assert all(n == 1 for _, n in places) and all(n == 1 for _, n in jobs)  # ... once, by one job
