"""Segmenters and MGS masks: the LiDAR segmenter and masks on the real nuScenes keyframe, the ONNX segmenter on
a tiny model built here and run through onnxruntime, and the box / mask rules on constructed labels."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from gspr.data.loaders.nuscenes_frame import load_frame_window
from gspr.data.semantics import Label, box_semantic_class
from gspr.data.window import Boxes, Camera, Frame, SensorWindow
from gspr.mgs.masks import (
    NUSCENES_EGO_BODY,
    ClientLabels,
    LidarGeometricSegmenter,
    MaskConfig,
    Segmenter,
    build_masks,
    project_boxes,
)
from gspr.mgs.masks.onnx_model import OnnxConfig, OnnxSegmenter
from gspr.mgs.projection import PinholeView, pixel_index
from tests.conftest import NUSCENES_FRAME

FRAME = NUSCENES_FRAME
needs_frame = pytest.mark.usefixtures("nuscenes_frame_dir")  # fails clearly when the shared frame is missing


@pytest.fixture(scope="module")
def window() -> SensorWindow:
    return load_frame_window(FRAME)


@pytest.fixture(scope="module")
def labels(window) -> list[np.ndarray]:
    return LidarGeometricSegmenter().segment_frame(window, 0)


def _camera(window, name):
    cams = window.frames[0].cameras
    c = next(i for i, cam in enumerate(cams) if cam.name == name)
    return c, cams[c]


def _lidar_pixels(window, cam):
    proj = PinholeView(cam.image, cam.K, np.linalg.inv(cam.cam_to_ego)).project(window.frames[0].lidar_in_ego(), 0.1)
    return pixel_index(proj.uv[proj.in_image], (cam.width, cam.height)), proj.in_image


# ------------------------------------------------------------------------------------------ real frame


@needs_frame
def test_segmenters_follow_the_protocol():
    assert isinstance(LidarGeometricSegmenter(), Segmenter) and isinstance(ClientLabels(), Segmenter)


@needs_frame
def test_sky_covers_the_front_sky_and_holds_no_lidar_return(window, labels):
    c, front = _camera(window, "CAM_FRONT")
    assert labels[c].shape == (900, 1600) and labels[c].dtype == np.uint8
    top = labels[c][:90, 700:1500]  # the open sky above the road ahead
    assert (top == Label.SKY).mean() > 0.9
    for c, cam in enumerate(window.frames[0].cameras):
        (rows, cols), _ = _lidar_pixels(window, cam)
        assert not np.any(labels[c][rows, cols] == Label.SKY), cam.name
    # facades above the LiDAR's reach are not sky: CAM_FRONT_LEFT looks at a building
    c, _ = _camera(window, "CAM_FRONT_LEFT")
    assert (labels[c] == Label.SKY).mean() < 0.01


@needs_frame
def test_road_lies_below_the_horizon_and_covers_the_ground_returns(window, labels):
    ego = window.frames[0].lidar_in_ego()
    near_ground = (np.abs(ego[:, 2]) < 0.1) & (np.hypot(ego[:, 0], ego[:, 1]) < 30.0)
    for c, cam in enumerate(window.frames[0].cameras):
        road = labels[c] == Label.ROAD
        assert road.mean() > 0.1, cam.name
        v, u = np.nonzero(road)
        rays = np.stack([u, v, np.ones_like(u)], axis=1) @ np.linalg.inv(cam.K).T @ cam.cam_to_ego[:3, :3].T
        elevation = np.degrees(np.arctan2(rays[:, 2], np.hypot(rays[:, 0], rays[:, 1])))
        assert elevation.max() < 1.0, cam.name  # looking down (the fitted ground is tilted ~1.2 deg)
        (rows, cols), seen = _lidar_pixels(window, cam)
        on_road = road[rows[near_ground[seen]], cols[near_ground[seen]]]
        assert on_road.mean() > 0.9, cam.name  # measured 0.93-1.0


@needs_frame
def test_every_moving_vehicle_with_lidar_support_is_detached(window, labels):
    frame = window.frames[0]
    support = frame.boxes.contains(frame.lidar_in_ego(), 1.0).sum(axis=1)
    checked = set()
    for c, cam in enumerate(frame.cameras):
        masks = build_masks(window, 0, c, labels[c])
        assert not np.any(masks.static & masks.dynamic)
        for pb in project_boxes(frame.boxes, np.linalg.inv(cam.cam_to_ego), cam.K, (cam.width, cam.height)):
            i = pb.index
            if frame.boxes.moving[i] and box_semantic_class(frame.boxes.label[i]) == Label.VEHICLE and support[i] >= 3:
                x0, y0, x1, y1 = pb.rect
                assert masks.dynamic[y0:y1, x0:x1].sum() > 0.2 * (x1 - x0) * (y1 - y0), (cam.name, i)
                checked.add(i)
    assert len(checked) >= 5  # cars, a truck and a bus of this frame


@needs_frame
def test_static_mask_is_sky_road_and_still_objects(window, labels):
    c, cam = _camera(window, "CAM_FRONT")
    masks = build_masks(window, 0, c, labels[c])
    background = np.isin(labels[c], [Label.SKY, Label.ROAD])
    np.testing.assert_array_equal(masks.static[background], ~masks.dynamic[background])
    truck = next(pb for pb in project_boxes(window.frames[0].boxes, np.linalg.inv(cam.cam_to_ego), cam.K, (1600, 900))
                 if window.frames[0].boxes.label[pb.index] == "truck" and not window.frames[0].boxes.moving[pb.index])
    x0, y0, x1, y1 = truck.rect
    assert masks.static[y0:y1, x0:x1].mean() > 0.6  # the parked truck next to the ego car is blacked out
    unknown = labels[c] == Label.UNKNOWN
    assert not masks.static[unknown].any() and not masks.dynamic[unknown].any()


@needs_frame
def test_mask_strategies_switch_off_for_the_ablations(window, labels):
    c, _ = _camera(window, "CAM_FRONT")
    both = build_masks(window, 0, c, labels[c])
    assert both.static.any() and both.dynamic.any()
    no_static = build_masks(window, 0, c, labels[c], config=MaskConfig(static_mask=False))
    assert not no_static.static.any()
    np.testing.assert_array_equal(no_static.dynamic, both.dynamic)
    no_dynamic = build_masks(window, 0, c, labels[c], config=MaskConfig(dynamic_mask=False))
    assert not no_dynamic.dynamic.any()
    # a moving object's pixels are fitted like any other (mostly neither detached nor blacked out); what was
    # blacked out stays so
    assert no_dynamic.static[both.dynamic].mean() < 0.5
    assert not (both.static & ~no_dynamic.static).any()


@needs_frame
def test_ego_body_option_detaches_the_rear_bumper(window, labels):
    c, cam = _camera(window, "CAM_BACK")
    plain = build_masks(window, 0, c, labels[c])
    body = build_masks(window, 0, c, labels[c], config=MaskConfig(ego_body=NUSCENES_EGO_BODY))
    assert body.dynamic[895, 800] and not plain.dynamic[895, 800]
    assert not body.dynamic[820, 800] and not body.dynamic[895, 40]
    assert not np.any(body.static & body.dynamic)
    f, front = _camera(window, "CAM_FRONT")
    np.testing.assert_array_equal(build_masks(window, 0, f, labels[f], config=MaskConfig(ego_body=NUSCENES_EGO_BODY)).dynamic,
                                  build_masks(window, 0, f, labels[f]).dynamic)


# ------------------------------------------------------------------------------------------ constructed


def _one_camera_window(image: np.ndarray, boxes: Boxes = Boxes.empty(), labels: np.ndarray | None = None) -> SensorWindow:
    """A camera at the ego origin looking along ego +x (OpenCV axes: x right = -y ego, y down = -z ego)."""
    h, w = image.shape[:2]
    K = np.array([[w / 2.0, 0, w / 2.0 - 0.5], [0, w / 2.0, h / 2.0 - 0.5], [0, 0, 1]])
    cam_to_ego = np.eye(4)
    cam_to_ego[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    cam = Camera("CAM_TEST", image, K, cam_to_ego, labels)
    frame = Frame(0.0, np.zeros((0, 4), np.float32), np.eye(4), np.eye(4), [cam], boxes)
    return SensorWindow([frame], 0)


def _box(x, y, label, moving, size=(2.0, 2.0, 2.0)):
    return Boxes(np.array([[x, y, 0.0]]), np.array([size], dtype=float), np.zeros(1), [label], np.array([moving]))


def _concat(*boxes: Boxes) -> Boxes:
    return Boxes(np.concatenate([b.center for b in boxes]), np.concatenate([b.size for b in boxes]),
                 np.concatenate([b.yaw for b in boxes]), sum((b.label for b in boxes), []),
                 np.concatenate([b.moving for b in boxes]))


def test_projected_box_matches_opencv_and_clips_behind_the_camera():
    window = _one_camera_window(np.zeros((100, 200, 3), np.uint8))
    cam = window.frames[0].cameras[0]
    ego_to_cam = np.linalg.inv(cam.cam_to_ego)
    box = _box(10.0, 1.0, "car", False)
    (pb,) = project_boxes(box, ego_to_cam, cam.K, (200, 100))
    rvec, _ = cv2.Rodrigues(ego_to_cam[:3, :3])
    uv = cv2.projectPoints(box.corners()[0], rvec, ego_to_cam[:3, 3], cam.K, None)[0][:, 0]
    assert pb.rect == (int(np.floor(uv[:, 0].min())), int(np.floor(uv[:, 1].min())),
                       int(np.ceil(uv[:, 0].max())), int(np.ceil(uv[:, 1].max())))
    assert pb.depth_min == pytest.approx(9.0) and pb.depth_max == pytest.approx(11.0)
    # a box around the camera reaches behind it: clipped at the near plane, it covers the whole image
    (around,) = project_boxes(_box(0.5, 0.0, "car", False, (4.0, 4.0, 4.0)), ego_to_cam, cam.K, (200, 100))
    assert around.rect == (0, 0, 200, 100) and around.depth_min == pytest.approx(0.1)
    assert project_boxes(_box(-10.0, 0.0, "car", False), ego_to_cam, cam.K, (200, 100)) == []


def test_box_rules_on_constructed_labels():
    """Each box claims its class's pixels inside its 2D box; moving -> dynamic, still -> static."""
    window = _one_camera_window(np.zeros((100, 200, 3), np.uint8))
    cam = window.frames[0].cameras[0]
    labels = np.full((100, 200), Label.VEHICLE, np.uint8)
    labels[:, :20] = Label.BUILDING
    labels[:10] = Label.SKY
    labels[90:] = Label.ROAD
    labels[40:60, 125:140] = Label.PERSON
    still, moving, cycle, cone = (_box(10.0, 3.0, "car", False), _box(10.0, -3.0, "car", True),
                                  _box(10.0, -3.0, "bicycle", True), _box(10.0, 0.0, "traffic_cone", True))
    boxes = _concat(still, moving, cycle, cone)
    rects = {pb.index: pb.rect for pb in project_boxes(boxes, np.linalg.inv(cam.cam_to_ego), cam.K, (200, 100))}
    masks = build_masks(window, 0, 0, labels, boxes)

    def region(rect):
        x0, y0, x1, y1 = rect
        out = np.zeros((100, 200), bool)
        out[y0:y1, x0:x1] = True
        return out

    vehicle, person = labels == Label.VEHICLE, labels == Label.PERSON
    # a moving bicycle claims its rider (person) pixels; a moving car only vehicle pixels; cones claim nothing
    expected_dynamic = (region(rects[1]) & vehicle) | (region(rects[2]) & person)
    np.testing.assert_array_equal(masks.dynamic, expected_dynamic)
    expected_static = (np.isin(labels, [Label.SKY, Label.ROAD]) | (region(rects[0]) & vehicle)) & ~expected_dynamic
    np.testing.assert_array_equal(masks.static, expected_static)
    assert masks.dynamic[50, 130] and masks.static[50, 70] and not (masks.static | masks.dynamic)[50, 10]


def test_client_labels_are_used_and_a_missing_one_names_the_camera():
    image = np.zeros((40, 80, 3), np.uint8)
    labels = np.full((40, 80), Label.ROAD, np.uint8)
    (out,) = ClientLabels().segment_frame(_one_camera_window(image, labels=labels), 0)
    np.testing.assert_array_equal(out, labels)
    with pytest.raises(ValueError, match=r"frames\[0\]\.cameras\[0\]\.labels: camera CAM_TEST has no client labels"):
        ClientLabels().segment_frame(_one_camera_window(image), 0)
    with pytest.raises(ValueError, match="CAM_TEST labels have shape"):
        ClientLabels().segment_frame(_one_camera_window(image, labels=labels[:20]), 0)


def test_build_masks_rejects_labels_of_the_wrong_size():
    window = _one_camera_window(np.zeros((40, 80, 3), np.uint8))
    with pytest.raises(ValueError, match=r"cameras\[0\] \(CAM_TEST\) have shape \(40, 40\)"):
        build_masks(window, 0, 0, np.zeros((40, 40), np.uint8))


# ------------------------------------------------------------------------------------------ ONNX


def _colour_model(path: Path, ids_output: bool = False) -> Path:
    """A 1x1 convolution: class k's logit is colour channel k (k < 3); class 3 has a constant logit of 1."""
    weights = np.zeros((4, 3, 1, 1), np.float32)
    weights[0, 0] = weights[1, 1] = weights[2, 2] = 1.0
    bias = np.array([0, 0, 0, 1], np.float32)
    nodes = [helper.make_node("Conv", ["image", "W", "B"], ["logits"])]
    out = helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, 4, "h", "w"])
    if ids_output:
        nodes.append(helper.make_node("ArgMax", ["logits"], ["ids"], axis=1, keepdims=0))
        out = helper.make_tensor_value_info("ids", TensorProto.INT64, [1, "h", "w"])
    graph = helper.make_graph(
        nodes, "colour", [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "h", "w"])], [out],
        initializer=[helper.make_tensor("W", TensorProto.FLOAT, weights.shape, weights.ravel()),
                     helper.make_tensor("B", TensorProto.FLOAT, bias.shape, bias)])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return path


def _stripes() -> np.ndarray:
    image = np.zeros((64, 128, 3), np.uint8)
    image[:, 0:32] = (255, 0, 0)
    image[:, 32:64] = (0, 255, 0)
    image[:, 64:96] = (0, 0, 255)  # 96:128 stays black
    return image


MAP = (Label.ROAD, Label.VEGETATION, Label.SKY)  # class 3 is beyond the map -> UNKNOWN


@pytest.mark.parametrize("ids_output", [False, True])
def test_onnx_segmenter_runs_a_real_model(tmp_path, ids_output):
    model = _colour_model(tmp_path / "colour.onnx", ids_output)
    seg = OnnxSegmenter(model, OnnxConfig(input_size=(64, 32), mean=(0, 0, 0), std=(1, 1, 1), class_map=MAP))
    (labels,) = seg.segment_frame(_one_camera_window(_stripes()), 0)
    assert labels.shape == (64, 128) and labels.dtype == np.uint8
    expected = np.repeat([Label.ROAD, Label.VEGETATION, Label.SKY, Label.UNKNOWN], 32)[None].repeat(64, 0)
    np.testing.assert_array_equal(labels, expected)


def test_onnx_normalisation_and_channel_order(tmp_path):
    model = _colour_model(tmp_path / "colour.onnx")
    grey = np.full((16, 16, 3), 100, np.uint8)
    raw = OnnxSegmenter(model, OnnxConfig(mean=(0, 0, 0), std=(1, 1, 1), class_map=MAP)).segment_image(grey)
    centred = OnnxSegmenter(model, OnnxConfig(mean=(100, 100, 100), std=(1, 1, 1), class_map=MAP + (Label.BUILDING,)))
    assert np.all(raw == Label.ROAD)  # ties between the colour logits go to the first class
    assert np.all(centred.segment_image(grey) == Label.BUILDING)  # mean-centred: only the constant logit is left
    red = np.zeros((16, 16, 3), np.uint8)
    red[..., 0] = 255
    bgr = OnnxSegmenter(model, OnnxConfig(mean=(0, 0, 0), std=(1, 1, 1), bgr=True, class_map=MAP))
    assert np.all(bgr.segment_image(red) == Label.SKY)


def test_onnx_default_map_is_cityscapes_and_bad_paths_are_named(tmp_path):
    from gspr.mgs.masks.onnx_model import CITYSCAPES_TO_LABEL

    assert len(CITYSCAPES_TO_LABEL) == 19
    assert CITYSCAPES_TO_LABEL[0] == Label.ROAD and CITYSCAPES_TO_LABEL[10] == Label.SKY
    assert CITYSCAPES_TO_LABEL[13] == Label.VEHICLE and CITYSCAPES_TO_LABEL[18] == Label.CYCLE
    with pytest.raises(FileNotFoundError, match="model_path"):
        OnnxSegmenter(tmp_path / "missing.onnx")
