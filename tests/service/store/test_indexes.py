"""The map index on SQLite (in-process exact search) and PostgreSQL (pgvector): kept in step with the places
table on insert and delete, and rebuilt from it at start-up."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import text

from gspr_service.store.db import make_engine, make_sessionmaker
from gspr_service.store.indexes import MapIndexes
from gspr_service.store.migrate import upgrade
from gspr_service.store.models import Map, Traversal
from gspr_service.store.pgvector_index import PLACE_VECTORS, PgVectorIndex
from gspr_service.store.places import NewPlace, add_described_places, delete_traversal_rows, traversal_place_ids
from gspr_service.store.search import top_k
from tests.factories import pose

DIM = 16


@pytest.fixture
def engine(database_url):
    e = make_engine(database_url)
    upgrade(e)
    yield e
    e.dispose()


def _unit(rng, n):
    v = rng.normal(size=(n, DIM)).astype(np.float32)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _ingest(s, indexes, m, name, role, vectors):
    t = Traversal(map_id=m.id, name=name, role=role)
    s.add(t)
    s.flush()
    news = [NewPlace(i, None, float(i), pose(10.0 * i, 0), v) for i, v in enumerate(vectors)]
    created, _ = add_described_places(s, m, t, news)
    s.commit()
    if role == "database":
        indexes.add(m.id, DIM, np.array([p.id for p in created]), vectors)
    return t, [p.id for p in created]


def test_index_follows_the_places_table(engine):
    rng = np.random.default_rng(0)
    sessions = make_sessionmaker(engine)
    indexes = MapIndexes(engine, "auto")
    assert indexes.kind == ("pgvector" if engine.dialect.name == "postgresql" else "exact")
    db_vectors, other = _unit(rng, 30), _unit(rng, 5)
    with sessions() as s:
        m = Map(name="m", descriptor_dim=DIM, description="")
        s.add(m)
        s.commit()
        t_db, db_ids = _ingest(s, indexes, m, "db", "database", db_vectors)
        _ingest(s, indexes, m, "q", "query", other)  # query traversals are not searchable
        assert indexes.size(m.id, DIM) == 30

        noisy = db_vectors[[4, 17]] + 0.01 * rng.normal(size=(2, DIM)).astype(np.float32)
        hits = top_k(s, indexes, m, noisy / np.linalg.norm(noisy, axis=1, keepdims=True), k=5)
        assert [h[0].place_id for h in hits] == [db_ids[4], db_ids[17]]
        assert [h[0].window_index for h in hits] == [4, 17] and hits[0][0].traversal == "db"
        d = [x.distance for x in hits[0]]
        assert d == sorted(d) and hits[0][0].score == pytest.approx(1 - d[0] / 2)

        # exact search: compare with brute force over the table
        q = _unit(rng, 3)
        ids, dist = indexes.search(m.id, DIM, q, 7)
        brute = ((q[:, None, :] - db_vectors[None]) ** 2).sum(-1)
        order = np.argsort(brute, axis=1)[:, :7]
        np.testing.assert_array_equal(ids, np.array(db_ids)[order])
        np.testing.assert_allclose(dist, np.take_along_axis(brute, order, 1), rtol=1e-4, atol=1e-5)

        # more k than places: padded with -1
        ids, dist = indexes.search(m.id, DIM, q[:1], 40)
        assert (ids[0, 30:] == -1).all() and np.isinf(dist[0, 30:]).all()

        # a fresh process rebuilds the same index from the table
        rebuilt = MapIndexes(engine, "auto")
        assert rebuilt.rebuild(s) == {m.id: 30}
        np.testing.assert_array_equal(rebuilt.search(m.id, DIM, q, 7)[0], np.array(db_ids)[order])

        # deleting the traversal removes its vectors
        gone = traversal_place_ids(s, t_db.id)
        delete_traversal_rows(s, t_db)
        s.commit()
        indexes.remove(m.id, DIM, gone)
        assert indexes.size(m.id, DIM) == 0
        assert (indexes.search(m.id, DIM, q, 3)[0] == -1).all()


@pytest.mark.parametrize("database_url", ["postgres"], indirect=True)
def test_pgvector_rows_lost_in_a_crash_are_restored_at_start_up(engine):
    rng = np.random.default_rng(1)
    sessions = make_sessionmaker(engine)
    indexes = MapIndexes(engine, "pgvector")
    with sessions() as s:
        m = Map(name="m", descriptor_dim=DIM, description="")
        s.add(m)
        s.commit()
        vectors = _unit(rng, 10)
        _, ids = _ingest(s, indexes, m, "db", "database", vectors)
    with engine.begin() as conn:  # the process died after committing places, before indexing three of them
        conn.execute(text(f"DELETE FROM {PLACE_VECTORS} WHERE place_id IN ({ids[2]}, {ids[5]}, {ids[9]})"))
    assert len(PgVectorIndex(engine, m.id, DIM)) == 7
    with sessions() as s:
        assert MapIndexes(engine, "auto").rebuild(s) == {m.id: 10}
    got, dist = PgVectorIndex(engine, m.id, DIM).search(vectors[[5]], 1)
    assert got[0, 0] == ids[5] and dist[0, 0] == pytest.approx(0.0, abs=1e-6)
