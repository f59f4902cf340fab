"""Place geometry rows on SQLite and PostgreSQL: written with their place, read back byte for byte, deleted
with it; places without one (older maps) are simply absent; a map's verification thresholds."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import func, select

from gspr_service.store.models import Map, MapVerification, Place, PlaceGeometry, Traversal
from gspr_service.store.places import (
    NewPlace,
    add_described_places,
    delete_map_rows,
    delete_traversal_rows,
    insert_place_once,
    map_thresholds,
    place_geometries,
    set_map_thresholds,
)
from gspr.verify import LocalMap, decode_geometry, encode_geometry
from tests.factories import pose


def _blob(i: int) -> bytes:
    pts = np.random.default_rng(i).uniform(-20, 20, (500, 3)).astype(np.float32)
    return encode_geometry(LocalMap(pts, 0.3))


def _new(i: int, geometry: bytes | None) -> NewPlace:
    v = np.zeros(4, np.float32)
    v[i % 4] = 1.0
    return NewPlace(i, f"w{i}", 10.0 + i, pose(float(i), 0.0), v, geometry)


def _setup(s):
    m = Map(name="city", descriptor_dim=4, description="")
    s.add(m)
    s.flush()
    t = Traversal(map_id=m.id, name="day", role="database")
    s.add(t)
    s.commit()
    return m, t


def _count(s, model) -> int:
    return int(s.scalar(select(func.count()).select_from(model)))


def test_geometry_is_stored_with_its_place_and_read_back(sessions):
    with sessions() as s:
        m, t = _setup(s)
        p0, created = insert_place_once(s, m, t, _new(0, _blob(0)))
        assert created
        p1, _ = insert_place_once(s, m, t, _new(1, None))  # an old-style place: no geometry
        created, _ = add_described_places(s, m, t, [_new(2, _blob(2)), _new(3, None)])
        s.commit()
        ids = [p0.id, p1.id] + [p.id for p in created]
    with sessions() as s:
        got = place_geometries(s, ids)
        assert set(got) == {ids[0], ids[2]}
        assert got[ids[0]] == _blob(0) and decode_geometry(got[ids[2]]).points.shape == (500, 3)
        assert s.get(PlaceGeometry, ids[0]).version == 1
        # the same window written again is one place with one geometry row
        again, created = insert_place_once(s, s.get(Map, m.id), s.get(Traversal, t.id), _new(0, _blob(0)))
        assert not created and again.id == ids[0]
        s.commit()
        assert _count(s, PlaceGeometry) == 2


def test_geometry_goes_with_its_traversal_and_map(sessions):
    with sessions() as s:
        m, t = _setup(s)
        t2 = Traversal(map_id=m.id, name="night", role="database")
        s.add(t2)
        s.flush()
        insert_place_once(s, m, t, _new(0, _blob(0)))
        insert_place_once(s, m, t2, _new(1, _blob(1)))
        set_map_thresholds(s, m.id, {"unknown_fitness": 0.3, "confident_fitness": 0.5})
        s.commit()
        assert map_thresholds(s, m.id)["confident_fitness"] == 0.5
        delete_traversal_rows(s, t)
        s.commit()
        assert _count(s, PlaceGeometry) == 1 and _count(s, Place) == 1
        delete_map_rows(s, s.get(Map, m.id))
        s.commit()
        assert _count(s, PlaceGeometry) == 0 and _count(s, MapVerification) == 0
