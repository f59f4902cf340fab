"""A dataset ingest killed with SIGKILL (no clean-up of any kind) leaves every stored place with its geometry
row: a place and its local map are one transaction. Started again, the ingest completes with both for every
window, and the geometry decodes."""

from __future__ import annotations

import contextlib
import os
import signal
import sqlite3

import httpx
import pytest

from gspr.pipeline import DEFAULT_MODELS
from gspr.verify import decode_geometry
from tests.service.conftest import ADMIN, serve_process, wait_until
from tests.service.datasets import write_route_dataset

FRAMES = 12


def _rows(db) -> tuple[int, int, int, list[bytes]]:
    """(places, geometry rows, places without geometry, blobs)."""
    with contextlib.closing(sqlite3.connect(db)) as conn:
        places = conn.execute("SELECT count(*) FROM places").fetchone()[0]
        geoms = conn.execute("SELECT count(*) FROM place_geometry").fetchone()[0]
        orphans = conn.execute("SELECT count(*) FROM places p LEFT JOIN place_geometry g ON g.place_id = p.id "
                               "WHERE g.place_id IS NULL").fetchone()[0]
        blobs = [r[0] for r in conn.execute("SELECT data FROM place_geometry")]
    return places, geoms, orphans, blobs


@pytest.mark.slow
def test_kill_9_during_ingest_leaves_no_place_without_its_geometry(tmp_path):
    dataset = write_route_dataset(tmp_path / "route", n_frames=FRAMES, traversals=("day",))
    db = tmp_path / "gspr.sqlite"
    env = dict(GSPR_DATABASE_URL=f"sqlite:///{db}", GSPR_PIPELINE_PRESET="lidar-only",
               GSPR_MODEL_PATH=str(DEFAULT_MODELS["lidar-only"]), GSPR_DATASET_ROOTS=str(tmp_path), GSPR_LEASE_SECONDS="3")
    source = {"name": "day", "source": {"path": str(dataset), "traversal": "day"}}
    expected = FRAMES - 2

    with serve_process(tmp_path, **env) as server, httpx.Client(base_url=server.url, timeout=60) as http:
        assert http.post("/v1/admin/maps", json={"name": "route"}, headers=ADMIN).status_code == 201
        assert http.post("/v1/admin/maps/route/traversals", json=source, headers=ADMIN).status_code == 201
        wait_until(lambda: _rows(db)[0] >= 2, timeout=180, interval=0.05)
        os.kill(server.pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(server.pid, 0)
    places, geoms, orphans, _ = _rows(db)
    assert 2 <= places < expected and orphans == 0 and geoms == places

    with serve_process(tmp_path, **env) as server, httpx.Client(base_url=server.url, timeout=60) as http:
        assert http.post("/v1/admin/maps/route/traversals", json=source, headers=ADMIN).status_code == 200
        wait_until(lambda: _rows(db)[0] == expected, timeout=240, interval=0.5)
    places, geoms, orphans, blobs = _rows(db)
    assert places == geoms == expected and orphans == 0
    assert all(len(decode_geometry(b)) >= 0 for b in blobs)
