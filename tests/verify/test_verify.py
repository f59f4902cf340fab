"""Geometric verification: local maps and their encoding, registration of real sim window pairs (same and
reversed heading), the verdict on degenerate geometry, and corrupt candidates ranked unverified."""

from __future__ import annotations

import numpy as np
import pytest

from gspr.data.window import Frame, SensorWindow
from gspr.verify import (
    Candidate,
    GeometryConfig,
    GeometryDecodeError,
    LocalMap,
    Registration,
    VerifyConfig,
    decode_geometry,
    encode_geometry,
    extract_geometry,
    register,
    verify,
)
from gspr.verify.geometry import local_map_from_points
from gspr.verify.verify import VerifiedHit, relative_pose_error, rerank
from tests.sim.conftest import sim_config


@pytest.fixture(scope="module")
def world():
    from gspr.sim.world import SimWorld

    return SimWorld(sim_config(seed=2, traversals=3, frames=40))


def _sim_window(world, traversal: int, index: int) -> tuple[SensorWindow, np.ndarray]:
    with world.traversal(traversal) as t:
        f = t.frame(index)
    return SensorWindow([f.frame], 0, "global"), f.gt_pose


def _pair(world, query_traversal: int, query_index: int):
    """(query map, candidate map, true query -> candidate transform) for the nearest traversal-0 frame."""
    ref = world.plans[0].gt_poses[:, :2, 3]
    qxy = world.plans[query_traversal].gt_poses[query_index, :2, 3]
    c_index = int(np.argmin(np.linalg.norm(ref - qxy, axis=1)))
    qw, q_gt = _sim_window(world, query_traversal, query_index)
    cw, c_gt = _sim_window(world, 0, c_index)
    return extract_geometry(qw), extract_geometry(cw), np.linalg.inv(c_gt) @ q_gt


def test_encoding_round_trips_within_budget(world):
    window, _ = _sim_window(world, 0, 10)
    local = extract_geometry(window)
    blob = encode_geometry(local)
    assert len(local) > 500
    assert len(blob) <= 64 * 1024
    back = decode_geometry(blob)
    assert np.array_equal(back.points, local.points) and back.voxel_m == pytest.approx(local.voxel_m)
    # ground removed: almost nothing is left at road level
    assert np.mean(local.points[:, 2] < 0.1) < 0.05


def test_budget_holds_for_a_dense_cloud():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-50, -50, 0.5], [50, 50, 10], (300_000, 3))
    local = local_map_from_points(pts, GeometryConfig())
    assert len(local) <= GeometryConfig().max_points
    assert len(encode_geometry(local)) <= 64 * 1024


@pytest.mark.parametrize("corrupt", ["truncated", "flipped", "magic", "version", "empty"])
def test_corrupt_blobs_are_refused(corrupt):
    blob = bytearray(encode_geometry(LocalMap(np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], np.float32), 0.3)))
    if corrupt == "truncated":
        blob = blob[:-3]
    elif corrupt == "flipped":
        blob[-1] ^= 0xFF
    elif corrupt == "magic":
        blob[0:4] = b"XXXX"
    elif corrupt == "version":
        blob[4] = 9
    else:
        blob = bytearray()
    with pytest.raises(GeometryDecodeError):
        decode_geometry(bytes(blob))


def test_known_rigid_transform_is_recovered(world):
    """A sim frame's local map moved by a known transform (yaw 37 deg, 2.5 m, 0.05 m up) and the same place
    seen in another traversal (night, about a metre away): both recovered within 5 cm / 0.2 deg."""
    window, _ = _sim_window(world, 0, 16)
    local = extract_geometry(window)
    yaw = np.radians(37.0)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    T[:3, 3] = [2.0, -1.5, 0.05]
    moved = LocalMap(((local.points - T[:3, 3]) @ T[:3, :3]).astype(np.float32), local.voxel_m)  # T^-1 p
    r = register(moved, local)
    t_err, yaw_err = relative_pose_error(r.transform, T)
    assert t_err < 0.05 and yaw_err < 0.2, (t_err, yaw_err)

    query, candidate, truth = _pair(world, 1, 20)
    r = register(query, candidate)
    t_err, yaw_err = relative_pose_error(r.transform, truth)
    print(f"night revisit: fitness {r.fitness:.2f}, rmse {r.rmse:.3f}, error {t_err:.3f} m {yaw_err:.3f} deg")
    assert t_err < 0.05 and yaw_err < 0.2
    assert r.fitness > 0.5


def test_reversed_revisit_is_registered(world):
    query, candidate, truth = _pair(world, 2, 20)
    assert abs(np.degrees(np.arctan2(truth[1, 0], truth[0, 0]))) > 150, "the pair faces opposite ways"
    r = register(query, candidate)
    t_err, yaw_err = relative_pose_error(r.transform, truth)
    print(f"reversed revisit: fitness {r.fitness:.2f}, error {t_err:.3f} m {yaw_err:.3f} deg")
    assert t_err < 0.1 and yaw_err < 0.5
    ans = verify(query, [Candidate(1, 0.2, np.eye(4), encode_geometry(candidate))])
    assert ans.hits[0].verified and ans.match == "confident"


def _plane_window() -> SensorWindow:
    """A LiDAR sweep of a flat road only (sensor 1.8 m up)."""
    az = np.radians(np.arange(0, 360, 0.4))
    el = np.radians(np.linspace(-30, -3, 24))
    A, E = np.meshgrid(az, el)
    r = 1.8 / np.tan(-E)
    pts = np.stack([r * np.cos(A), r * np.sin(A), np.full_like(r, -1.8), np.ones_like(r)], -1).reshape(-1, 4)
    lidar_to_ego = np.eye(4)
    lidar_to_ego[2, 3] = 1.8
    return SensorWindow([Frame(0.0, pts.astype(np.float32), lidar_to_ego, np.eye(4))])


def test_flat_road_or_empty_geometry_is_never_confident():
    flat = extract_geometry(_plane_window())
    assert len(flat) < 30  # the road is ground: nothing to register
    ans = verify(flat, [Candidate(1, 0.1, np.eye(4), encode_geometry(flat))])
    assert ans.match == "unknown" and not ans.hits[0].verified and "too few points" in ans.hits[0].reason
    empty = LocalMap(np.zeros((0, 3), np.float32), 0.3)
    assert verify(empty, [Candidate(1, 0.1, np.eye(4), encode_geometry(empty))]).match == "unknown"


def test_a_corridor_is_ambiguous_not_a_confident_wrong_pose():
    """Two long parallel walls: the position along the street is not constrained by the geometry."""
    x = np.arange(-45, 45, 0.3)
    z = np.arange(0.5, 6, 0.3)
    X, Z = np.meshgrid(x, z)
    walls = np.concatenate([np.stack([X.ravel(), np.full(X.size, s * 6.0), Z.ravel()], 1) for s in (-1, 1)])
    candidate = LocalMap(walls.astype(np.float32), 0.3)
    query = LocalMap((walls[np.abs(walls[:, 0] + 3.0) < 40] + [3.0, 0.0, 0.0]).astype(np.float32), 0.3)
    ans = verify(query, [Candidate(1, 0.1, np.eye(4), candidate)])
    assert ans.hits[0].verified
    assert ans.match == "ambiguous", ans.reason
    assert "unconstrained" in ans.reason


def test_corrupt_or_missing_geometry_is_ranked_unverified_with_a_reason(world):
    query, candidate, _ = _pair(world, 1, 20)
    good = encode_geometry(candidate)
    cands = [Candidate(1, 0.1, np.eye(4), good[:-10]), Candidate(2, 0.2, np.eye(4), None),
             Candidate(3, 0.3, np.eye(4), good)]
    ans = verify(query, cands)
    assert [h.place_id for h in ans.hits] == [3, 1, 2]
    assert ans.hits[0].verified and ans.hits[0].pose is not None
    assert "bytes" in ans.hits[1].reason and "no geometry" in ans.hits[2].reason
    assert ans.match == "confident"


def test_rerank_breaks_fitness_ties_by_descriptor_distance():
    def R(fitness: float) -> Registration:
        return Registration(np.eye(4), fitness, 0.1, 100, np.eye(6), np.eye(6), 1.0, 0.0)

    hits = [VerifiedHit(1, 0.5, True, registration=R(0.801)), VerifiedHit(2, 0.3, True, registration=R(0.799)),
            VerifiedHit(3, 0.1, False, "no geometry"), VerifiedHit(4, 0.9, True, registration=R(0.9))]
    assert [h.place_id for h in rerank(hits)] == [4, 2, 1, 3]


def test_verify_config_rejects_nonsense():
    with pytest.raises(ValueError):
        VerifyConfig(top_k=0)
    with pytest.raises(ValueError):
        GeometryConfig(voxel_m=0.0)


def test_prepared_places_give_the_same_answer_and_stay_bounded(world):
    """A place prepared once serves later queries with the same registration; an edited blob is prepared anew;
    the cache keeps at most ``prepared_places`` entries."""
    from gspr.verify.verify import prepared_places

    query, candidate, _ = _pair(world, 1, 20)
    blob = encode_geometry(candidate)
    other = encode_geometry(LocalMap(candidate.points[::2].copy(), candidate.voxel_m))
    prepared_places.clear()
    cold = verify(query, [Candidate(1, 0.2, np.eye(4), blob)], VerifyConfig(prepared_places=0))
    assert len(prepared_places) == 0
    first = verify(query, [Candidate(1, 0.2, np.eye(4), blob)])
    again = verify(query, [Candidate(1, 0.2, np.eye(4), blob)])
    assert len(prepared_places) == 1
    for ans in (first, again):
        np.testing.assert_allclose(ans.hits[0].registration.transform, cold.hits[0].registration.transform, atol=1e-9)
        assert ans.hits[0].fitness == cold.hits[0].fitness and ans.match == cold.match
    edited = verify(query, [Candidate(1, 0.2, np.eye(4), other)], VerifyConfig(prepared_places=1))
    assert len(prepared_places) == 1  # the edited blob replaced the first entry
    assert edited.hits[0].registration.inliers != first.hits[0].registration.inliers
    prepared_places.clear()
