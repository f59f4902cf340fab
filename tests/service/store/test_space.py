"""Uploaded query windows are deleted once their job finishes (succeeded or failed) and SQLite gives their
space back to the file system (incremental vacuum)."""

from __future__ import annotations

import sqlite3
import time

from sqlalchemy import func, select

from gspr.data.codec import encode_window
from gspr_service.store.models import WindowBlob
from tests.factories import make_window
from tests.service.conftest import ADMIN, CLIENT, MSGPACK, make_settings, running_client, wait_until
from tests.service.jobs.work_functions import range_histogram


def _size(db) -> int:
    return sum(p.stat().st_size for p in db.parent.glob(db.name + "*"))


def test_finished_query_windows_are_deleted_and_their_space_reclaimed(tmp_path):
    db = tmp_path / "gspr.sqlite"
    settings = make_settings(tmp_path, database_url=f"sqlite:///{db}", vacuum_interval_seconds=0.2)
    with running_client(settings, range_histogram) as c:
        with sqlite3.connect(db) as conn:
            assert conn.execute("PRAGMA auto_vacuum").fetchone()[0] == 2  # incremental
        assert c.post("/v1/admin/maps", json={"name": "m"}, headers=ADMIN).status_code == 201
        ids = []
        for i in range(4):
            window = make_window(seed=i, n_points=200_000).as_query()  # ~10 MB each
            if i == 3:
                window.meta["fail"] = "this one fails"
            r = c.post("/v1/maps/m/queries", content=encode_window(window), headers={**CLIENT, "content-type": MSGPACK})
            assert r.status_code == 202
            ids.append(r.json()["id"])
        peak = _size(db)
        assert peak > 30e6
        jobs = [c.get(f"/v1/jobs/{j}", params={"wait": 30}, headers=CLIENT).json() for j in ids]
        assert [j["status"] for j in jobs] == ["succeeded"] * 3 + ["failed"]
        with c.app.state.service.sessions() as s:
            assert s.scalar(select(func.count()).select_from(WindowBlob)) == 0
        wait_until(lambda: _size(db) < peak / 4, timeout=20, interval=0.2)
        time.sleep(0.1)
