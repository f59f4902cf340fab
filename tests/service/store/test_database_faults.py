"""A locked or full SQLite database: the request gets a clear 503 (field ``database``, Retry-After), nothing of
it is stored, and the same request succeeds once the database is free again."""

from __future__ import annotations

import contextlib
import errno
import os
import sqlite3
import subprocess
import time
from pathlib import Path

import pytest
from sqlalchemy import event

from gspr.data.codec import encode_window
from tests.factories import make_window
from tests.service.conftest import ADMIN, MSGPACK, make_settings, running_client

#: the busy timeout these servers run with: the lock below is held for several times longer.
BUSY_TIMEOUT_S = 0.3
WINDOW_URL = "/v1/admin/maps/m/traversals/db/windows"


def _prepare(client) -> None:
    assert client.post("/v1/admin/maps", json={"name": "m", "descriptor_dim": 8}, headers=ADMIN).status_code == 201
    assert client.post("/v1/admin/maps/m/traversals", json={"name": "db"}, headers=ADMIN).status_code == 201


def _put(client, index: int, seed: int):
    return client.put(f"{WINDOW_URL}/{index}", content=encode_window(make_window(seed=seed)),
                      headers={**ADMIN, "content-type": MSGPACK})


def _stored(db_path: Path) -> tuple[int, int, str]:
    """(window jobs, blobs, integrity) as a separate connection sees them."""
    with contextlib.closing(sqlite3.connect(db_path)) as conn:
        windows = conn.execute("SELECT count(*) FROM jobs WHERE window_index IS NOT NULL").fetchone()[0]
        blobs = conn.execute("SELECT count(*) FROM window_blobs").fetchone()[0]
        return windows, blobs, conn.execute("PRAGMA integrity_check").fetchone()[0]


def _assert_503(r, why: str) -> None:
    assert r.status_code == 503, r.text
    error = r.json()["error"]
    assert error["field"] == "database" and why in error["message"] and "nothing was written" in error["message"]
    assert int(r.headers["Retry-After"]) > 0


def test_locked_database_is_a_503_and_nothing_is_written(tmp_path):
    from tests.service.jobs.work_functions import range_histogram

    db = tmp_path / "gspr.sqlite"
    settings = make_settings(tmp_path, f"sqlite:///{db}", sqlite_busy_timeout_seconds=BUSY_TIMEOUT_S)
    with running_client(settings, range_histogram) as client:
        _prepare(client)
        assert _put(client, 0, seed=0).status_code == 202
        before = _stored(db)

        job_id = _put(client, 0, seed=0).json()["job_id"]  # the same bytes again: the existing job
        holder = sqlite3.connect(db, isolation_level=None)
        holder.execute("BEGIN EXCLUSIVE")  # another process's writer, holding its lock past the busy timeout
        try:
            t0 = time.monotonic()
            _assert_503(_put(client, 1, seed=1), "busy")
            assert time.monotonic() - t0 >= BUSY_TIMEOUT_S  # it waited for the lock before giving up
            _assert_503(client.post("/v1/admin/maps", json={"name": "other"}, headers=ADMIN), "busy")
            # reads take no write lock (WAL readers): they answer at once while the writer holds it
            t0 = time.monotonic()
            query = client.post("/v1/maps/m/queries:descriptor", json={"descriptor": [1.0] * 8, "k": 1}, headers=ADMIN)
            assert query.status_code == 200, query.text
            assert client.get(f"/v1/jobs/{job_id}", headers=ADMIN).status_code == 200
            assert client.get("/metrics").status_code == 200
            assert time.monotonic() - t0 < BUSY_TIMEOUT_S
        finally:
            holder.rollback()
            holder.close()

        assert _stored(db) == before  # the refused upload left no window, no blob
        assert _put(client, 1, seed=1).status_code == 202  # and the same request goes through now
        assert client.get("/v1/admin/maps/m/traversals/db", headers=ADMIN).json()["next_index"] == 2


@contextlib.contextmanager
def _tiny_filesystem(path: Path, size: str = "8m"):
    """A small tmpfs at ``path`` (needs root and mount); skips the test where it cannot be mounted."""
    path.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs: {r.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def _fill(directory: Path) -> Path:
    """Write a file until the filesystem has no space left."""
    filler = directory / "filler"
    chunk = b"\0" * 65536
    with open(filler, "wb") as f:
        try:
            while True:
                f.write(chunk)
                f.flush()
        except OSError as exc:
            assert exc.errno == errno.ENOSPC, exc
    return filler


def test_full_disk_is_a_503_and_nothing_is_written(tmp_path):
    """The database on a real (tmpfs) filesystem that runs out of space mid-upload."""
    from tests.service.jobs.work_functions import range_histogram

    with _tiny_filesystem(tmp_path / "disk") as disk:
        db = disk / "gspr.sqlite"
        with running_client(make_settings(tmp_path, f"sqlite:///{db}"), range_histogram) as client:
            _prepare(client)
            assert _put(client, 0, seed=0).status_code == 202
            before = _stored(db)
            filler = _fill(disk)
            try:
                _assert_503(_put(client, 1, seed=1), "out of space")
            finally:
                filler.unlink()
            assert _stored(db) == before
            assert _put(client, 1, seed=1).status_code == 202
            assert _stored(db)[:2] == (before[0] + 1, before[1] + 1)


def test_full_database_is_a_503_and_nothing_is_written(tmp_path):
    """The same without a mount: SQLite's ``max_page_count`` caps the file at its current size on every
    connection of the server's pool, which SQLite reports as it does a full disk (SQLITE_FULL)."""
    from tests.service.jobs.work_functions import range_histogram

    db = tmp_path / "gspr.sqlite"
    with running_client(make_settings(tmp_path, f"sqlite:///{db}"), range_histogram) as client:
        _prepare(client)
        assert _put(client, 0, seed=0).status_code == 202
        engine = client.app.state.service.engine
        cap = {"pages": None}

        @event.listens_for(engine, "checkout")
        def _cap(dbapi_conn, _record, _proxy) -> None:  # noqa: ANN001 - DB-API connection
            if cap["pages"] is not None:
                dbapi_conn.execute(f"PRAGMA max_page_count={cap['pages']}")

        with contextlib.closing(sqlite3.connect(db)) as conn:
            conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            cap["pages"] = conn.execute("PRAGMA page_count").fetchone()[0]
        before = _stored(db)
        _assert_503(_put(client, 1, seed=1), "out of space")
        assert _stored(db) == before
        cap["pages"] = 1 << 30
        assert _put(client, 1, seed=1).status_code == 202
        assert _stored(db)[:2] == (before[0] + 1, before[1] + 1)


def _stored_postgres(url: str) -> tuple[int, int, int]:
    """(window jobs, blobs, maps) as a separate connection sees them."""
    from sqlalchemy import create_engine, text

    engine = create_engine(url)
    try:
        with engine.connect() as conn:
            return (conn.execute(text("SELECT count(*) FROM jobs WHERE window_index IS NOT NULL")).scalar_one(),
                    conn.execute(text("SELECT count(*) FROM window_blobs")).scalar_one(),
                    conn.execute(text("SELECT count(*) FROM maps")).scalar_one())
    finally:
        engine.dispose()


def test_locked_postgres_table_is_a_503_and_nothing_is_written(tmp_path, postgres_url):
    """PostgreSQL's counterpart of the SQLite busy timeout: another session holds a table lock past the service's
    ``postgres_lock_timeout_seconds``; the write waits that long, then fails with SQLSTATE 55P03 as a 503."""
    import psycopg

    from gspr_service.store.db import create_database
    from tests.service.jobs.work_functions import range_histogram

    url = create_database(postgres_url, f"locks_{os.getpid()}")
    settings = make_settings(tmp_path, url, postgres_lock_timeout_seconds=BUSY_TIMEOUT_S)
    with running_client(settings, range_histogram) as client:
        _prepare(client)
        assert _put(client, 0, seed=0).status_code == 202
        before = _stored_postgres(url)

        libpq_url = url.replace("postgresql+psycopg://", "postgresql://", 1)
        with psycopg.connect(libpq_url) as holder:  # another session, holding write locks in an open transaction
            holder.execute("LOCK TABLE window_blobs, maps IN EXCLUSIVE MODE")
            try:
                t0 = time.monotonic()
                _assert_503(_put(client, 1, seed=1), "busy")
                assert time.monotonic() - t0 >= BUSY_TIMEOUT_S  # it waited for the lock before giving up
                _assert_503(client.post("/v1/admin/maps", json={"name": "other"}, headers=ADMIN), "busy")
            finally:
                holder.rollback()

        assert _stored_postgres(url) == before  # no window job, no blob, no map of the refused requests
        assert _put(client, 1, seed=1).status_code == 202  # and the same request goes through now
        assert client.get("/v1/admin/maps/m/traversals/db", headers=ADMIN).json()["next_index"] == 2
        assert _stored_postgres(url) == (before[0] + 1, before[1] + 1, before[2])


def test_postgres_statement_timeout_is_a_busy_database(postgres_url):
    """A statement past ``postgres_statement_timeout_seconds`` is cancelled and reported as a busy database, and
    the URL's own libpq options survive beside the service's timeouts."""
    from sqlalchemy import text
    from sqlalchemy.exc import OperationalError

    from gspr_service.api.errors import database_unavailable_message
    from gspr_service.store.db import DatabaseTimeouts, make_engine

    base, _, query = postgres_url.partition("?")
    url = f"{base}?{query}&options=-c%20application_name%3Dgspr-faults"
    engine = make_engine(url, DatabaseTimeouts(postgres_lock_ms=1500, postgres_statement_ms=200))
    try:
        with engine.connect() as conn:
            assert conn.execute(text("SHOW lock_timeout")).scalar_one() == "1500ms"
            assert conn.execute(text("SHOW application_name")).scalar_one() == "gspr-faults"
            with pytest.raises(OperationalError) as caught:
                conn.execute(text("SELECT pg_sleep(2)"))
        assert caught.value.orig.sqlstate == "57014"
        assert "statement timeout" in database_unavailable_message(caught.value)
    finally:
        engine.dispose()
