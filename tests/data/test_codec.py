from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest

from gspr.data.codec import camera_with_encoded, decode_window, encode_window, window_to_wire
from gspr.data.errors import WindowValidationError
from gspr.data.window import SensorWindow
from tests.factories import make_window, replace_at, tree_paths


def assert_windows_equal(a: SensorWindow, b: SensorWindow) -> None:
    assert (a.current, a.pose_kind, a.window_id, a.meta) == (b.current, b.pose_kind, b.window_id, b.meta)
    assert len(a.frames) == len(b.frames)
    for fa, fb in zip(a.frames, b.frames):
        assert fa.timestamp == fb.timestamp
        for name in ("lidar", "lidar_to_ego", "ego_pose"):
            x, y = getattr(fa, name), getattr(fb, name)
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), name
        for ca, cb in zip(fa.cameras, fb.cameras, strict=True):
            assert ca.name == cb.name and ca.encoded == cb.encoded and ca.encoding == cb.encoding
            assert ca.image.tobytes() == cb.image.tobytes()
            assert ca.K.tobytes() == cb.K.tobytes() and ca.cam_to_ego.tobytes() == cb.cam_to_ego.tobytes()
            assert (ca.labels is None) == (cb.labels is None)
            if ca.labels is not None:
                assert ca.labels.tobytes() == cb.labels.tobytes()
        for name in ("center", "size", "yaw", "moving"):
            assert getattr(fa.boxes, name).tobytes() == getattr(fb.boxes, name).tobytes()
        assert fa.boxes.label == fb.boxes.label


@pytest.mark.parametrize("fmt", ["msgpack", "json"])
def test_round_trip_is_bit_exact(fmt):
    w = make_window()
    assert_windows_equal(w, decode_window(encode_window(w, fmt), fmt))


@pytest.mark.parametrize("fmt", ["msgpack", "json"])
@pytest.mark.parametrize("encoding", ["jpeg", "png"])
def test_compressed_images_keep_their_bytes(fmt, encoding):
    w = make_window(n_frames=1)
    cam = w.frames[0].cameras[0]
    w.frames[0].cameras[0] = camera_with_encoded(cam, encoding)
    out = decode_window(encode_window(w, fmt), fmt)
    assert out.frames[0].cameras[0].encoded == w.frames[0].cameras[0].encoded
    assert_windows_equal(w, out)
    if encoding == "png":  # lossless: the decoded pixels are the original ones
        assert out.frames[0].cameras[0].image.tobytes() == cam.image.tobytes()


def test_real_frame_round_trip_and_size(nuscenes_window):
    data = encode_window(nuscenes_window, "msgpack")
    t = time.perf_counter()
    out = decode_window(data, "msgpack")
    elapsed = time.perf_counter() - t
    assert_windows_equal(nuscenes_window, out)
    # 34,688 x 5 float32 LiDAR (694 kB) + six JPEGs: the wire adds only framing
    jpeg_bytes = sum(len(c.encoded) for c in nuscenes_window.current_frame.cameras)
    assert len(data) < jpeg_bytes + 34688 * 5 * 4 + 20_000
    assert elapsed < 2.0  # six 1600x900 JPEG decodes dominate (about 50 ms here)


def test_boxes_sent_in_lidar_frame_are_converted_to_ego():
    w = make_window(n_frames=1)
    f = w.frames[0]
    f.lidar_to_ego = np.array([[0, -1, 0, 1.0], [1, 0, 0, 0.5], [0, 0, 1, 1.8], [0, 0, 0, 1]], dtype=float)
    wire = window_to_wire(w)
    lidar_boxes = f.boxes.transformed(np.linalg.inv(f.lidar_to_ego))
    wire["frames"][0]["boxes"].update(
        frame="lidar",
        center={"dtype": "float64", "shape": [2, 3], "data": lidar_boxes.center.tobytes()},
        yaw={"dtype": "float64", "shape": [2], "data": lidar_boxes.yaw.tobytes()},
    )
    out = decode_window(msgpack.packb(wire, use_bin_type=True))
    np.testing.assert_allclose(out.frames[0].boxes.center, f.boxes.center, atol=1e-9)
    np.testing.assert_allclose(np.cos(out.frames[0].boxes.yaw - f.boxes.yaw), 1.0, atol=1e-12)


def test_default_current_is_middle_frame():
    wire = window_to_wire(make_window(n_frames=3))
    del wire["current"]
    assert decode_window(msgpack.packb(wire, use_bin_type=True)).current == 1


def _mutated(mutate) -> bytes:
    wire = window_to_wire(make_window())
    mutate(wire)
    return msgpack.packb(wire, use_bin_type=True)


def _nd(a: np.ndarray) -> dict:
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": a.tobytes()}


BAD_WIRE = {
    "truncated body": (lambda w: None, "body", "not valid msgpack"),
    "unknown version": (lambda w: w.update(version=7), "version", "unsupported wire version"),
    "frames missing": (lambda w: w.pop("frames"), "frames", "is required"),
    "frames not a list": (lambda w: w.update(frames={"a": 1}), "frames", "expected list"),
    "lidar dtype": (lambda w: w["frames"][0].update(lidar=_nd(np.zeros((10, 4), np.float64))),
                    "frames[0].lidar", "expected dtype float32"),
    "lidar shape": (lambda w: w["frames"][0].update(lidar=_nd(np.zeros((10, 3), np.float32))),
                    "frames[0].lidar", "(N, 4+)"),
    "lidar empty": (lambda w: w["frames"][1].update(lidar=_nd(np.zeros((0, 4), np.float32))),
                    "frames[1].lidar", "has no points"),
    "lidar NaN": (lambda w: w["frames"][0].update(lidar=_nd(np.full((5, 4), np.nan, np.float32))),
                  "frames[0].lidar", "NaN"),
    "byte count": (lambda w: w["frames"][0]["lidar"].update(data=b"\x00" * 7), "frames[0].lidar.data", "need"),
    "bad dtype name": (lambda w: w["frames"][0]["lidar"].update(dtype="complex128"), "frames[0].lidar.dtype",
                       "unsupported dtype"),
    "NaN pose": (lambda w: w["frames"][2].update(ego_pose=_nd(np.full((4, 4), np.nan))), "frames[2].ego_pose", "NaN"),
    "non-rigid pose": (lambda w: w["frames"][0].update(ego_pose=_nd(np.diag([2.0, 1, 1, 1]))),
                       "frames[0].ego_pose", "not a rigid transform"),
    "pose shape": (lambda w: w["frames"][0].update(lidar_to_ego=_nd(np.eye(3))), "frames[0].lidar_to_ego", "(4, 4)"),
    "corrupt jpeg": (lambda w: w["frames"][0]["cameras"][0].update(image={"encoding": "jpeg", "data": b"\xff\xd8garbage"}),
                     "frames[0].cameras[0].image", "could not be decoded as jpeg"),
    "image encoding": (lambda w: w["frames"][0]["cameras"][0].update(image={"encoding": "gif", "data": b"x"}),
                       "frames[0].cameras[0].image.encoding", "'jpeg' or 'png'"),
    "K for another size": (lambda w: w["frames"][0]["cameras"][0].update(
        K=_nd(np.array([[1266.0, 0, 816], [0, 1266, 491], [0, 0, 1]]))), "frames[0].cameras[0].K", "disagree"),
    "K not pinhole": (lambda w: w["frames"][0]["cameras"][0].update(K=_nd(np.eye(3) * 2)), "frames[0].cameras[0].K",
                      "pinhole"),
    "labels size": (lambda w: w["frames"][0]["cameras"][0].update(labels=_nd(np.zeros((5, 5), np.uint8))),
                    "frames[0].cameras[0].labels", "expected shape (36, 64)"),
    "labels unknown class": (lambda w: w["frames"][0]["cameras"][0].update(labels=_nd(np.full((36, 64), 200, np.uint8))),
                             "frames[0].cameras[0].labels", "not a known class"),
    "camera name": (lambda w: w["frames"][0]["cameras"][0].update(name=5), "frames[0].cameras[0].name", "expected str"),
    "box count": (lambda w: w["frames"][0]["boxes"].update(label=["car"]), "frames[0].boxes.label", "expected 2 strings"),
    "box size": (lambda w: w["frames"][0]["boxes"].update(size=_nd(-np.ones((2, 3)))), "frames[0].boxes.size",
                 "positive"),
    "box frame": (lambda w: w["frames"][0]["boxes"].update(frame="map"), "frames[0].boxes.frame", "'ego' or 'lidar'"),
    "too many boxes": (lambda w: w["frames"][0].update(boxes={
        "center": _nd(np.zeros((100_000, 3))), "size": _nd(np.ones((100_000, 3))), "yaw": _nd(np.zeros(100_000)),
        "label": ["car"] * 100_000, "moving": _nd(np.zeros(100_000, bool))}), "frames[0].boxes", "more than the limit"),
    "current out of range": (lambda w: w.update(current=5), "current", "must index a frame"),
    "current a bool": (lambda w: w.update(current=True), "current", "expected int"),
    "pose kind": (lambda w: w.update(pose_kind="absolute"), "pose_kind", "'global' or 'relative'"),
    "relative but not identity": (lambda w: w.update(pose_kind="relative"), "frames[1].ego_pose", "identity"),
    "meta values": (lambda w: w.update(meta={"a": 1}), "meta", "strings"),
}


@pytest.mark.parametrize("case", list(BAD_WIRE))
def test_bad_input_names_the_field(case):
    mutate, field, message = BAD_WIRE[case]
    data = _mutated(mutate)
    if case == "truncated body":
        data = data[: len(data) // 2]
    with pytest.raises(WindowValidationError) as err:
        decode_window(data)
    assert err.value.field == field, str(err.value)
    assert message in err.value.message, str(err.value)


def test_labels_accepted_raw_or_png():
    w = make_window(n_frames=1)
    wire = window_to_wire(w)
    assert wire["frames"][0]["cameras"][0]["labels"]["encoding"] == "png"
    wire["frames"][0]["cameras"][0]["labels"] = _nd(w.frames[0].cameras[0].labels)
    out = decode_window(msgpack.packb(wire, use_bin_type=True))
    assert out.frames[0].cameras[0].labels.tobytes() == w.frames[0].cameras[0].labels.tobytes()
    wire["frames"][0]["cameras"][0]["labels"] = {"encoding": "png", "data": b"broken"}
    with pytest.raises(WindowValidationError) as err:
        decode_window(msgpack.packb(wire, use_bin_type=True))
    assert err.value.field == "frames[0].cameras[0].labels"


def test_bad_json_and_base64():
    with pytest.raises(WindowValidationError, match="not valid json"):
        decode_window(b"{not json", "json")
    wire = window_to_wire(make_window(), binary=False)
    wire["frames"][0]["lidar"]["data"] = "@@not base64@@"
    import json

    with pytest.raises(WindowValidationError) as err:
        decode_window(json.dumps(wire).encode(), "json")
    assert err.value.field == "frames[0].lidar.data"


def test_relative_query_window_is_accepted():
    q = make_window().as_query()
    out = decode_window(encode_window(q))
    assert out.pose_kind == "relative"
    np.testing.assert_allclose(out.frames[out.current].ego_pose, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(out.frames[0].ego_pose[0, 3], -3.0, atol=0.01)


HOSTILE_ARRAYS = {
    "dtype a list": ({"dtype": ["float32"], "shape": [1], "data": b""}, "x.dtype", "unsupported dtype"),
    "dtype a map": ({"dtype": {"a": 1}, "shape": [1], "data": b""}, "x.dtype", "unsupported dtype"),
    # an int64 product wraps round: 2**40 * 2**40 * 4 bytes used to come out as "0 bytes needed"
    "shape wraps int64": ({"dtype": "float32", "shape": [2**40, 2**40], "data": b""}, "x.shape", "too large"),
    "large shape, few bytes": ({"dtype": "float32", "shape": [2**20, 2**20], "data": b""}, "x.data", "need 4398"),
    "shape past int64": ({"dtype": "uint8", "shape": [2**70], "data": b""}, "x.shape", "too large"),
    "zero-sized but huge": ({"dtype": "float64", "shape": [0, 2**62], "data": b""}, "x.shape", "too large"),
    "too many dimensions": ({"dtype": "uint8", "shape": [1] * 70, "data": b"x"}, "x.shape", "dimensions"),
}


@pytest.mark.parametrize("case", list(HOSTILE_ARRAYS))
def test_hostile_arrays_raise_window_validation_error(case):
    from gspr.data.codec import array_from_wire

    obj, field, message = HOSTILE_ARRAYS[case]
    with pytest.raises(WindowValidationError) as err:
        array_from_wire("x", obj)
    assert err.value.field == field and message in err.value.message, str(err.value)


def test_zero_sized_arrays_with_large_dimensions_still_decode():
    from gspr.data.codec import array_from_wire

    assert array_from_wire("x", {"dtype": "uint8", "shape": [0, 2**40], "data": b""}).shape == (0, 2**40)


@pytest.mark.parametrize("fmt", ["msgpack", "json"])
def test_random_damage_raises_only_window_validation_error(fmt):
    """The codec itself (not the service's catch) turns hostile wire trees into WindowValidationError."""
    import json

    rng = np.random.default_rng(7)
    base = window_to_wire(make_window(), binary=fmt == "msgpack")
    junk = [None, -1, 1.5, "x", [], {}, [[1]], True, 2**62, -(2**63), ["float32"], {"dtype": "float32"},
            {"dtype": ["float32"], "shape": [1], "data": b""},
            {"dtype": "float32", "shape": [2**40, 2**40], "data": b""},
            {"dtype": "uint8", "shape": [2**62, 8], "data": b""},
            {"dtype": "float64", "shape": [0, 2**62], "data": b""}]
    if fmt == "json":
        junk += [10**400, -(10**400), float("nan")]  # JSON has unbounded integers; Python's json reads NaN

    all_paths = list(tree_paths(base))
    for _ in range(300):
        tree = msgpack.unpackb(msgpack.packb(base, use_bin_type=True), raw=False)
        path = all_paths[rng.integers(len(all_paths))]
        value = junk[rng.integers(len(junk))]
        if fmt == "json" and isinstance(value, dict) and isinstance(value.get("data"), bytes):
            value = {**value, "data": ""}
        replace_at(tree, path, value)
        data = msgpack.packb(tree, use_bin_type=True) if fmt == "msgpack" else json.dumps(tree).encode()
        try:
            decode_window(data, fmt)
        except WindowValidationError:
            pass
