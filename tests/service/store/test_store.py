"""The store on SQLite and on a real PostgreSQL: migrations, places, the job queue, idempotency keys."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import func, select, text

from gspr_service.store import idempotency
from gspr_service.store import jobs as jobq
from gspr_service.store.db import make_engine
from gspr_service.store.migrate import alembic_config, upgrade
from gspr_service.store.models import Base, Job, Map, Place, Traversal
from gspr_service.store.pgvector_index import PLACE_VECTORS
from gspr_service.store.places import NewPlace, add_described_places, insert_place_once
from gspr_service.core.errors import Conflict
from tests.factories import pose


def _map_and_traversal(s, role="database", dim=4):
    m = Map(name="city", descriptor_dim=dim, description="")
    s.add(m)
    s.flush()
    t = Traversal(map_id=m.id, name="drive-1", role=role)
    s.add(t)
    s.commit()
    return m, t


def _place(i: int, dim=4, x=0.0) -> NewPlace:
    v = np.zeros(dim, dtype=np.float32)
    v[i % dim] = 1.0
    return NewPlace(i, f"w{i}", 100.0 + i, pose(x + i, 0.0), v)


def test_migrations_create_exactly_the_models(database_url):
    engine = make_engine(database_url)
    upgrade(engine)
    upgrade(engine)  # a second start-up is a no-op
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"include_name": lambda name, kind, _: not (kind == "table" and name == PLACE_VECTORS)})
        assert compare_metadata(ctx, Base.metadata) == []
        head = ScriptDirectory.from_config(alembic_config()).get_current_head()
        assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar_one() == head
        if engine.dialect.name == "sqlite":
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar_one() == "wal"
        else:  # the PostgreSQL under test bundles pgvector, so the search table must exist
            assert conn.execute(text(f"SELECT count(*) FROM {PLACE_VECTORS}")).scalar_one() == 0
    engine.dispose()


def test_a_window_is_one_place_however_often_it_is_written(sessions):
    with sessions() as s:
        m, t = _map_and_traversal(s)
        first, created = insert_place_once(s, m, t, _place(3))
        s.commit()
        again, created_again = insert_place_once(s, m, t, _place(3, x=50.0))
        s.commit()
        assert created and not created_again
        assert again.id == first.id and again.x == pytest.approx(3.0)  # the first write wins
        assert s.scalar(select(func.count()).select_from(Place)) == 1


def test_described_places_are_idempotent_and_conflicts_name_the_entry(sessions):
    with sessions() as s:
        m, t = _map_and_traversal(s)
        created, unchanged = add_described_places(s, m, t, [_place(0), _place(1)])
        s.commit()
        assert (len(created), unchanged) == (2, 0)
        created, unchanged = add_described_places(s, m, t, [_place(1), _place(2)])
        s.commit()
        assert (len(created), unchanged) == (1, 1)
        changed = NewPlace(1, "w1", 101.0, pose(1.0, 0.0), np.array([0, 0, 0, 1], dtype=np.float32))
        with pytest.raises(Conflict) as err:
            add_described_places(s, m, t, [_place(2), changed])
        assert err.value.field == "body.places.1"


def _jobs(s, m, n, max_attempts=2):
    ids = [jobq.create_job(s, map_id=m.id, kind=jobq.QUERY, max_attempts=max_attempts, params={}).id for _ in range(n)]
    s.commit()
    return ids


def test_leases_are_exclusive_and_expired_ones_are_taken_again(sessions):
    with sessions() as s:
        m, _ = _map_and_traversal(s)
        ids = _jobs(s, m, 3)
    with sessions() as a, sessions() as b:
        la = jobq.lease_jobs(a, 2, lease_seconds=10, now=1000.0)
        lb = jobq.lease_jobs(b, 5, lease_seconds=10, now=1000.0)
        assert len(la) == 2 and len(lb) == 1
        assert {x.job_id for x in la} | {x.job_id for x in lb} == set(ids)
        assert jobq.lease_jobs(b, 5, lease_seconds=10, now=1005.0) == []  # all leases live
        # renewing one keeps it; the others expire and are leased again with a second attempt
        assert jobq.renew_lease(a, la[0], lease_seconds=10, now=1008.0)
        a.commit()
        again = jobq.lease_jobs(b, 5, lease_seconds=10, now=1011.0)
        assert {x.job_id for x in again} == {la[1].job_id, lb[0].job_id}
        assert all(x.attempt == 2 for x in again)
        # the stale holder can no longer renew or fail it
        assert not jobq.renew_lease(a, la[1], lease_seconds=10, now=1011.0)
        assert not jobq.fail_job(a, la[1], "late")
        a.commit()
        # after max_attempts (2) lost workers a job is failed, not leased a third time; the renewed one,
        # lost once, gets its second attempt
        last = jobq.lease_jobs(b, 5, lease_seconds=10, now=1030.0)
        assert [(x.job_id, x.attempt) for x in last] == [(la[0].job_id, 2)]
        b.expire_all()
        failed = b.scalars(select(Job).where(Job.status == jobq.FAILED)).all()
        assert {j.id for j in failed} == {la[1].job_id, lb[0].job_id}
        assert all("lost on all 2 attempts" in j.error for j in failed)


def test_a_result_is_accepted_once(sessions):
    with sessions() as s:
        m, _ = _map_and_traversal(s)
        (job_id,) = _jobs(s, m, 1)
        first = jobq.lease_jobs(s, 1, lease_seconds=1, now=1000.0)[0]
        second = jobq.lease_jobs(s, 1, lease_seconds=1, now=1002.0)[0]  # the first lease expired
        assert (first.attempt, second.attempt) == (1, 2)
        assert jobq.complete_job(s, job_id, {"attempt": 1})  # the slow first attempt finishes first: it wins
        assert not jobq.complete_job(s, job_id, {"attempt": 2})
        s.commit()
        s.expire_all()
        job = s.get(Job, job_id)
        assert job.status == jobq.SUCCEEDED and job.result == {"attempt": 1} and job.lease_token is None


def test_idempotency_keys(sessions):
    with sessions() as s:
        assert idempotency.claim(s, "p", "k1", "h1", ttl_seconds=60).outcome == "new"
        assert idempotency.claim(s, "p", "k1", "h1", ttl_seconds=60).outcome == "in_progress"
        idempotency.store_response(s, "p", "k1", 202, "application/json", b'{"a":1}')
        replay = idempotency.claim(s, "p", "k1", "h1", ttl_seconds=60)
        assert (replay.outcome, replay.status, replay.body) == ("replay", 202, b'{"a":1}')
        assert idempotency.claim(s, "p", "k1", "h2", ttl_seconds=60).outcome == "mismatch"
        assert idempotency.claim(s, "other", "k1", "h2", ttl_seconds=60).outcome == "new"  # keys are per caller
        idempotency.release(s, "p", "k1")
        assert idempotency.claim(s, "p", "k1", "h2", ttl_seconds=60).outcome == "new"


def test_concurrent_writers_of_one_batch_make_one_set_of_places(sessions):
    """Writer B sends the same batch while A's insert is uncommitted: B waits, then finds A's rows
    (PostgreSQL: B's insert fails on the unique index and the batch is checked again)."""
    with sessions() as s:
        m, t = _map_and_traversal(s)
    batch = [_place(i) for i in range(5)]
    results = {}
    with sessions() as a:
        ma, ta = a.get(Map, m.id), a.get(Traversal, t.id)
        created_a, _ = add_described_places(a, ma, ta, batch)
        a.flush()

        def writer_b():
            with sessions() as b:
                results["b"] = add_described_places(b, b.get(Map, m.id), b.get(Traversal, t.id), batch)
                b.commit()

        thread = threading.Thread(target=writer_b)
        thread.start()
        time.sleep(0.5)
        assert thread.is_alive()  # B waits on A's lock
        a.commit()
        thread.join(30)
    created_b, unchanged_b = results["b"]
    assert len(created_a) == 5 and created_b == [] and unchanged_b == 5
    with sessions() as s:
        assert s.scalar(select(func.count()).select_from(Place)) == 5

