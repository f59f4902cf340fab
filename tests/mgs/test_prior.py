"""The MGS prior on the real nuScenes keyframe and on small constructed clouds."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import open3d as o3d
import pytest
from scipy.ndimage import map_coordinates
from scipy.spatial import cKDTree

from gspr.data.loaders.nuscenes_frame import load_frame_window
from gspr.data.semantics import box_semantic_class
from gspr.data.window import SensorWindow
from gspr.mgs.prior import (
    GroundConfig,
    PriorConfig,
    build_prior,
    color_points,
    dome_keep,
    dome_radius,
    frame_views,
    lidar_footprints,
    make_dome,
    near_keep,
    object_boxes,
    outside_boxes,
    split_ground,
    visible_in,
    voxel_downsample,
)
from tests.conftest import NUSCENES_FRAME

FRAME = NUSCENES_FRAME


@pytest.fixture(scope="module")
def window() -> SensorWindow:
    return load_frame_window(FRAME)


@pytest.fixture(scope="module")
def cleared(window):
    """The frame's LiDAR in ego after the near cut and box erasing (one frame: ego = world)."""
    frame = window.frames[0]
    ego = frame.lidar_in_ego()[near_keep(frame.lidar[:, :3], 2.0)]
    return ego[outside_boxes(ego, object_boxes(frame.boxes), 1.3)]


def test_near_cut_uses_xy_radius_in_the_sensor_frame(window):
    xyz = window.frames[0].lidar[:, :3]
    keep = near_keep(xyz, 2.0)
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    assert np.all(r[keep] >= 2.0) and np.all(r[~keep] < 2.0)
    assert 0 < (~keep).sum() < keep.sum()


def test_box_erasing_removes_exactly_the_points_inside_enlarged_boxes(window):
    frame = window.frames[0]
    ego = frame.lidar_in_ego()
    keep = outside_boxes(ego, frame.boxes, 1.3)
    inside_any = frame.boxes.contains(ego, 1.3).any(axis=0)  # brute force over all boxes and points
    np.testing.assert_array_equal(keep, ~inside_any)
    assert inside_any.sum() > 1000  # the frame's 69 boxes hold real returns
    # enlargement matters: some erased points lie outside the unscaled boxes
    assert (inside_any & ~frame.boxes.contains(ego, 1.0).any(axis=0)).sum() > 0


def test_only_vehicle_person_and_cycle_boxes_are_erased(window):
    boxes = window.frames[0].boxes
    objects = object_boxes(boxes)
    assert 0 < len(objects) < len(boxes)
    assert {"barrier", "traffic_cone", "ignore"} & set(boxes.label)
    assert not {"barrier", "traffic_cone", "ignore"} & set(objects.label)
    assert objects.moving.sum() == sum(m for m, l in zip(boxes.moving, boxes.label) if l in objects.label)


def test_ground_removal_on_the_real_frame(cleared):
    split = split_ground(cleared, GroundConfig())
    assert split.method == "ransac"
    tilt = np.degrees(np.arccos(split.plane[2]))
    assert tilt < 5.0
    near_zero = np.abs(cleared[:, 2]) < 0.15
    removed_fraction = split.ground[near_zero].mean()
    assert removed_fraction > 0.9  # measured 0.963 on this frame
    assert not split.ground[cleared[:, 2] > 1.0].any()  # facades, trees, poles above 1 m all stay
    np.testing.assert_allclose(split.height, cleared @ split.plane[:3] + split.plane[3])


def test_ground_fit_is_reproducible(cleared):
    a = split_ground(cleared, GroundConfig())
    b = split_ground(cleared, GroundConfig())
    np.testing.assert_array_equal(a.plane, b.plane)
    np.testing.assert_array_equal(a.ground, b.ground)


def test_height_mode_is_the_paper_rule(cleared):
    split = split_ground(cleared, GroundConfig(mode="height"))
    np.testing.assert_array_equal(split.ground, cleared[:, 2] <= 0.3)


def test_ransac_skips_a_dominant_wall_and_falls_back_without_ground():
    rng = np.random.default_rng(1)
    wall = np.column_stack([np.full(4000, 5.0), rng.uniform(-10, 10, 4000), rng.uniform(-1.9, 0.9, 4000)])
    floor = np.column_stack([rng.uniform(-10, 10, 1500), rng.uniform(-10, 10, 1500), rng.normal(0.05, 0.02, 1500)])
    split = split_ground(np.concatenate([wall, floor]), GroundConfig())
    assert split.method == "ransac" and split.plane[2] > np.cos(np.radians(10))
    assert split.ground[4000:].mean() > 0.99
    assert not split.ground[:4000][wall[:, 2] > 0.3].any()  # the wall stays above the floor's margin
    assert split.ground[:4000][wall[:, 2] < 0.0].all()  # and what lies below the floor goes with it
    only_wall = split_ground(wall, GroundConfig())
    assert only_wall.method == "height"


def test_bilinear_colours_match_the_image_at_the_projected_subpixel(window, cleared):
    views = frame_views(window, 0)
    colouring = color_points(cleared, views, PriorConfig())
    assert colouring.seen.mean() > 0.7  # ground closer than ~4.6 m lies below every image
    cams = window.frames[0].cameras
    for k, cam in enumerate(cams):
        sel = np.flatnonzero(colouring.camera == k)
        assert sel.size > 100, cam.name
        # independent projection through OpenCV's model of the same calibration
        ego_to_cam = np.linalg.inv(cam.cam_to_ego)
        rvec, _ = cv2.Rodrigues(ego_to_cam[:3, :3])
        uv, _ = cv2.projectPoints(cleared[sel], rvec, ego_to_cam[:3, 3], cam.K, None)
        np.testing.assert_allclose(colouring.uv[sel], uv[:, 0], atol=1e-4)  # Rodrigues round trip
        u = np.clip(colouring.uv[sel, 0], 0, cam.width - 1)
        v = np.clip(colouring.uv[sel, 1], 0, cam.height - 1)
        expected = np.stack([map_coordinates(cam.image[..., c].astype(np.float64), [v, u], order=1) for c in range(3)], 1)
        np.testing.assert_allclose(colouring.colors[sel], expected / 255.0, atol=1e-5)


def test_overlaps_go_to_the_closest_camera(window, cleared):
    views = frame_views(window, 0)
    config = PriorConfig()
    colouring = color_points(cleared, views, config)
    ranges = np.full((len(views), cleared.shape[0]), np.inf)
    for k, view in enumerate(views):
        proj, vis = visible_in(view, cleared, config)
        ranges[k, vis] = proj.range[vis]
    multi = np.isfinite(ranges).sum(axis=0) > 1
    assert multi.sum() > 50  # neighbouring nuScenes cameras overlap
    np.testing.assert_array_equal(colouring.camera[multi], ranges[:, multi].argmin(axis=0))
    np.testing.assert_array_equal(colouring.seen, np.isfinite(ranges).any(axis=0))


def test_code_parity_colouring_truncates_and_lets_later_cameras_win(window, cleared):
    views = frame_views(window, 0)
    config = PriorConfig.code_parity()
    colouring = color_points(cleared, views, config)
    last = np.full(cleared.shape[0], -1)
    for k, view in enumerate(views):
        last[visible_in(view, cleared, config)[1]] = k
    np.testing.assert_array_equal(colouring.camera, last)
    for k, view in enumerate(views):
        sel = np.flatnonzero(last == k)
        uv = colouring.uv[sel]
        px = view.image[np.floor(uv[:, 1]).astype(int).clip(0, 899), np.floor(uv[:, 0]).astype(int).clip(0, 1599)]
        np.testing.assert_allclose(colouring.colors[sel], px / 255.0, atol=1e-6)


def test_wide_camera_is_recognised_from_its_intrinsics(window, cleared):
    """CAM_BACK (89 deg FOV) uses the 55 deg limit: a point 40 deg off its axis stays visible, not in a 65 deg camera."""
    config = PriorConfig()
    back = next(v for v, c in zip(frame_views(window, 0), window.frames[0].cameras) if c.name == "CAM_BACK")
    ray = np.array([np.sin(np.radians(40.0)), 0.0, np.cos(np.radians(40.0))]) * 20.0
    world = (np.linalg.inv(back.world_to_cam) @ np.append(ray, 1.0))[:3][None]
    assert visible_in(back, world, config)[1][0]
    assert not visible_in(back, world, replace(config, wide_fov_deg=95.0))[1][0]


def test_dome_geometry(cleared):
    r = dome_radius(cleared, 0.01, 1.2)
    d = np.linalg.norm(cleared - cleared.mean(axis=0), axis=1)
    k = int(len(d) * 0.01)
    assert r == pytest.approx(1.2 * np.sort(d)[-k:].mean())
    dome = make_dome(r, (80.0, 90.0), 0.5)
    assert dome.shape == (14400, 3)
    np.testing.assert_allclose(np.linalg.norm(dome, axis=1), r)
    polar = np.degrees(np.arccos(dome[:, 2] / r))
    assert polar.min() == pytest.approx(80.0) and polar.max() == pytest.approx(89.5) and np.all(polar < 90.0)
    azimuth = np.degrees(np.arctan2(dome[:, 1], dome[:, 0])) % 360.0
    assert len(np.unique(np.round(azimuth, 6))) == 720


def test_dome_points_only_fill_lidar_gaps(window, cleared):
    config = PriorConfig()
    kept_lidar = cleared[~split_ground(cleared, config.ground).ground]
    views = frame_views(window, 0)
    dome = make_dome(dome_radius(kept_lidar, 0.01, 1.2), (80.0, 90.0), 0.5)
    keep = dome_keep(dome, views, lidar_footprints(kept_lidar, views, config), config)
    assert 0 < keep.sum() < len(dome)
    for view in views:
        lp, lv = visible_in(view, kept_lidar, config)
        dp, dv = visible_in(view, dome, config)
        tree = cKDTree(np.round(lp.uv[lv]))
        dist, _ = tree.query(np.round(dp.uv[dv]), p=np.inf)  # Chebyshev distance in whole pixels
        kept_here = keep[dv]
        assert np.all(dist[kept_here] > 20)
        # a dropped dome point was dropped by some camera; here every point within 20 px must be dropped
        assert not np.any(kept_here & (dist <= 20))


def test_prior_dome_stays_clear_of_every_return_including_erased_objects(window):
    """By default no dome point is placed where any LiDAR return was, so an erased truck leaves no dome
    points painted with its colours; the code-parity mode only looks at the returns left after filtering."""
    frame = window.frames[0]
    returns = frame.lidar_in_ego()[near_keep(frame.lidar[:, :3], 2.0)]
    views = frame_views(window, 0)
    config = PriorConfig()

    def near_returns(dome):
        hits = np.zeros(len(dome), bool)
        for view in views:
            lp, lv = visible_in(view, returns, config)
            dp, dv = visible_in(view, dome, config)
            dist, _ = cKDTree(np.round(lp.uv[lv])).query(np.round(dp.uv[dv]), p=np.inf)
            hits[np.flatnonzero(dv)[dist <= 20]] = True
        return hits

    default = build_prior(window)
    assert not near_returns(default.points[default.is_dome].astype(np.float64)).any()
    parity = build_prior(window, PriorConfig.code_parity())
    assert near_returns(parity.points[parity.is_dome].astype(np.float64)).sum() > 100


def test_voxel_downsample_matches_open3d_and_is_deterministic():
    """Same means as Open3D on a cloud whose minimum corner sits half a voxel inside a grid cell, where
    Open3D's grid (anchored at min - voxel / 2) and ours (anchored at the origin) coincide."""
    rng = np.random.default_rng(3)
    cells = rng.integers(-200, 200, (20000, 3)) * [1, 1, 0] + [0, 0, 1]
    p = (cells + rng.uniform(0.1, 0.9, cells.shape)) * 0.1
    p = np.concatenate([p, [(cells.min(axis=0) - 0.5) * 0.1]])  # the minimum corner, half a cell below a lattice plane
    c = rng.uniform(0, 1, p.shape)
    q, qc, _ = voxel_downsample(p, c, np.zeros(len(p), bool), 0.1)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    cloud.colors = o3d.utility.Vector3dVector(c)
    ref = cloud.voxel_down_sample(0.1)
    rp, rc = np.asarray(ref.points), np.asarray(ref.colors)
    assert len(q) == len(rp) < len(p)
    dist, idx = cKDTree(rp).query(q)
    assert dist.max() < 1e-5 and len(np.unique(idx)) == len(q)
    np.testing.assert_allclose(qc, rc[idx], atol=1e-6)
    q2, qc2, _ = voxel_downsample(p[::-1], c[::-1], np.zeros(len(p), bool), 0.1)
    np.testing.assert_allclose(q, q2, atol=1e-6)  # input order changes nothing but float rounding
    np.testing.assert_allclose(qc, qc2, atol=1e-6)


def test_build_prior_on_the_real_frame(window):
    prior = build_prior(window)
    s = prior.stats
    assert s["input"] == 34688
    assert s["input"] > s["after_near"] > s["after_boxes"] > s["after_ground"] > 0
    assert 0.9 * s["after_ground"] < s["coloured"] <= s["after_ground"] == s["lidar_kept"]
    assert s["dome_total"] == 14400 and 0 < s["dome_kept"] < 14400
    assert s["output"] == len(prior.points) <= s["lidar_kept"] + s["dome_kept"]
    assert prior.points.dtype == np.float32 and prior.colors.dtype == np.float32
    assert prior.colors.min() >= 0 and prior.colors.max() <= 1
    assert 0 < prior.is_dome.sum() <= s["dome_kept"]
    radius = np.linalg.norm(prior.points[prior.is_dome], axis=1)
    assert radius.min() > np.linalg.norm(prior.points[~prior.is_dome], axis=1).max()
    # no Gaussian starts inside a vehicle, person or cycle; barriers and cones are kept as structure
    boxes = window.frames[0].boxes
    objects = object_boxes(boxes)
    assert not objects.contains(prior.points, 1.2).any()
    holding = np.flatnonzero(boxes.contains(prior.points, 1.0).any(axis=1))
    assert len(holding) >= 10 and all(box_semantic_class(boxes.label[i]) is None for i in holding)
    again = build_prior(window)
    np.testing.assert_array_equal(prior.points, again.points)
    np.testing.assert_array_equal(prior.colors, again.colors)


def test_dome_and_lidar_init_switch_off_for_the_ablations(window):
    full = build_prior(window)
    no_dome = build_prior(window, PriorConfig(dome=False))
    assert no_dome.stats["dome_total"] == no_dome.stats["dome_kept"] == 0 and not no_dome.is_dome.any()
    np.testing.assert_array_equal(no_dome.points, full.points[~full.is_dome])
    random = build_prior(window, PriorConfig(lidar_init=False))
    lidar = ~full.is_dome
    np.testing.assert_array_equal(random.is_dome, full.is_dome)
    np.testing.assert_array_equal(random.points[~lidar], full.points[~lidar])  # the dome is kept as it is
    lo, hi = full.points[lidar].min(axis=0), full.points[lidar].max(axis=0)
    assert np.all(random.points[lidar] >= lo) and np.all(random.points[lidar] <= hi)
    # uniform in the box, so far from the LiDAR surfaces: most random points have no LiDAR point within 0.5 m
    near = cKDTree(full.points[lidar]).query(random.points[lidar], distance_upper_bound=0.5)[0]
    assert np.isinf(near).mean() > 0.5
    assert 0.45 < random.colors[lidar].mean() < 0.55 and random.colors.min() >= 0 and random.colors.max() <= 1
    np.testing.assert_array_equal(build_prior(window, PriorConfig(lidar_init=False)).points, random.points)


def test_unseen_points_can_be_dropped(window):
    kept, dropped = build_prior(window), build_prior(window, PriorConfig(keep_unseen=False))
    assert kept.stats["lidar_kept"] == kept.stats["after_ground"] > kept.stats["coloured"]
    assert dropped.stats["lidar_kept"] == dropped.stats["coloured"] == kept.stats["coloured"]
    assert len(dropped.points) < len(kept.points)
    # every surviving LiDAR Gaussian has a colour a camera gave it
    assert (dropped.colors[~dropped.is_dome].max(axis=1) > 0).mean() > 0.99


def test_a_window_of_identical_frames_gives_the_single_frame_prior(window):
    frame = window.frames[0]
    config = PriorConfig(ground=GroundConfig(mode="height"))
    triple = SensorWindow([frame, frame, frame], current=1)
    one, three = build_prior(window, config), build_prior(triple, config)
    assert three.stats["input"] == 3 * one.stats["input"]
    lidar1, lidar3 = ~one.is_dome, ~three.is_dome
    np.testing.assert_allclose(three.points[lidar3], one.points[lidar1], atol=1e-5)
    np.testing.assert_allclose(three.colors[lidar3], one.colors[lidar1], atol=1e-5)
    # the far-1 % count rounds differently for 3N points, so the dome radius agrees only closely
    r1 = np.linalg.norm(one.points[one.is_dome], axis=1).mean()
    r3 = np.linalg.norm(three.points[three.is_dome], axis=1).mean()
    assert r3 == pytest.approx(r1, rel=2e-3)


def test_neighbour_frames_land_in_the_current_frame(window):
    """A neighbour driven 5 m ahead sees the same scene 5 m closer; in current coordinates its points coincide."""
    frame = window.frames[0]
    ahead = np.eye(4)
    ahead[0, 3] = 5.0
    moved = replace(frame, ego_pose=frame.ego_pose @ ahead, lidar=_shift_lidar(frame, -5.0),
                    boxes=frame.boxes.transformed(np.linalg.inv(ahead)))
    config = PriorConfig(ground=GroundConfig(mode="height"), near_radius_m=0.0, keep_unseen=True)
    pair = build_prior(SensorWindow([frame, moved], current=0), config)
    alone = build_prior(window, config)
    assert pair.stats["input"] == 2 * alone.stats["input"]
    dist, _ = cKDTree(alone.points[~alone.is_dome]).query(pair.points[~pair.is_dome])
    assert np.median(dist) < 0.01


def test_image_override_colours_at_any_resolution(window):
    frame = window.frames[0]
    small = [[cv2.resize(c.image, (400, 225), interpolation=cv2.INTER_AREA) for c in frame.cameras]]
    full, low = build_prior(window), build_prior(window, images=small)
    a, b = ~full.is_dome, ~low.is_dome
    np.testing.assert_array_equal(full.points[a], low.points[b])
    assert np.abs(full.colors[a] - low.colors[b]).mean() < 0.05
    # the +-20 px dome rule scales to +-5 px at a quarter of the width, so about as many dome points survive
    assert low.is_dome.sum() == pytest.approx(full.is_dome.sum(), rel=0.15)
    with pytest.raises(ValueError, match=r"images\[0\]\[5\] \(CAM_BACK_RIGHT\)"):
        build_prior(window, images=[small[0][:5]])


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="PriorConfig.sampling"):
        PriorConfig(sampling="cubic")
    with pytest.raises(ValueError, match="GroundConfig.mode"):
        GroundConfig(mode="plane")
    with pytest.raises(ValueError, match="PriorConfig.dome_polar_deg"):
        PriorConfig(dome_polar_deg=(90.0, 80.0))


def _shift_lidar(frame, dx: float) -> np.ndarray:
    """The frame's LiDAR as seen from an ego frame moved ``-dx`` along x (points move by ``dx`` in ego)."""
    ego = frame.lidar_in_ego() + [dx, 0.0, 0.0]
    lidar = (ego - frame.lidar_to_ego[:3, 3]) @ frame.lidar_to_ego[:3, :3]
    out = frame.lidar.copy()
    out[:, :3] = lidar.astype(np.float32)
    return out


def _tilted(angle_deg: float, xyz) -> np.ndarray:
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    T = np.array([[c, 0, -s, 0], [0, 1, 0, 0], [s, 0, c, 0], [0, 0, 0, 1.0]])
    T[:3, 3] = xyz
    return T


def test_on_road_zeroes_only_the_height_offset_of_each_frame():
    """A 2-D localisation's window on a 3.5 % slope: the poses pitch by 2 deg but keep z = 0, so the side frames
    sit 8 cm above and below the current road. ``on_road`` keeps each relative rotation and horizontal offset,
    zeroes the height offset, leaves the current frame alone and changes nothing a second time."""
    from tests.factories import make_window

    base = make_window()
    frames = [replace(f, ego_pose=_tilted(2.0, (100.0 + 4.0 * i, 50.0, 0.0))) for i, f in enumerate(base.frames)]
    window = replace(base, frames=frames)
    level = window.on_road()
    for i in range(3):
        before, after = window.frame_to_current(i), level.frame_to_current(i)
        np.testing.assert_allclose(after[:3, :3], before[:3, :3], atol=1e-12)
        np.testing.assert_allclose(after[:2, 3], before[:2, 3], atol=1e-9)
        assert abs(after[2, 3]) < 1e-9
        if i != window.current:
            assert abs(before[2, 3]) > 0.1
    np.testing.assert_array_equal(level.pose, window.pose)
    again = level.on_road()
    for i in range(3):
        np.testing.assert_allclose(again.frame_to_current(i), level.frame_to_current(i), atol=1e-12)
    relative = window.as_query().on_road()
    for i in range(3):
        np.testing.assert_allclose(relative.frame_to_current(i), level.frame_to_current(i), atol=1e-9)


def test_the_lidar_only_pipeline_stands_its_frames_on_the_road():
    """Only the lidar-only preset levels its windows; its scene is the levelled window's, and differs from the
    window's as given when a side frame floats above the road."""
    from gspr.pipeline import PRESETS, build_scene
    from tests.factories import make_window

    assert PRESETS["lidar-only"].frames_on_road and not PRESETS["fast-cpu"].frames_on_road
    base = make_window(n_points=2000)
    frames = [replace(f, ego_pose=_tilted(2.0, (4.0 * i, 0.0, 0.0))) for i, f in enumerate(base.frames)]
    window = replace(base, frames=frames)
    cfg = PRESETS["lidar-only"]
    on_road = build_scene(window, cfg).scene
    np.testing.assert_array_equal(on_road.means, build_scene(window.on_road(), cfg).scene.means)
    as_given = build_scene(window, replace(cfg, frames_on_road=False)).scene
    assert as_given.means.shape != on_road.means.shape or not np.allclose(as_given.means, on_road.means)
