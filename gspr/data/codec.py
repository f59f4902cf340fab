"""Wire codec for sensor windows: msgpack with arrays as raw binary, JSON with base64 as the fallback.

The wire form (version 1) is a plain tree of maps, documented in openapi/ and docs/wire-format.md:

    {"version": 1, "window_id": str | null, "current": int, "pose_kind": "global" | "relative",
     "meta": {str: str},
     "frames": [{"timestamp": float, "lidar": ND, "lidar_to_ego": ND, "ego_pose": ND,
                 "cameras": [{"name": str, "image": IMAGE, "K": ND, "cam_to_ego": ND, "labels": LABELS | null}],
                 "boxes": {"frame": "ego" | "lidar", "center": ND, "size": ND, "yaw": ND,
                           "label": [str], "moving": ND}}]}
    ND    = {"dtype": "float32" | ..., "shape": [int, ...], "data": bytes (msgpack) | base64 str (JSON)}
    IMAGE = {"encoding": "jpeg" | "png", "data": bytes | base64 str}  or an ND uint8 (H, W, 3) RGB array
    LABELS = {"encoding": "png", "data": ...} (8-bit grey PNG, what encoders send) or an ND uint8 (H, W)

Round trips are bit-exact: arrays keep dtype, shape and bytes; compressed images keep their original bytes;
label images travel as lossless PNG (a fifth of the raw size on simulated frames) and decode to the same array.
Every decoding error is a WindowValidationError naming the field.
"""

from __future__ import annotations

import base64
import json
import math
from typing import Any, Literal

import cv2
import msgpack
import numpy as np

from gspr.data.errors import WindowValidationError
from gspr.data.image_header import ImageHeader, ImageHeaderError, read_header
from gspr.data.validate import DEFAULT_LIMITS, ValidationLimits, validate_boxes, validate_window
from gspr.data.window import Boxes, Camera, Frame, SensorWindow

WIRE_VERSION = 1
#: the top-level fields of a wire window; anything else is refused, not stored.
WINDOW_KEYS = frozenset({"version", "window_id", "current", "pose_kind", "meta", "frames"})
WireFormat = Literal["msgpack", "json"]

#: dtypes accepted on the wire (little-endian); anything else is rejected by name.
ALLOWED_DTYPES = {"float32", "float64", "uint8", "uint16", "int32", "int64", "bool"}
#: most dimensions a wire array may declare (numpy's own limit is 64; sensor arrays use at most 3).
MAX_NDIM = 8


# ----------------------------------------------------------------------------------------------- arrays


def array_to_wire(a: np.ndarray, binary: bool) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    if a.dtype.name not in ALLOWED_DTYPES:
        raise ValueError(f"dtype {a.dtype.name} cannot be sent; use one of {sorted(ALLOWED_DTYPES)}")
    data = a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": data if binary else base64.b64encode(data).decode()}


def array_from_wire(path: str, obj: Any) -> np.ndarray:
    if not isinstance(obj, dict) or not {"dtype", "shape", "data"} <= obj.keys():
        raise WindowValidationError(path, "expected an array object {dtype, shape, data}")
    dtype, shape, data = obj["dtype"], obj["shape"], obj["data"]
    if not isinstance(dtype, str) or dtype not in ALLOWED_DTYPES:
        raise WindowValidationError(f"{path}.dtype", f"unsupported dtype {dtype!r}; one of {sorted(ALLOWED_DTYPES)}")
    if not isinstance(shape, list) or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape):
        raise WindowValidationError(f"{path}.shape", "must be a list of non-negative integers")
    if len(shape) > MAX_NDIM:
        raise WindowValidationError(f"{path}.shape", f"has {len(shape)} dimensions, more than {MAX_NDIM}")
    dt = np.dtype(dtype).newbyteorder("<")
    if math.prod(s for s in shape if s) * dt.itemsize > np.iinfo(np.intp).max:  # numpy's check leaves 0s out
        raise WindowValidationError(f"{path}.shape", f"{shape} is too large for an array of {dtype}")
    data = _bytes_field(f"{path}.data", data)
    expected = math.prod(shape) * dt.itemsize
    if len(data) != expected:
        raise WindowValidationError(
            f"{path}.data", f"has {len(data)} bytes, but dtype {dtype} and shape {shape} need {expected}"
        )
    return np.frombuffer(data, dtype=dt).reshape(shape).astype(np.dtype(dtype), copy=True)


def _bytes_field(path: str, data: Any) -> bytes:
    if isinstance(data, bytes):
        return data
    if isinstance(data, str):
        try:
            return base64.b64decode(data, validate=True)
        except ValueError:
            raise WindowValidationError(path, "is not valid base64") from None
    raise WindowValidationError(path, f"expected bytes (msgpack) or a base64 string (JSON), got {type(data).__name__}")


# ----------------------------------------------------------------------------------------------- images


def image_header(path: str, data: bytes, encoding: str, max_pixels: int = DEFAULT_LIMITS.max_image_pixels) -> ImageHeader:
    """The size a JPEG/PNG declares, checked against ``max_pixels`` before anything is decoded."""
    try:
        head = read_header(data)
    except ImageHeaderError as exc:
        raise WindowValidationError(path, f"could not be decoded as {encoding}: the data {exc}") from None
    if head.format != encoding:
        raise WindowValidationError(path, f"could not be decoded as {encoding}: the data is a {head.format.upper()}")
    if head.pixels > max_pixels:
        raise WindowValidationError(
            path, f"declares {head.width}x{head.height} = {head.pixels} pixels, more than the limit {max_pixels}")
    return head


def decode_image(path: str, data: bytes, encoding: str, max_pixels: int = DEFAULT_LIMITS.max_image_pixels) -> np.ndarray:
    """JPEG/PNG bytes -> H x W x 3 uint8 RGB; the header's size is checked first (see ``image_header``)."""
    image_header(path, data, encoding, max_pixels)
    buf = np.frombuffer(data, dtype=np.uint8)
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    except cv2.error:
        img = None
    if img is None:
        raise WindowValidationError(path, f"could not be decoded as {encoding}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def encode_image(rgb: np.ndarray, encoding: Literal["jpeg", "png"] = "jpeg", quality: int = 90) -> bytes:
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    if encoding == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    else:
        ok, buf = cv2.imencode(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise ValueError(f"could not encode image as {encoding}")
    return buf.tobytes()


def encode_labels(labels: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", labels, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise ValueError("could not encode labels as png")
    return buf.tobytes()


def decode_labels(path: str, obj: dict, max_pixels: int = DEFAULT_LIMITS.max_image_pixels) -> np.ndarray:
    if obj.get("encoding") != "png":
        raise WindowValidationError(f"{path}.encoding", f"labels must be 'png' encoded or an array, got {obj.get('encoding')!r}")
    data = _bytes_field(f"{path}.data", obj.get("data"))
    image_header(path, data, "png", max_pixels)
    buf = np.frombuffer(data, dtype=np.uint8)
    try:
        labels = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    except cv2.error:
        labels = None
    if labels is None or labels.dtype != np.uint8 or labels.ndim != 2:
        raise WindowValidationError(path, "could not be decoded as an 8-bit single-channel png")
    return labels


def camera_with_encoded(cam: Camera, encoding: Literal["jpeg", "png"], quality: int = 90) -> Camera:
    """The same camera carrying compressed bytes; its decoded image becomes what the bytes decode to."""
    data = encode_image(cam.image, encoding, quality)
    return Camera(cam.name, decode_image("image", data, encoding), cam.K, cam.cam_to_ego, cam.labels, data, encoding)


# ----------------------------------------------------------------------------------------------- frames


def _camera_to_wire(cam: Camera, binary: bool) -> dict[str, Any]:
    if cam.encoded is not None:
        image: dict[str, Any] = {
            "encoding": cam.encoding,
            "data": cam.encoded if binary else base64.b64encode(cam.encoded).decode(),
        }
    else:
        image = array_to_wire(cam.image, binary)
    return {
        "name": cam.name,
        "image": image,
        "K": array_to_wire(cam.K, binary),
        "cam_to_ego": array_to_wire(cam.cam_to_ego, binary),
        "labels": None if cam.labels is None else _labels_to_wire(cam.labels, binary),
    }


def _labels_to_wire(labels: np.ndarray, binary: bool) -> dict[str, Any]:
    data = encode_labels(labels)
    return {"encoding": "png", "data": data if binary else base64.b64encode(data).decode()}


def frame_to_wire(frame: Frame, binary: bool = True) -> dict[str, Any]:
    b = frame.boxes
    return {
        "timestamp": float(frame.timestamp),
        "lidar": array_to_wire(frame.lidar, binary),
        "lidar_to_ego": array_to_wire(frame.lidar_to_ego, binary),
        "ego_pose": array_to_wire(frame.ego_pose, binary),
        "cameras": [_camera_to_wire(c, binary) for c in frame.cameras],
        "boxes": {
            "frame": "ego",
            "center": array_to_wire(b.center, binary),
            "size": array_to_wire(b.size, binary),
            "yaw": array_to_wire(b.yaw, binary),
            "label": list(b.label),
            "moving": array_to_wire(b.moving, binary),
        },
    }


def _get(path: str, obj: dict, key: str, types: type | tuple, optional: bool = False) -> Any:
    full = f"{path}.{key}" if path else key
    if obj.get(key) is None:
        if optional:
            return None
        raise WindowValidationError(full, "is required")
    v = obj[key]
    allowed = types if isinstance(types, tuple) else (types,)
    if not isinstance(v, allowed) or (isinstance(v, bool) and bool not in allowed):
        names = " or ".join(t.__name__ for t in allowed)
        raise WindowValidationError(full, f"expected {names}, got {type(v).__name__}")
    return v


def _camera_from_wire(path: str, obj: Any, limits: ValidationLimits, pixels: bool = True) -> Camera:
    if not isinstance(obj, dict):
        raise WindowValidationError(path, "expected an object")
    name = _get(path, obj, "name", str)
    img = _get(path, obj, "image", dict)
    encoded, encoding = None, None
    if "encoding" in img:
        encoding = _image_encoding(path, img)
        encoded = _bytes_field(f"{path}.image.data", img.get("data"))
        image = decode_image(f"{path}.image", encoded, encoding, limits.max_image_pixels)
        if not pixels:  # decodable, and only its size matters from here on: a zero-stride stand-in
            image = np.broadcast_to(np.zeros((), np.uint8), image.shape)
    else:
        image = array_from_wire(f"{path}.image", img)
    K = array_from_wire(f"{path}.K", _get(path, obj, "K", dict))
    cam_to_ego = array_from_wire(f"{path}.cam_to_ego", _get(path, obj, "cam_to_ego", dict))
    labels_obj = _get(path, obj, "labels", dict, optional=True)
    if labels_obj is None:
        labels = None
    elif "encoding" in labels_obj:
        labels = decode_labels(f"{path}.labels", labels_obj, limits.max_image_pixels)
    else:
        labels = array_from_wire(f"{path}.labels", labels_obj)
    return Camera(name, image, K, cam_to_ego, labels, encoded, encoding)


def _image_encoding(path: str, img: dict) -> Literal["jpeg", "png"]:
    encoding = img["encoding"]
    if encoding not in ("jpeg", "png"):
        raise WindowValidationError(f"{path}.image.encoding", f"must be 'jpeg' or 'png', got {encoding!r}")
    return encoding


def _declared_size(path: str, obj: dict, encoding: str | None, limits: ValidationLimits) -> tuple[int, int] | None:
    """(height, width) of a wire image from its JPEG/PNG header or its array shape, before decoding; None when
    it has neither (decoding then says what is wrong with it)."""
    if encoding is not None:
        head = image_header(path, _bytes_field(f"{path}.data", obj.get("data")), encoding, limits.max_image_pixels)
        return head.height, head.width
    shape = obj.get("shape")
    if isinstance(shape, list) and len(shape) >= 2 and all(type(s) is int and s >= 0 for s in shape[:2]):
        return shape[0], shape[1]
    return None


def frame_pixels(path: str, obj: Any, limits: ValidationLimits = DEFAULT_LIMITS) -> int:
    """A wire frame's camera count and every image's declared size, checked before any image is decoded (a
    few hundred bytes of JPEG can declare gigapixels); returns the frame's image pixels for the window budget."""
    if not isinstance(obj, dict) or not isinstance(obj.get("cameras"), list):
        return 0
    cams = obj["cameras"]
    if len(cams) > limits.max_cameras:
        raise WindowValidationError(f"{path}.cameras",
                                    f"has {len(cams)} cameras, more than the limit {limits.max_cameras}")
    total = 0
    for j, cam in enumerate(cams):
        cpath = f"{path}.cameras[{j}]"
        img = cam.get("image") if isinstance(cam, dict) else None
        if not isinstance(img, dict):
            continue
        size = _declared_size(f"{cpath}.image", img, _image_encoding(cpath, img) if "encoding" in img else None,
                              limits)
        if size is None:
            continue
        if size[0] * size[1] > limits.max_image_pixels:
            raise WindowValidationError(f"{cpath}.image", f"has {size[0] * size[1]} pixels, more than the limit "
                                                          f"{limits.max_image_pixels}")
        labels = cam.get("labels")
        if isinstance(labels, dict) and labels.get("encoding") == "png":
            declared = _declared_size(f"{cpath}.labels", labels, "png", limits)
            if declared != size:
                raise WindowValidationError(f"{cpath}.labels", f"declares {declared[1]}x{declared[0]} pixels; its "
                                                               f"image is {size[1]}x{size[0]}")
        total += size[0] * size[1]
        if total > limits.max_window_pixels:
            raise WindowValidationError(f"{path}.cameras", f"images total more than the window's limit of "
                                                           f"{limits.max_window_pixels} pixels")
    return total


def _boxes_from_wire(path: str, obj: Any, lidar_to_ego: np.ndarray) -> Boxes:
    if obj is None:
        return Boxes.empty()
    if not isinstance(obj, dict):
        raise WindowValidationError(path, "expected an object")
    frame = obj.get("frame", "ego")
    if frame not in ("ego", "lidar"):
        raise WindowValidationError(f"{path}.frame", f"must be 'ego' or 'lidar', got {frame!r}")
    labels = _get(path, obj, "label", list)
    moving = array_from_wire(f"{path}.moving", _get(path, obj, "moving", dict))
    boxes = Boxes(
        array_from_wire(f"{path}.center", _get(path, obj, "center", dict)),
        array_from_wire(f"{path}.size", _get(path, obj, "size", dict)),
        array_from_wire(f"{path}.yaw", _get(path, obj, "yaw", dict)),
        labels,
        moving,
    )
    if frame == "lidar":
        validate_boxes(path, boxes, DEFAULT_LIMITS)
        boxes = boxes.transformed(lidar_to_ego.astype(np.float64))
    return boxes


def frame_from_wire(path: str, obj: Any, limits: ValidationLimits = DEFAULT_LIMITS) -> Frame:
    frame_pixels(path, obj, limits)
    return _frame_from_wire(path, obj, limits)


def _frame_from_wire(path: str, obj: Any, limits: ValidationLimits, pixels: bool = True) -> Frame:
    if not isinstance(obj, dict):
        raise WindowValidationError(path, "expected an object")
    ts = _get(path, obj, "timestamp", (int, float))
    if not (isinstance(ts, float) or abs(ts) < 2**63) or not np.isfinite(ts):  # JSON integers are unbounded
        raise WindowValidationError(f"{path}.timestamp", f"must be a finite number of seconds, got {ts!r:.40}")
    lidar = array_from_wire(f"{path}.lidar", _get(path, obj, "lidar", dict))
    lidar_to_ego = array_from_wire(f"{path}.lidar_to_ego", _get(path, obj, "lidar_to_ego", dict))
    ego_pose = array_from_wire(f"{path}.ego_pose", _get(path, obj, "ego_pose", dict))
    cams = _get(path, obj, "cameras", list, optional=True) or []
    cameras = [_camera_from_wire(f"{path}.cameras[{j}]", c, limits, pixels) for j, c in enumerate(cams)]
    if lidar_to_ego.shape != (4, 4):
        raise WindowValidationError(f"{path}.lidar_to_ego", f"expected shape (4, 4), got {lidar_to_ego.shape}")
    boxes = _boxes_from_wire(f"{path}.boxes", obj.get("boxes"), lidar_to_ego)
    return Frame(float(ts), lidar, lidar_to_ego, ego_pose, cameras, boxes)


# ----------------------------------------------------------------------------------------------- windows


def window_to_wire(window: SensorWindow, binary: bool = True) -> dict[str, Any]:
    return {
        "version": WIRE_VERSION,
        "window_id": window.window_id,
        "current": window.current,
        "pose_kind": window.pose_kind,
        "meta": dict(window.meta),
        "frames": [frame_to_wire(f, binary) for f in window.frames],
    }


def window_from_wire(obj: Any, limits: ValidationLimits = DEFAULT_LIMITS, pixels: bool = True) -> SensorWindow:
    """The wire tree -> a validated SensorWindow. ``pixels=False`` checks that every compressed image decodes but
    keeps only its size (a read-only zero-stride array): for callers that validate and store the bytes as
    received (the API), which would otherwise hold every decoded image of the window at once."""
    if not isinstance(obj, dict):
        raise WindowValidationError("body", "expected an object at the top level")
    unknown = sorted(str(k) for k in obj.keys() - WINDOW_KEYS)
    if unknown:
        raise WindowValidationError(unknown[0][:64], f"is not a window field (expected {sorted(WINDOW_KEYS)})")
    version = obj.get("version", WIRE_VERSION)
    if version != WIRE_VERSION:
        raise WindowValidationError("version", f"unsupported wire version {version!r}; this server speaks {WIRE_VERSION}")
    frames_obj = _get("", obj, "frames", list)
    if len(frames_obj) > limits.max_frames:
        raise WindowValidationError("frames", f"has {len(frames_obj)} frames, more than the limit {limits.max_frames}")
    current = _get("", obj, "current", int, optional=True)
    pose_kind = _get("", obj, "pose_kind", str, optional=True) or "global"
    window_id = _get("", obj, "window_id", str, optional=True)
    meta = _get("", obj, "meta", dict, optional=True) or {}
    if not all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items()):
        raise WindowValidationError("meta", "must map strings to strings")
    total_pixels = 0
    for i, f in enumerate(frames_obj):  # every camera count and image size first: nothing is decoded yet
        total_pixels += frame_pixels(f"frames[{i}]", f, limits)
        if total_pixels > limits.max_window_pixels:
            raise WindowValidationError("frames", f"images total more than the window's limit of "
                                                  f"{limits.max_window_pixels} pixels")
    frames = [_frame_from_wire(f"frames[{i}]", f, limits, pixels) for i, f in enumerate(frames_obj)]
    window = SensorWindow(frames, len(frames) // 2 if current is None else current, pose_kind, window_id, meta)
    validate_window(window, limits)
    return window


def encode_window(window: SensorWindow, fmt: WireFormat = "msgpack") -> bytes:
    if fmt == "msgpack":
        return msgpack.packb(window_to_wire(window, binary=True), use_bin_type=True)
    return json.dumps(window_to_wire(window, binary=False), separators=(",", ":")).encode()


#: values (array elements and map entries) one wire body may hold in all. A window holds a few dozen besides its
#: box labels (10,000 per frame at most), a batch of windows a few hundred thousand; a hostile body of 1-byte
#: empty arrays would otherwise cost ~60 bytes of server memory per byte sent.
MAX_WIRE_VALUES = 1_000_000
#: entries of one msgpack map (``meta`` and the wire objects have a handful).
MAX_MAP_LEN = 10_000


class _TooManyValues(ValueError):
    pass


def unpack(data: bytes, fmt: WireFormat, max_values: int = MAX_WIRE_VALUES) -> Any:
    """Bytes -> the wire tree, with a WindowValidationError for malformed bodies, bodies nested past the parser's
    stack, and bodies of more than ``max_values`` values (counted before or while parsing, never after)."""
    seen = 0

    def count(obj):  # every array and map, and every element of each (so empty arrays count too)
        nonlocal seen
        seen += len(obj) + 1
        if seen > max_values:
            raise _TooManyValues
        return obj

    try:
        if fmt == "msgpack":
            return msgpack.unpackb(data, raw=False, strict_map_key=True, list_hook=count, object_hook=count,
                                   max_array_len=max_values, max_map_len=MAX_MAP_LEN)
        # every JSON value after a container's first is preceded by a comma: an upper bound, in C, before parsing
        if data.count(b",") + data.count(b"[") + data.count(b"{") > max_values:
            raise _TooManyValues
        return json.loads(data)
    except _TooManyValues:
        raise WindowValidationError("body", f"holds more than {max_values} values") from None
    except (RecursionError, msgpack.StackError):
        raise WindowValidationError("body", f"is not valid {fmt}: nested too deeply") from None
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, UnicodeDecodeError) as exc:
        raise WindowValidationError("body", f"is not valid {fmt}: {exc}") from None


def decode_window(data: bytes, fmt: WireFormat = "msgpack", limits: ValidationLimits = DEFAULT_LIMITS,
                  pixels: bool = True) -> SensorWindow:
    return window_from_wire(unpack(data, fmt), limits, pixels)


def encode_frame(frame: Frame) -> bytes:
    """One frame as msgpack (the on-disk dataset stores frames, windows are formed when reading)."""
    return msgpack.packb(frame_to_wire(frame, binary=True), use_bin_type=True)


def decode_frame(data: bytes, path: str = "frame") -> Frame:
    try:
        tree = unpack(data, "msgpack")
    except WindowValidationError as exc:  # the frame's file, not a request body, is malformed
        raise WindowValidationError(path, exc.message) from None
    return frame_from_wire(path, tree)
