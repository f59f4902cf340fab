"""The neighbour search in the service (gspr.verify): places near a verified pose come from the store
(``places_near``: database traversals only, nearest first), and a place retrieval missed joins the answer with
its descriptor distance, traversal and ``neighbour_of``. Real SQLite and PostgreSQL, real sim geometry."""

from __future__ import annotations

import numpy as np
import pytest

from gspr_service.jobs.verification import verify_hits
from gspr_service.store.models import Map, Traversal
from gspr_service.store.places import NewPlace, add_described_places, places_near
from gspr_service.store.search import Hit
from gspr.data.window import SensorWindow
from gspr.verify import encode_geometry, extract_geometry
from tests.factories import pose
from tests.sim.conftest import sim_config

DIM = 8


@pytest.fixture(scope="module")
def world():
    from gspr.sim.world import SimWorld

    return SimWorld(sim_config(seed=2, traversals=2, frames=24))


def _unit(i: int) -> np.ndarray:
    v = np.zeros(DIM, np.float32)
    v[i % DIM] = 1.0
    return v


def _map(s, role_of: dict[str, str]) -> tuple[Map, dict[str, Traversal]]:
    m = Map(name="town", descriptor_dim=DIM, description="")
    s.add(m)
    s.flush()
    trav = {name: Traversal(map_id=m.id, name=name, role=role) for name, role in role_of.items()}
    s.add_all(trav.values())
    s.commit()
    return m, trav


def test_places_near_reads_database_places_nearest_first(sessions):
    with sessions() as s:
        m, t = _map(s, {"day": "database", "probe": "query"})
        add_described_places(s, m, t["day"], [NewPlace(i, None, float(i), pose(4.0 * i, 1.0), _unit(i), None)
                                              for i in range(8)])
        add_described_places(s, m, t["probe"], [NewPlace(0, None, 0.0, pose(12.0, 1.0), _unit(0), None)])
        s.commit()
        near = places_near(s, m.id, 13.0, 1.0, 6.0)
        assert [p.window_index for p, _, _ in near] == [3, 4, 2]  # 1, 3 and 5 m; the query traversal's is left out
        assert {name for _, name, _ in near} == {"day"} and all(g is None for _, _, g in near)
        assert [p.window_index for p, _, _ in places_near(s, m.id, 13.0, 1.0, 6.0, limit=1)] == [3]
        assert places_near(s, m.id, 13.0, 9.0, 6.0) == []  # 8 m off the street: (x, y) both count


def test_a_place_retrieval_missed_is_found_near_the_verified_pose(world, sessions):
    plan = world.plans[0]
    with world.traversal(1) as t:
        f = t.frame(12)
    q_xy = f.gt_pose[:2, 3]
    query_blob = encode_geometry(extract_geometry(SensorWindow([f.frame], 0, "global")))
    d = np.linalg.norm(plan.gt_poses[:, :2, 3] - q_xy, axis=1)
    nearest = int(np.argmin(d))
    far = int(np.flatnonzero((d > 8.0) & (d < 16.0))[0])
    rows = sorted({nearest, far, *np.flatnonzero(d < 20.0)})
    with world.traversal(0) as t0:
        frames = {i: t0.frame(int(i)) for i in rows}
    with sessions() as s:
        m, trav = _map(s, {"day": "database"})
        added, _ = add_described_places(s, m, trav["day"], [
            NewPlace(int(i), f"day/{i}", float(i), frames[i].gt_pose, _unit(int(i)),
                     encode_geometry(extract_geometry(SensorWindow([frames[i].frame], 0, "global"))))
            for i in rows])
        s.commit()
        ids = {p.window_index: p.id for p in added}
        hit = Hit(ids[far], "day", far, f"day/{far}", list(frames[far].gt_pose.reshape(-1)), float(far), 0.0, 1.0)
        query_descriptor = _unit(far)

        alone, _, _ = verify_hits(s, m.id, [hit.as_dict()], query_blob, None, 1, query_descriptor, neighbours=0)
        assert [h["window_index"] for h in alone] == [far]
        assert alone[0]["verification"]["verified"] and alone[0]["verification"]["neighbour_of"] is None

        found, match, reason = verify_hits(s, m.id, [hit.as_dict()], query_blob, None, 1, query_descriptor,
                                           neighbours=4)
        assert len(found) == 1, "the answer keeps the length retrieval gave it"
        top = found[0]
        print(f"far {far} ({d[far]:.1f} m) -> {top['window_index']} ({d[top['window_index']]:.1f} m); "
              f"{match}: {reason}")
        assert top["window_index"] == nearest and top["traversal"] == "day"
        v = top["verification"]
        assert v["verified"] and v["neighbour_of"] == ids[far]
        # the neighbour's descriptor distance is measured against the query's descriptor, not copied
        assert top["descriptor_distance_sq"] == pytest.approx(float(((_unit(nearest) - _unit(far)) ** 2).sum()))
        estimated = np.reshape(v["estimated_pose"], (4, 4))
        assert np.linalg.norm(estimated[:2, 3] - q_xy) < 0.1
