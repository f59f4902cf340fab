"""The real nuScenes keyframe proves our frame conventions: boxes contain the LiDAR points the annotators
counted, and LiDAR points project into the cameras they should."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gspr.data.loaders.nuscenes_frame import load_frame

# LiDAR points (ego frame) that project inside each 1600x900 image with depth > 1 mm, after motion
# compensation of the camera poses. Measured once on this frame; a convention error (axis swap, inverted
# transform, uncompensated pose) changes them by hundreds.
EXPECTED_IN_IMAGE = {
    "CAM_FRONT": 3067,
    "CAM_FRONT_RIGHT": 3079,
    "CAM_FRONT_LEFT": 3704,
    "CAM_BACK": 4826,
    "CAM_BACK_LEFT": 4097,
    "CAM_BACK_RIGHT": 3379,
}


@pytest.fixture(scope="module")
def frame_and_records(nuscenes_frame_dir):
    return load_frame(nuscenes_frame_dir)


def test_window_is_valid(nuscenes_window):
    w = nuscenes_window.validate()
    f = w.current_frame
    assert f.lidar.shape == (34688, 5)
    assert [c.name for c in f.cameras] == list(EXPECTED_IN_IMAGE)
    assert all(c.image.shape == (900, 1600, 3) for c in f.cameras)
    assert len(f.boxes) == 69


def test_boxes_contain_annotated_point_counts(frame_and_records):
    """Every box with num_lidar_pts > 0 holds that many points within max(2, 5 %).

    The annotation counts come from the devkit at the annotation's own timestamp, so a few moving objects
    differ slightly; 63 of 69 boxes match exactly."""
    frame, records = frame_and_records
    counts = frame.boxes.contains(frame.lidar_in_ego()).sum(axis=1)
    annotated = np.array([r["num_lidar_pts"] for r in records])
    exact = 0
    for i, (got, want) in enumerate(zip(counts, annotated)):
        if want > 0:
            assert abs(got - want) <= max(2, 0.05 * want), f"box {i} ({records[i]['label']}): {got} vs {want}"
        exact += int(got == want)
    assert exact >= 63


def test_lidar_projects_into_each_camera(frame_and_records):
    frame, _ = frame_and_records
    pts = frame.lidar_in_ego()
    for cam in frame.cameras:
        T = np.linalg.inv(cam.cam_to_ego)
        pc = pts @ T[:3, :3].T + T[:3, 3]
        front = pc[:, 2] > 1e-3
        uv = pc[front, :2] / pc[front, 2:3] @ cam.K[:2, :2].T + cam.K[:2, 2]
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        assert inside.sum() == EXPECTED_IN_IMAGE[cam.name], cam.name


def test_camera_pose_matches_published_lidar2cam(frame_and_records, nuscenes_frame_dir):
    frame, _ = frame_and_records
    meta = json.loads((nuscenes_frame_dir / "frame.json").read_text())
    for cam in frame.cameras:
        lidar2cam = np.linalg.inv(cam.cam_to_ego) @ frame.lidar_to_ego
        np.testing.assert_allclose(lidar2cam, np.array(meta["cameras"][cam.name]["lidar2cam"]), atol=1e-9)
        # the rotation agrees with the uncompensated calibration; only the translation moved with the car
        cam2ego = np.array(meta["cameras"][cam.name]["cam2ego"])
        np.testing.assert_allclose(cam.cam_to_ego[:3, :3], cam2ego[:3, :3], atol=2e-3)


def test_moving_flags_follow_velocity(frame_and_records):
    frame, records = frame_and_records
    speeds = np.array([np.hypot(*r["velocity"]) for r in records])
    assert frame.boxes.moving.sum() == (speeds > 0.5).sum() > 0
    assert not frame.boxes.moving[speeds == 0].any()
