"""Streets like the real ones: raised sidewalks behind kerbs, multi-lane roads with medians, the road at z = 0."""

from dataclasses import replace

import numpy as np
import pytest

from gspr.data.semantics import Label
from gspr.sim.config import LIDAR_MODELS, TOWN_PRESETS, SimConfig, SimConfigError
from gspr.sim.terrain import Terrain
from gspr.sim.town import generate_town
from gspr.sim.traversal import plan_traversals
from gspr.sim.world import SimWorld

from .conftest import sim_config


def _town(**roads):
    t = TOWN_PRESETS["tiny"]
    return replace(t, roads=replace(t.roads, **roads))


def _opposite_separation(plans) -> list[float]:
    """Per later traversal driven the other way: median distance of its frames to the nearest first-drive frame,
    over frames on the shared road heading the opposite way."""
    a = plans[0].gt_poses
    out = []
    for p in plans[1:]:
        d = np.linalg.norm(p.gt_poses[:, None, :2, 3] - a[None, :, :2, 3], axis=2)
        j = d.argmin(1)
        ha = np.arctan2(a[j, 1, 0], a[j, 0, 0])
        hb = np.arctan2(p.gt_poses[:, 1, 0], p.gt_poses[:, 0, 0])
        opposite = (np.abs(np.angle(np.exp(1j * (ha - hb)))) > 2.6) & (d.min(1) < 16)
        if opposite.sum() >= 10:
            out.append(float(np.median(d.min(1)[opposite])))
    return out


@pytest.mark.parametrize("seed", [0, 1, 3, 5])
def test_reversed_revisit_on_a_median_road_is_6_to_12_m_apart(seed):
    town_cfg = _town(boulevard_fraction=1.0)
    cfg = SimConfig(seed=seed, traversals=3, frames=30, town=town_cfg)
    plans = plan_traversals(generate_town(town_cfg, seed), cfg)
    sep = _opposite_separation(plans)
    assert sep, "the reversed traversal shares road with the first"
    assert all(6.0 <= s <= 12.0 for s in sep), sep
    assert {p.meta()["lane"] for p in plans} <= {0, 1}


def test_without_medians_the_other_direction_is_one_lane_over():
    cfg = SimConfig(seed=1, traversals=3, frames=30, town=TOWN_PRESETS["tiny"])
    town = generate_town(cfg.town, 1)
    assert not town.roads.has_boulevards
    sep = _opposite_separation(plan_traversals(town, cfg))
    assert sep and all(2.0 < s < 5.5 for s in sep), sep


def test_boulevard_lanes_and_median_geometry():
    town = generate_town(_town(boulevard_fraction=1.0), 4)
    roads = town.roads
    rc = roads.cfg
    assert np.all(roads.lanes == rc.boulevard_lanes)
    assert np.all((roads.median >= rc.median_width[0]) & (roads.median <= rc.median_width[1]))
    strip = np.where(roads.parking, rc.parking_width, rc.shoulder_width)
    assert np.allclose(roads.half_width, roads.median / 2 + roads.lanes * roads.lane_w + strip)
    e = np.arange(len(roads.edges))
    assert np.allclose(roads.lane_centre(e, 0), roads.median / 2 + rc.boulevard_lane_width / 2)
    assert np.allclose(roads.lane_centre(e, 5), roads.median / 2 + 1.5 * rc.boulevard_lane_width), "clipped to lane 1"
    # the island in the middle of a road is median, the lanes beside it carriageway
    k = int(np.argmax(roads.length))
    mid = roads.a[k] + roads.direction[k] * roads.length[k] / 2
    n_left = np.array([-roads.direction[k, 1], roads.direction[k, 0]])
    pts = np.stack([mid, mid + n_left * roads.lane_centre(np.array([k]), 0)[0]])
    assert roads.median_mask(roads.locate(pts)).tolist() == [True, False]


def test_kerb_height_is_validated():
    with pytest.raises(SimConfigError) as err:
        _town(kerb_height=0.5).validate()
    assert err.value.field == "town.roads.kerb_height"


@pytest.fixture(scope="module")
def kerbed():
    """A tiny town with 15 cm kerbs, medians on half the roads, 2 % crowned carriageways and 5 % slopes, driven
    with the nuScenes unit."""
    base = sim_config(seed=3, traversals=3, frames=3)
    cfg = replace(base, town=_town(kerb_height=0.15, boulevard_fraction=0.5, slope_grade=0.05, road_crown=0.02),
                  lidar=LIDAR_MODELS["nuscenes"])
    world = SimWorld(cfg)
    frames = []
    for k in range(3):
        with world.traversal(k) as sim:
            frames.append(sim.frame(1))
    return world, frames


def test_sidewalks_stand_on_their_kerbs_and_the_road_lies_at_z0_in_ego(kerbed):
    world, frames = kerbed
    h = world.cfg.town.roads.kerb_height
    for sf in frames:
        ego = sf.frame.lidar_in_ego()
        near = (np.abs(ego[:, 1]) < 1.2) & (ego[:, 0] > -4) & (ego[:, 0] < 7)  # the road in the car's track
        road = ego[(sf.lidar.label == Label.ROAD) & near, 2]
        walk = ego[sf.lidar.label == Label.SIDEWALK, 2]
        assert len(road) > 100 and len(walk) > 100
        assert abs(np.median(road)) < 0.01 and np.percentile(np.abs(road), 95) < 0.05, "the car rests on the road"
        # the crown falls ~2 cm from the car's lane to the kerb line, on which the sidewalk stands h up
        assert -0.04 < np.median(walk) - h < 0.01, "sidewalk returns at kerb height"


def test_raised_ground_follows_the_kerb_line(kerbed):
    world, _ = kerbed
    roads = world.town.roads
    rc = roads.cfg
    k = int(np.argmax(roads.length * (roads.median == 0)))  # a plain road
    mid = roads.a[k] + roads.direction[k] * roads.length[k] / 2
    n_left = np.array([-roads.direction[k, 1], roads.direction[k, 0]])
    lateral = roads.half_width[k] + np.array([-1.0, 0.5 * rc.sidewalk_width, rc.sidewalk_width + rc.sidewalk_ramp + 1])
    z = roads.ground_height(mid + lateral[:, None] * n_left)
    H = roads.half_width[k]
    crown = rc.road_crown * (1.0 - 1.0 / (2 * H))  # 1 m in from the kerb
    assert np.allclose(z, [crown, rc.kerb_height, 0.0], atol=1e-3)
    top = roads.ground_height(mid[None])[0]  # the crown's top, mid-road
    assert top == pytest.approx(rc.road_crown * H / 2, abs=2e-3) and top > z[0]


def test_pedestrians_stand_on_the_raised_sidewalk(kerbed):
    world, frames = kerbed
    h = world.cfg.town.roads.kerb_height
    people = [(sf, i) for sf in frames for i, lab in enumerate(sf.frame.boxes.label) if "pedestrian" in lab]
    assert people, "pedestrians are seen"
    for sf, i in people:  # the box's foot, in the world, above the (rolling) ground under it
        b = sf.frame.boxes
        c = sf.gt_pose[:3, :3] @ b.center[i] + sf.gt_pose[:3, 3]
        foot = c[2] - b.size[i, 2] / 2 - world.town.terrain.height(c[None, :2])[0]
        assert foot == pytest.approx(h, abs=0.05)


def test_terrain_grade_is_bounded_and_the_ego_tilts_with_the_road():
    roads = _town(slope_grade=0.05).roads
    terrain = Terrain.from_config(roads, np.random.default_rng(0))
    xy = np.random.default_rng(1).uniform(-500, 500, (20000, 2))
    grade = np.linalg.norm(terrain.gradient(xy), axis=1)
    assert grade.max() <= 0.05 + 1e-9 and grade.max() > 0.025
    eps = 1e-3  # the gradient is the height's derivative
    num = (terrain.height(xy[:50] + [eps, 0]) - terrain.height(xy[:50] - [eps, 0])) / (2 * eps)
    assert np.allclose(num, terrain.gradient(xy[:50])[:, 0], atol=1e-6)
    T = terrain.pose(12.0, -30.0, 0.7)
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12) and np.linalg.det(T[:3, :3]) > 0
    g = terrain.gradient(np.array([[12.0, -30.0]]))[0]
    assert np.allclose(T[:3, 2], np.array([-g[0], -g[1], 1]) / np.linalg.norm([-g[0], -g[1], 1]))
    assert T[2, 3] == pytest.approx(terrain.height(np.array([[12.0, -30.0]]))[0])


def test_sloped_drives_are_tilted_and_flat_towns_are_not(kerbed):
    world, frames = kerbed
    assert world.town.terrain is not None
    pitch = np.degrees(np.arcsin(np.clip(-np.concatenate([p.gt_poses[:, 2, 0] for p in world.plans]), -1, 1)))
    assert 0.2 < np.abs(pitch).max() <= np.degrees(np.arctan(0.05)) + 1e-6
    for p in world.plans:  # the recorded (INS-like) pose keeps the attitude
        assert np.allclose(p.poses[:, 2, :3], p.gt_poses[:, 2, :3], atol=1e-9)
    flat = generate_town(TOWN_PRESETS["tiny"], 3)
    assert flat.terrain is None
