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
    with pytest.raises(ValueError):
        VerifyConfig(neighbours=-1)
    with pytest.raises(ValueError):
        VerifyConfig(neighbour_radius_m=0.0)
    with pytest.raises(ValueError):
        VerifyConfig(refine_margin=-0.1)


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


def test_neighbour_search_finds_the_nearest_place_from_a_far_candidate(world):
    """Retrieval offers only a traversal-0 place 8-16 m from the query; the neighbour search, started from that
    place's verified pose, registers the map's places near the query and puts the nearest one first with a
    pose as good as a direct registration. Without it the far place stays first; the answer keeps its length."""
    plan = world.plans[0]
    ref = plan.gt_poses[:, :2, 3]
    query_window, q_gt = _sim_window(world, 1, 20)
    d = np.linalg.norm(ref - q_gt[:2, 3], axis=1)
    far = int(np.flatnonzero((d > 8.0) & (d < 16.0))[0])
    nearest = int(np.argmin(d))
    maps = {}

    def candidate(i: int) -> Candidate:
        if i not in maps:
            maps[i] = encode_geometry(extract_geometry(_sim_window(world, 0, i)[0]))
        return Candidate(i, 0.5 + 0.01 * i, plan.gt_poses[i], maps[i])

    asked = []

    def nearby(xy, radius_m):
        asked.append(radius_m)
        return [candidate(int(i)) for i in np.flatnonzero(np.linalg.norm(ref - xy, axis=1) <= radius_m)]

    query = extract_geometry(query_window)
    alone = verify(query, [candidate(far)], VerifyConfig(neighbours=0), nearby)
    assert [h.place_id for h in alone.hits] == [far] and not asked
    found = verify(query, [candidate(far)], VerifyConfig(neighbours=4), nearby)
    assert asked == [10.0] and len(found.hits) == 1
    top = found.hits[0]
    print(f"far place {far} ({d[far]:.1f} m) -> {top.place_id} ({d[top.place_id]:.1f} m), fitness {top.fitness:.2f}")
    assert top.place_id == nearest and top.verified and top.neighbour_of == far
    t_err, yaw_err = relative_pose_error(top.pose, q_gt)
    assert t_err < 0.1 and yaw_err < 0.5, (t_err, yaw_err)
    wider = verify(query, [candidate(far), candidate(nearest)], VerifyConfig(neighbours=4), nearby)
    assert [h.place_id for h in wider.hits][0] == nearest and len(wider.hits) == 2
    assert len({h.place_id for h in wider.hits}) == 2, "a place registered twice"


def test_neighbour_candidates_are_nearest_first_unique_and_capped():
    from gspr.verify.verify import neighbour_candidates

    def hit(pid: int, x: float) -> VerifiedHit:
        pose = np.eye(4)
        pose[0, 3] = x
        return VerifiedHit(pid, 0.1, True, None, None, pose)

    def place(pid: int, x: float) -> Candidate:
        pose = np.eye(4)
        pose[0, 3] = x
        return Candidate(pid, 0.3, pose, None)

    places = [place(i, 4.0 * i) for i in range(10)]

    def nearby(xy, radius_m):
        return [p for p in places if abs(p.pose[0, 3] - xy[0]) <= radius_m]

    # place 5 verified with the query 7 m from it, place 0 with the query 30 m from it; place 9 unverified
    hits = [hit(5, 13.0), hit(0, 30.0), VerifiedHit(9, 0.2, False, "no geometry")]
    config = VerifyConfig(neighbours=2, neighbour_radius_m=10.0)
    assert [(c.place_id, seed.place_id) for c, seed in neighbour_candidates(hits, nearby, config)] == [(3, 5), (4, 5)]
    got = neighbour_candidates(hits, nearby, VerifyConfig(neighbours=8, neighbour_radius_m=10.0))
    # seed 5: only places nearer than place 5 itself (7 m); seed 0: 9 was registered already
    assert [(c.place_id, seed.place_id) for c, seed in got] == [(3, 5), (4, 5), (2, 5), (7, 0), (8, 0), (6, 0)]
    one = neighbour_candidates(hits, nearby, VerifyConfig(neighbours=8, neighbour_seeds=1, neighbour_radius_m=10.0))
    assert [c.place_id for c, _ in one] == [3, 4, 2]
    # a verified place nearest its own estimate: nothing to add
    assert neighbour_candidates([hit(5, 20.5)], nearby, VerifyConfig()) == []


@pytest.mark.parametrize("offset", [(11.0, -7.0), (-11.5, 11.5), (0.0, 3.0)])
def test_birds_eye_finds_offsets_up_to_its_limit_without_wrapping(offset):
    """The correlation pads its FFT only as far as ``max_offset_m`` needs: an offset near the limit in both axes
    is found as itself, not aliased to the far side of the grid, and a query's rotated spectrum is reused per yaw
    with the same answer. The streets run past the grid's edges, where a wrap-around would add overlap."""
    from gspr.verify.register import BirdsEye, PreparedMap, RegistrationConfig, _bev

    rng = np.random.default_rng(3)
    config = RegistrationConfig()
    walls = np.concatenate([np.c_[rng.uniform(-60, 60, 900), np.full(900, y), rng.uniform(0, 3, 900)]
                            for y in (-47.0, -38.0, -9.0, 6.0, 37.0, 45.0)]
                           + [np.c_[np.full(900, x), rng.uniform(-60, 60, 900), rng.uniform(0, 3, 900)]
                              for x in (-50.0, -37.0, 4.0, 38.0, 46.0)])
    candidate = BirdsEye(walls[:, :2], config)
    assert candidate.size < 2 * candidate.n  # smaller than a full double padding
    query = PreparedMap(LocalMap((walls - [*offset, 0.0]).astype(np.float32), 0.3), config)
    found, overlap = candidate.translation(*query.rotated_spectrum(0.0, candidate))
    assert np.allclose(found, offset, atol=config.bev_cell_m) and overlap > 0.5
    q, c = _bev(query.local_map.points, config), _bev(walls, config)  # the overlap without any wrap-around
    i, j = np.round(found / config.bev_cell_m).astype(int)
    n = q.shape[0]
    shifted = np.zeros_like(q)
    shifted[max(i, 0):n + min(i, 0), max(j, 0):n + min(j, 0)] = q[max(-i, 0):n - max(i, 0), max(-j, 0):n - max(j, 0)]
    assert overlap == pytest.approx(float((shifted * c).sum() / q.sum()), abs=1e-4)
    again, _ = candidate.translation(*query.rotated_spectrum(0.0, candidate))
    assert np.array_equal(found, again) and len(query._done["spectra"]) == 1


def test_cascade_refines_the_contenders_only_and_keeps_their_answer(world):
    """Only candidates whose coarse fit is within ``refine_margin`` of the best get the fine ICP; the answer (order
    of the contenders, their poses and the verdict) is the one of refining every candidate, and the places far
    from the query keep their coarse pose, marked unrefined."""
    plan = world.plans[0]
    ref = plan.gt_poses[:, :2, 3]
    query_window, q_gt = _sim_window(world, 1, 20)
    d = np.linalg.norm(ref - q_gt[:2, 3], axis=1)
    chosen = [int(np.argmin(d))] + [int(i) for i in np.flatnonzero(d > 40.0)[::4][:4]]
    cands = [Candidate(i, 0.1 * r, plan.gt_poses[i], encode_geometry(extract_geometry(_sim_window(world, 0, i)[0])))
             for r, i in enumerate(chosen)]
    query = extract_geometry(query_window)
    cascade = verify(query, cands, VerifyConfig(refine_margin=0.15, neighbours=0))
    every = verify(query, cands, VerifyConfig(refine_margin=None, neighbours=0))
    assert all(h.registration.refined for h in every.hits if h.verified)
    top = cascade.hits[0]
    assert top.place_id == chosen[0] == every.hits[0].place_id and top.registration.refined
    np.testing.assert_allclose(top.pose, every.hits[0].pose, atol=1e-9)
    assert relative_pose_error(top.pose, q_gt)[0] < 0.1
    assert cascade.match == every.match
    unrefined = [h for h in cascade.hits if h.verified and not h.registration.refined]
    assert unrefined, "every far candidate was refined"
    assert all(h.fitness < top.fitness - 0.15 for h in unrefined)
    assert all(np.all(np.isfinite(h.pose)) for h in unrefined)
