"""Concurrent requests on SQLite and PostgreSQL: races end in a 409, never a 500."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

from tests.service.conftest import ADMIN, make_settings, running_client


def test_concurrent_creates_of_one_map_are_one_map_and_a_409(database_url, tmp_path):
    """Two admins create the same map at once: one 201, one 409, never a 500 (on PostgreSQL the loser
    fails on the unique constraint)."""
    with running_client(make_settings(tmp_path, database_url)) as c:
        for i in range(5):
            with ThreadPoolExecutor(4) as pool:
                codes = sorted(pool.map(lambda _: c.post("/v1/admin/maps", json={"name": f"race-{i}"},
                                                           headers=ADMIN).status_code, range(4)))
            assert codes == [201, 409, 409, 409]
