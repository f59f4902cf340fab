"""Road users are in both sensors, and every one seen has a box (flagged when it moves)."""

import numpy as np

from gspr.data.semantics import Label, box_semantic_class
from gspr.sim.traffic import AGENT_INSTANCE_BASE


def _inside(points, boxes, b, margin):
    """Points within box b grown by ``margin`` (3 sigma of range noise) on every side."""
    d = points - boxes.center[b]
    c, s = np.cos(boxes.yaw[b]), np.sin(boxes.yaw[b])
    local = np.stack([d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c, d[:, 2]], 1)
    return np.all(np.abs(local) <= boxes.size[b] / 2 + margin, axis=1)


def test_agents_seen_have_boxes_that_hold_their_returns(day_frames):
    labels, moving_seen_by_both = set(), 0
    for sf in day_frames:
        boxes = sf.frame.boxes
        assert len(boxes) == len(sf.box_instances)
        labels |= set(boxes.label)
        pts = sf.frame.lidar_in_ego()
        agent_ids = np.unique(sf.lidar.instance[sf.lidar.instance >= AGENT_INSTANCE_BASE])
        assert set(agent_ids.tolist()) <= set(sf.box_instances.tolist()), "every agent with returns has a box"
        pixels = np.concatenate([m.ravel() for m in sf.instances])
        for b, iid in enumerate(sf.box_instances):
            mine = sf.lidar.instance == iid
            if mine.any():
                assert _inside(pts[mine], boxes, b, margin=0.03).all(), f"returns of agent {iid} outside its box"
                cls = box_semantic_class(boxes.label[b])
                assert np.all(sf.lidar.label[mine] == cls)
            if boxes.moving[b] and mine.any() and np.any(pixels == iid):
                moving_seen_by_both += 1
    assert labels <= {"vehicle.car", "vehicle.truck", "human.pedestrian.adult"}
    assert "vehicle.car" in labels
    assert moving_seen_by_both >= 2, "moving agents appear in LiDAR and images"


def test_boxes_of_parked_and_moving_agents(day_frames):
    moving, still = 0, 0
    for sf in day_frames:
        b = sf.frame.boxes
        moving += int(b.moving.sum())
        still += int((~b.moving).sum())
        assert np.all(b.size > 0) and np.allclose(b.center[:, 2], b.size[:, 2] / 2, atol=0.05), "boxes stand on the road"
    assert moving > 0 and still > 0


def test_moving_boxes_move_at_their_speed_and_parked_ones_stay(day, day_frames):
    tracks: dict[int, list[tuple[float, np.ndarray]]] = {}
    for sf in day_frames:
        world = sf.frame.boxes.center @ sf.gt_pose[:3, :3].T + sf.gt_pose[:3, 3]
        for iid, c in zip(sf.box_instances, world):
            tracks.setdefault(int(iid), []).append((sf.frame.timestamp, c))
    agents = {a.instance: a for a in day.traffic.agents}
    checked = 0
    for iid, track in tracks.items():
        if len(track) < 2:
            continue
        (t0, c0), (t1, c1) = track[0], track[-1]
        speed = np.linalg.norm(c1[:2] - c0[:2]) / (t1 - t0)
        if agents[iid].moving:
            # straight-line speed never exceeds the path speed and matches it up to turning
            assert speed <= agents[iid].speed * 1.01
            assert speed > 0.5 * agents[iid].speed
            checked += 1
        else:
            assert speed < 1e-6
    assert checked >= 1


def test_pixels_of_agents_carry_object_labels(day_frames):
    sf = day_frames[2]
    for cam, inst in zip(sf.frame.cameras, sf.instances):
        agent = inst >= AGENT_INSTANCE_BASE
        assert np.all(np.isin(cam.labels[agent], [Label.VEHICLE, Label.PERSON]))
        assert not np.any(np.isin(cam.labels[~agent], [Label.VEHICLE, Label.PERSON]))


def test_other_traversals_meet_other_road_users(tiny_world):
    a = tiny_world.traversal(0).traffic
    b = tiny_world.traversal(1).traffic
    pa = {tuple(np.round(x.position, 2)) for x in a.parked}
    pb = {tuple(np.round(x.position, 2)) for x in b.parked}
    assert pa != pb and len(pa & pb) < 0.2 * len(pa)
    speeds = [x.speed for x in a.moving if x.moving and x.shape.label.startswith("vehicle")]
    assert min(speeds) >= 5.0 and max(speeds) <= 11.0
