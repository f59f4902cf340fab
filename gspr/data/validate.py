"""Validation of sensor windows: every check names the field it rejects and what it expected.

Decoding (gspr.data.codec) checks types and shapes as it goes; this module checks the assembled window's
semantics: finite values, rigid transforms, calibration consistent with the image, limits on sizes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gspr.data.errors import WindowValidationError
from gspr.data.ground import RoadCheck, road_height
from gspr.data.semantics import Label
from gspr.data.window import Boxes, Camera, Frame, SensorWindow, is_rigid


@dataclass(frozen=True)
class ValidationLimits:
    """Upper bounds that keep one upload from exhausting a worker (a real 32-beam sweep is ~35k points)."""

    max_frames: int = 9
    max_points: int = 2_000_000
    max_cameras: int = 12
    max_image_pixels: int = 4096 * 3072
    #: decoded image pixels of a whole window (labels come on top, one byte each): three frames of six
    #: 1600x900 cameras are 25.9 M. Checked against the JPEG/PNG headers before anything is decoded.
    max_window_pixels: int = 2**25
    #: magnitudes past which arithmetic in the pipeline overflows or loses all precision, refused here with the
    #: field named: pixel intrinsics, translations of poses and extrinsics (UTM northings are ~1e7 m), and
    #: LiDAR coordinates (sensors see a few hundred metres).
    max_intrinsic_px: float = 1e6
    max_translation_m: float = 1e8
    max_lidar_m: float = 1e5
    max_boxes: int = 10_000
    #: the principal point must lie inside this central fraction of the image: a K for another resolution fails.
    principal_point_margin: float = 0.1
    #: a relative (query) window's current pose must be the identity within this.
    identity_tol: float = 1e-4


DEFAULT_LIMITS = ValidationLimits()


def _fail(path: str, message: str) -> None:
    raise WindowValidationError(path, message)


def check_array(path: str, a: object, dtype: type | tuple | None, shape: tuple) -> np.ndarray:
    """Check an ndarray's dtype and shape; ``None`` in ``shape`` means any length, ``...`` any trailing dims."""
    if not isinstance(a, np.ndarray):
        _fail(path, f"expected an array, got {type(a).__name__}")
    if dtype is not None:
        allowed = dtype if isinstance(dtype, tuple) else (dtype,)
        if a.dtype.type not in allowed:
            names = " or ".join(np.dtype(t).name for t in allowed)
            _fail(path, f"expected dtype {names}, got {a.dtype.name}")
    if a.ndim != len(shape):
        _fail(path, f"expected shape {_shape_str(shape)}, got {tuple(a.shape)}")
    for got, want in zip(a.shape, shape):
        if want is not None and got != want:
            _fail(path, f"expected shape {_shape_str(shape)}, got {tuple(a.shape)}")
    return a


def _shape_str(shape: tuple) -> str:
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"


def check_finite(path: str, a: np.ndarray) -> None:
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0].tolist()
        _fail(path, f"contains NaN or inf (first at index {bad})")


def check_transform(path: str, T: object, limits: ValidationLimits = DEFAULT_LIMITS) -> np.ndarray:
    T = check_array(path, T, (np.float32, np.float64), (4, 4))
    check_finite(path, T)
    if not is_rigid(T.astype(np.float64)):
        _fail(path, "is not a rigid transform (rotation must be orthonormal with det 1, last row 0 0 0 1)")
    if np.abs(T[:3, 3]).max() > limits.max_translation_m:
        _fail(path, f"translation {np.abs(T[:3, 3]).max():.3g} m is beyond the limit {limits.max_translation_m:g} m")
    return T


def validate_camera(path: str, cam: Camera, limits: ValidationLimits) -> None:
    if not cam.name:
        _fail(f"{path}.name", "must be a non-empty string")
    img = check_array(f"{path}.image", cam.image, np.uint8, (None, None, 3))
    h, w = img.shape[:2]
    if h == 0 or w == 0:
        _fail(f"{path}.image", "is empty")
    if h * w > limits.max_image_pixels:
        _fail(f"{path}.image", f"has {h * w} pixels, more than the limit {limits.max_image_pixels}")
    K = check_array(f"{path}.K", cam.K, (np.float32, np.float64), (3, 3))
    check_finite(f"{path}.K", K)
    if np.abs(K).max() > limits.max_intrinsic_px:
        _fail(f"{path}.K", f"entry {np.abs(K).max():.3g} is beyond the limit {limits.max_intrinsic_px:g} px")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        _fail(f"{path}.K", "focal lengths K[0,0] and K[1,1] must be positive")
    if not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        _fail(f"{path}.K", "must be a pinhole matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    m = limits.principal_point_margin
    cx, cy = K[0, 2], K[1, 2]
    if not (m * w < cx < (1 - m) * w and m * h < cy < (1 - m) * h):
        _fail(
            f"{path}.K",
            f"principal point ({cx:.1f}, {cy:.1f}) does not fit the {w}x{h} image: intrinsics and image size disagree",
        )
    check_transform(f"{path}.cam_to_ego", cam.cam_to_ego)
    if cam.labels is not None:
        lab = check_array(f"{path}.labels", cam.labels, np.uint8, (h, w))
        if lab.size and int(lab.max()) >= len(Label):
            _fail(f"{path}.labels", f"label id {int(lab.max())} is not a known class (0..{len(Label) - 1})")


def validate_boxes(path: str, boxes: Boxes, limits: ValidationLimits) -> None:
    m = len(boxes)
    if m > limits.max_boxes:
        _fail(path, f"has {m} boxes, more than the limit {limits.max_boxes}")
    for name, shape in (("center", (m, 3)), ("size", (m, 3)), ("yaw", (m,))):
        a = check_array(f"{path}.{name}", getattr(boxes, name), (np.float32, np.float64), shape)
        check_finite(f"{path}.{name}", a)
    if m and np.any(boxes.size <= 0):
        _fail(f"{path}.size", "box sizes must be positive")
    check_array(f"{path}.moving", boxes.moving, np.bool_, (m,))
    if len(boxes.label) != m or not all(isinstance(s, str) for s in boxes.label):
        _fail(f"{path}.label", f"expected {m} strings, one per box")


def validate_frame(path: str, frame: Frame, limits: ValidationLimits) -> None:
    if not np.isfinite(frame.timestamp):
        _fail(f"{path}.timestamp", "must be finite")
    pts = check_array(f"{path}.lidar", frame.lidar, np.float32, (None, None))
    if pts.shape[1] < 4:
        _fail(f"{path}.lidar", f"expected shape (N, 4+) with x, y, z, intensity; got {tuple(pts.shape)}")
    if pts.shape[0] == 0:
        _fail(f"{path}.lidar", "has no points")
    if pts.shape[0] > limits.max_points:
        _fail(f"{path}.lidar", f"has {pts.shape[0]} points, more than the limit {limits.max_points}")
    check_finite(f"{path}.lidar", pts)
    xyz = pts[:, :3]
    if max(xyz.max(), -xyz.min()) > limits.max_lidar_m:  # no copy of the cloud (it may hold millions)
        _fail(f"{path}.lidar", f"a coordinate of {max(xyz.max(), -xyz.min()):.3g} m is beyond the limit "
                               f"{limits.max_lidar_m:g} m")
    check_transform(f"{path}.lidar_to_ego", frame.lidar_to_ego)
    check_transform(f"{path}.ego_pose", frame.ego_pose)
    if len(frame.cameras) > limits.max_cameras:
        _fail(f"{path}.cameras", f"has {len(frame.cameras)} cameras, more than the limit {limits.max_cameras}")
    names = set()
    for j, cam in enumerate(frame.cameras):
        validate_camera(f"{path}.cameras[{j}]", cam, limits)
        if cam.name in names:
            _fail(f"{path}.cameras[{j}].name", f"duplicate camera name {cam.name!r}")
        names.add(cam.name)
    validate_boxes(f"{path}.boxes", frame.boxes, limits)


#: LiDAR points the road-height check looks at, at most (a 32-beam sweep has ~35k).
ROAD_CHECK_POINTS = 100_000


#: heights searched for the road by the canonical-frame check: wider than a sensor is ever mounted, so that a
#: road lifted or sunk far out of place is found (and refused) rather than missed
CANONICAL_CHECK = RoadCheck(z_range_m=(-10.0, 10.0))


def check_canonical_frame(window: SensorWindow) -> None:
    """Refuse a window with a frame whose road lies far from z = 0 in the ego frame (a sensor-frame or mistyped
    ``lidar_to_ego``). Every frame is checked: a side frame's extrinsic can be wrong alone."""
    for i, frame in enumerate(window.frames):
        # a fixed-size, evenly strided sample: the road's height is a median, and a full float64 copy of a
        # million-point sweep would cost the API process three times the upload
        sample = frame.lidar[::max(1, len(frame.lidar) // ROAD_CHECK_POINTS), :3].astype(np.float64)
        height = road_height(sample @ frame.lidar_to_ego[:3, :3].T + frame.lidar_to_ego[:3, 3], CANONICAL_CHECK)
        if height is not None and abs(height) > CANONICAL_CHECK.max_offset_m:
            _fail(f"frames[{i}].lidar_to_ego",
                  f"the road lies at z = {height:.2f} m in the ego frame; the canonical ego frame has its origin on "
                  "the road below the vehicle (x forward, y left, z up), so lidar_to_ego must lift the LiDAR by its "
                  "mounting height (docs/wire-format.md)")


def validate_window(window: SensorWindow, limits: ValidationLimits = DEFAULT_LIMITS) -> None:
    n = len(window.frames)
    if n == 0:
        _fail("frames", "a window needs at least one frame")
    if n > limits.max_frames:
        _fail("frames", f"has {n} frames, more than the limit {limits.max_frames}")
    if not 0 <= window.current < n:
        _fail("current", f"must index a frame (0..{n - 1}), got {window.current}")
    if window.pose_kind not in ("global", "relative"):
        _fail("pose_kind", f"must be 'global' or 'relative', got {window.pose_kind!r}")
    for i, frame in enumerate(window.frames):
        validate_frame(f"frames[{i}]", frame, limits)
    check_canonical_frame(window)
    if window.pose_kind == "relative":
        cur = window.frames[window.current].ego_pose
        if not np.allclose(cur, np.eye(4), atol=limits.identity_tol):
            _fail(
                f"frames[{window.current}].ego_pose",
                "a relative (query) window's current frame must have the identity pose",
            )
