import numpy as np
import pytest

from gspr.data.semantics import Label
from gspr.sim.config import TOWN_PRESETS
from gspr.sim.roads import RoadNetwork
from gspr.sim.town import BUILDING_CLEARANCE, _rectangles_overlap, generate_town


@pytest.fixture(scope="module")
def town():
    return generate_town(TOWN_PRESETS["small"], 5)


def _cycle_rank(roads: RoadNetwork) -> int:
    """Independent loops of a connected graph: E - N + 1."""
    return len(roads.edges) - len(roads.nodes) + 1


def test_road_network_has_loops_and_junctions(town):
    roads = town.roads
    assert np.all(roads.degree >= 2), "every junction continues (no dead ends)"
    assert np.sum(roads.degree >= 3) >= 4, "there are real junctions"
    assert _cycle_rank(roads) >= 4, "the network has several independent loops"
    # connected: a walk of neighbours reaches every junction
    seen, todo = {0}, [0]
    while todo:
        for _, m in roads.neighbours(todo.pop()):
            if m not in seen:
                seen.add(m)
                todo.append(m)
    assert len(seen) == len(roads.nodes)


def test_buildings_are_off_the_street_and_do_not_overlap(town):
    roads = town.roads
    parts = [p for b in town.buildings for p in b.parts]
    assert len(town.buildings) > 60
    corners = np.concatenate([p.corners() for p in parts])
    assert roads.kerb_distance(corners).min() >= roads.cfg.sidewalk_width + BUILDING_CLEARANCE - 0.02
    for i, a in enumerate(parts):
        for b in parts[i + 1 :]:
            assert not _rectangles_overlap(a, b)


def test_buildings_vary_in_footprint_height_and_facade(town):
    heights = np.array([p.height for b in town.buildings for p in b.parts])
    lengths = np.array([p.length for b in town.buildings for p in b.parts])
    assert heights.min() < 5 and heights.max() > 15
    assert lengths.std() > 3
    assert any(len(b.parts) > 1 for b in town.buildings), "some L-shaped buildings"
    assert any(b.gable_rise > 0 for b in town.buildings), "some gabled roofs"
    assert len(set(town.facades.pattern.tolist())) >= 3
    walls = town.mesh.albedo[town.mesh.label == Label.BUILDING]
    assert len(np.unique(walls.round(3), axis=0)) > 20, "facade colours differ between buildings"


def test_street_furniture_and_parking(town):
    labels = set(town.mesh.label.tolist())
    assert {Label.BUILDING, Label.VEGETATION, Label.POLE, Label.SIGN, Label.TERRAIN} <= labels
    assert len(town.trees) > 50 and len(town.lamps) > 20 and len(town.parking) > 50
    slots = np.array([s.center for s in town.parking])
    loc = town.roads.locate(slots)
    assert np.all(loc.sdf < -0.5), "parking slots lie on the carriageway, inside the kerb"
    assert np.all(np.abs(loc.v) > town.roads.cfg.lane_width), "... and outside the driving lanes"


def test_same_seed_same_town_other_seed_other_town():
    a, b = generate_town(TOWN_PRESETS["tiny"], 11), generate_town(TOWN_PRESETS["tiny"], 11)
    c = generate_town(TOWN_PRESETS["tiny"], 12)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices) and np.array_equal(a.mesh.albedo, b.mesh.albedo)
    assert a.mesh.vertices.shape != c.mesh.vertices.shape or not np.allclose(a.mesh.vertices, c.mesh.vertices)


def test_ground_raster_matches_exact_kerb_distance(town):
    roads = town.roads
    rng = np.random.default_rng(0)
    xy = rng.uniform(roads.nodes.min(0) - 20, roads.nodes.max(0) + 20, (100_000, 2))
    fast, exact = roads.locate(xy), roads.locate_exact(xy)
    band = (exact.sdf > -1.0) & (exact.sdf < roads.cfg.sidewalk_width + 1.0)  # where the kerb and sidewalk are
    err = np.abs(fast.sdf - exact.sdf)[band]
    print(f"kerb-distance raster error in the kerb band: max {err.max() * 100:.2f} cm")
    assert err.max() < 0.03
    same = fast.edge == exact.edge
    assert same[exact.sdf < 0].mean() > 0.995
    assert np.allclose(fast.u[same], exact.u[same], atol=1e-3) and np.allclose(fast.v[same], exact.v[same], atol=1e-3)
