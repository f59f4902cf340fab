"""The dashboard's pose check: a query registered against its top-1 place gives a pose close to its ground
truth on a simulated revisit; a query place without stored geometry says so instead of a number."""

from __future__ import annotations

import numpy as np
import pytest

from gspr.data.window import SensorWindow
from gspr.verify import encode_geometry, extract_geometry
from gspr_service.store.db import make_engine, make_sessionmaker
from gspr_service.store.evaluation import check_poses, evaluate_traversal
from gspr_service.store.indexes import MapIndexes
from gspr_service.store.migrate import upgrade
from gspr_service.store.models import Map, Traversal
from gspr_service.store.places import NewPlace, add_described_places
from tests.sim.conftest import sim_config

DIM = 4


@pytest.fixture(scope="module")
def world():
    from gspr.sim.world import SimWorld

    return SimWorld(sim_config(seed=2, traversals=3, frames=40))


def _frame(world, traversal: int, index: int) -> tuple[bytes, np.ndarray]:
    with world.traversal(traversal) as t:
        f = t.frame(index)
    return encode_geometry(extract_geometry(SensorWindow([f.frame], 0, "global"))), f.gt_pose


def _unit(i: int) -> np.ndarray:
    v = np.zeros(DIM, np.float32)
    v[i] = 1.0
    return v


def test_pose_error_of_a_revisit_and_a_query_without_geometry(world, sqlite_url):
    engine = make_engine(sqlite_url)
    upgrade(engine)
    sessions = make_sessionmaker(engine)
    indexes = MapIndexes(engine, "auto")
    ref = world.plans[0].gt_poses[:, :2, 3]
    near = [int(np.argmin(np.linalg.norm(ref - world.plans[1].gt_poses[q, :2, 3], axis=1))) for q in (20, 30)]
    with sessions() as s:
        m = Map(name="town", descriptor_dim=DIM, description="")
        s.add(m)
        s.flush()
        db, q = Traversal(map_id=m.id, name="day", role="database"), Traversal(map_id=m.id, name="night", role="query")
        s.add_all([db, q])
        s.flush()
        db_news = []
        for i, index in enumerate(near):
            blob, pose = _frame(world, 0, index)
            db_news.append(NewPlace(i, None, float(i), pose, _unit(i), blob))
        created, _ = add_described_places(s, m, db, db_news)
        indexes.add(m.id, DIM, np.array([p.id for p in created]), np.stack([n.descriptor for n in db_news]))
        blob, pose = _frame(world, 1, 20)
        _, pose_b = _frame(world, 1, 30)
        add_described_places(s, m, q, [NewPlace(0, None, 100.0, pose, _unit(0), blob),
                                       NewPlace(1, None, 101.0, pose_b, _unit(1), None)])
        s.commit()

        ev = evaluate_traversal(s, indexes, m, q, radius_m=9.0, max_n=2)
        assert [o.pose for o in ev.outcomes] == [None, None]  # not checked unless asked
        checked = check_poses(s, m, ev).outcomes
    engine.dispose()

    first, second = checked
    assert first.first_hit == 1 and first.top1_score == pytest.approx(1.0)
    assert first.pose.verified and first.pose.fitness > 0.5
    assert first.pose.translation_error_m < 0.1 and first.pose.yaw_error_deg < 0.5, first.pose
    # the top-1 place is about a metre away, the registered pose much closer than that
    assert first.pose.translation_error_m < first.top1_m
    assert not second.pose.verified and second.pose.reason == "no geometry stored for the query place"
    assert second.pose.translation_error_m is None
