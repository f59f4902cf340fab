"""Window -> MGS training views: poses in the current ego frame, intrinsics at the chosen width, masked images."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from gspr.data.loaders.nuscenes_frame import load_frame_window
from gspr.data.semantics import Label
from gspr.data.window import SensorWindow
from gspr.mgs.masks import ClientLabels, LidarGeometricSegmenter, build_masks
from gspr.mgs.projection import transform_points
from gspr.mgs.fit import TrainView
from gspr.mgs.views import build_views
from tests.conftest import NUSCENES_FRAME

FRAME = NUSCENES_FRAME


@pytest.fixture(scope="module")
def window() -> SensorWindow:
    return load_frame_window(FRAME)


@pytest.fixture(scope="module")
def labelled(window) -> SensorWindow:
    """The frame with the LiDAR segmenter's labels attached as if a client had sent them (segmented once)."""
    labels = LidarGeometricSegmenter().segment_frame(window, 0)
    frame = window.frames[0]
    cams = [replace(cam, labels=lab) for cam, lab in zip(frame.cameras, labels)]
    return SensorWindow([replace(frame, cameras=cams)], 0)


def _numpy_views(*args) -> list[SimpleNamespace]:
    """build_views with every field as a NumPy array, for comparisons with OpenCV and the window."""
    views = build_views(*args)
    assert all(isinstance(v, TrainView) for v in views)
    return [SimpleNamespace(**{k: getattr(v, k).numpy() for k in ("image", "dynamic_mask", "K", "world_to_cam")})
            for v in views]


def _project(view_K, world_to_cam, points):
    pc = transform_points(world_to_cam, points)
    pc = pc[pc[:, 2] > 1.0]
    uv = pc @ view_K.T
    return uv[:, :2] / uv[:, 2:3]


def test_views_of_a_one_frame_window(labelled):
    views = _numpy_views(labelled, ClientLabels(), 400)
    cams = labelled.frames[0].cameras
    assert len(views) == len(cams) == 6
    for view, cam in zip(views, cams):
        assert view.image.shape == (225, 400, 3) and view.image.dtype == np.float32
        assert view.dynamic_mask.shape == (225, 400) and view.dynamic_mask.dtype == bool
        assert 0.0 <= view.image.min() and view.image.max() <= 1.0
        np.testing.assert_allclose(view.world_to_cam, np.linalg.inv(cam.cam_to_ego), atol=1e-12)


def test_intrinsics_scale_with_the_width(labelled):
    """A 3D point lands on the same relative image position, (u + 0.5) / W, at every width."""
    points = labelled.frames[0].lidar_in_ego()
    full = _numpy_views(labelled, ClientLabels(), 1600)
    for width in (400, 160):
        small = _numpy_views(labelled, ClientLabels(), width)
        for a, b in zip(full, small):
            ua, ub = _project(a.K, a.world_to_cam, points), _project(b.K, b.world_to_cam, points)
            ha, hb = a.image.shape[0], b.image.shape[0]
            np.testing.assert_allclose((ub[:, 0] + 0.5) / width, (ua[:, 0] + 0.5) / 1600, atol=1e-9)
            np.testing.assert_allclose((ub[:, 1] + 0.5) / hb, (ua[:, 1] + 0.5) / ha, atol=1e-9)


def test_static_pixels_are_black_and_the_rest_is_the_resized_image(labelled):
    views = _numpy_views(labelled, ClientLabels(), 400)
    for c, (view, cam) in enumerate(zip(views, labelled.frames[0].cameras)):
        masks = build_masks(labelled, 0, c, cam.labels)
        static = cv2.resize(masks.static.astype(np.uint8), (400, 225), interpolation=cv2.INTER_NEAREST_EXACT) > 0
        dynamic = cv2.resize(masks.dynamic.astype(np.uint8), (400, 225), interpolation=cv2.INTER_NEAREST_EXACT) > 0
        np.testing.assert_array_equal(view.dynamic_mask, dynamic)
        assert np.all(view.image[static] == 0.0)
        reference = cv2.resize(cam.image, (400, 225), interpolation=cv2.INTER_AREA) / 255.0
        np.testing.assert_allclose(view.image[~static], reference[~static], atol=1e-6)
        # the full-resolution sky really is black at low resolution: sky cells of the label image
        sky = cv2.resize((cam.labels == Label.SKY).astype(np.uint8), (400, 225), interpolation=cv2.INTER_NEAREST_EXACT) > 0
        assert np.all(view.image[sky] == 0.0)
    front = views[0]
    assert front.image[:20].max(axis=2).mean() < 0.5  # the sky band at the top is mostly blacked out
    assert any(v.dynamic_mask.any() for v in views)


def test_neighbour_cameras_are_posed_in_the_current_frame(labelled):
    frame = labelled.frames[0]
    ahead = np.eye(4)
    ahead[0, 3] = 5.0
    moved = replace(frame, ego_pose=frame.ego_pose @ ahead)
    window = SensorWindow([frame, moved], current=0)
    views = _numpy_views(window, ClientLabels(), 160)
    assert len(views) == 12
    for a, b, cam in zip(views[:6], views[6:], frame.cameras):
        np.testing.assert_allclose(a.world_to_cam, np.linalg.inv(cam.cam_to_ego), atol=1e-12)
        # the neighbour's camera is the same camera carried 5 m ahead: world point X is seen at X - 5 m
        np.testing.assert_allclose(b.world_to_cam @ window.frame_to_current(1), a.world_to_cam, atol=1e-9)
        np.testing.assert_allclose(np.linalg.inv(b.world_to_cam)[:3, 3] - np.linalg.inv(a.world_to_cam)[:3, 3],
                                   [5.0, 0.0, 0.0], atol=1e-9)


def test_bad_width_and_segmenter_output_are_named(labelled):
    with pytest.raises(ValueError, match="width must be a positive integer"):
        build_views(labelled, ClientLabels(), 0)
    with pytest.raises(ValueError, match=r"width 3200 exceeds frames\[0\]\.cameras\[0\] \(CAM_FRONT\)"):
        build_views(labelled, ClientLabels(), 3200)

    class Short:
        def segment_frame(self, window, frame_index):
            return ClientLabels().segment_frame(window, frame_index)[:2]

    with pytest.raises(ValueError, match=r"2 label images for frames\[0\], which has 6 cameras"):
        build_views(labelled, Short(), 160)
