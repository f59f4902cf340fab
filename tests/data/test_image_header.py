"""Image sizes come from the JPEG/PNG header, and every limit on them holds before any pixel is decoded."""

from __future__ import annotations

import resource
import time

import cv2
import msgpack
import numpy as np
import pytest

from gspr.data.codec import decode_frame, decode_window, encode_image, frame_to_wire
from gspr.data.errors import WindowValidationError
from gspr.data.image_header import ImageHeaderError, read_header
from tests.factories import make_window
from tests.service.api import attacks


@pytest.mark.parametrize("width,height", [(64, 36), (1600, 900), (1, 7)])
@pytest.mark.parametrize("kind", ["jpeg", "png", "progressive"])
def test_header_size_is_the_decoded_size(kind, width, height):
    img = np.random.default_rng(0).integers(0, 256, (height, width, 3), dtype=np.uint8)
    if kind == "progressive":
        data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    else:
        data = encode_image(img, kind)
    head = read_header(data)
    assert (head.format, head.width, head.height) == ("png" if kind == "png" else "jpeg", width, height)


def test_jpeg_segments_before_the_frame_header_are_skipped():
    data = encode_image(np.zeros((30, 40, 3), np.uint8), "jpeg")
    app1 = b"\xff\xe1" + (2 + 5000).to_bytes(2, "big") + b"\xff\xc0" * 2500  # SOF-like bytes inside APP1
    head = read_header(data[:2] + app1 + data[2:])
    assert (head.width, head.height) == (40, 30)


@pytest.mark.parametrize("data", [b"", b"BM\x00\x00", b"II*\x00" + b"\x00" * 64, b"\xff\xd8\xff\xd9",
                                  b"\xff\xd8\x00\x00\xff\xc0", b"\x89PNG\r\n\x1a\n\x00"])
def test_unreadable_headers_are_refused(data):
    with pytest.raises(ImageHeaderError):
        read_header(data)


def _refused(body: bytes, fmt: str = "msgpack") -> WindowValidationError:
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    with pytest.raises(WindowValidationError) as err:
        decode_window(body, fmt)
    assert time.perf_counter() - start < 1.0
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 100, grown_mb
    return err.value


@pytest.mark.parametrize("side", [15000, 30000, 60000])
def test_jpeg_bomb_is_refused_from_its_header(side):
    err = _refused(attacks.with_image(attacks.jpeg_declaring(side, side)))
    assert err.field == "frames[1].cameras[0].image"
    assert f"declares {side}x{side}" in err.message and "more than the limit" in err.message


def test_png_bomb_in_labels_is_refused_from_its_header():
    err = _refused(attacks.with_labels(attacks.png_declaring(15000, 15000, grey=True)))
    assert err.field == "frames[1].cameras[0].labels" and "more than the limit" in err.message


def test_labels_must_declare_their_image_size():
    err = _refused(attacks.with_labels(attacks.grey_png(32, 18)))
    assert err.field == "frames[1].cameras[0].labels" and "64x36" in err.message


def test_camera_count_is_checked_before_any_image_is_decoded():
    err = _refused(attacks.many_cameras(40))
    assert (err.field, err.message) == ("frames[1].cameras", "has 40 cameras, more than the limit 12")


def test_window_pixel_budget_is_checked_before_any_image_is_decoded():
    err = _refused(attacks.over_pixel_budget())
    assert err.field in ("frames", "frames[1].cameras") and "window's limit" in err.message


def test_encoding_must_match_the_bytes():
    png = encode_image(np.zeros((36, 64, 3), np.uint8), "png")
    err = _refused(attacks.with_image(png, "jpeg"))
    assert err.field == "frames[1].cameras[0].image" and "is a PNG" in err.message


def test_other_image_formats_are_not_handed_to_the_decoder():
    bmp = cv2.imencode(".bmp", np.zeros((36, 64, 3), np.uint8))[1].tobytes()
    err = _refused(attacks.with_image(bmp, "png"))
    assert "neither a JPEG nor a PNG" in err.message


def test_a_dataset_frame_is_held_to_the_same_limits():
    wire = frame_to_wire(make_window().frames[0])
    wire["cameras"][0]["image"] = {"encoding": "jpeg", "data": attacks.jpeg_declaring(60000, 60000)}
    with pytest.raises(WindowValidationError) as err:
        decode_frame(msgpack.packb(wire, use_bin_type=True), path="t/frames/000000.msgpack")
    assert err.value.field == "t/frames/000000.msgpack.cameras[0].image"


def test_validation_without_pixels_keeps_sizes_and_still_decodes_every_image():
    from gspr.data.codec import camera_with_encoded, encode_window

    window = make_window()
    for f in window.frames:
        f.cameras = [camera_with_encoded(c, "jpeg") for c in f.cameras]
    light = decode_window(encode_window(window), pixels=False)
    image = light.frames[0].cameras[0].image
    assert image.shape == (36, 64, 3) and image.strides == (0, 0, 0) and not image.flags.writeable
    with pytest.raises(WindowValidationError, match="could not be decoded as jpeg"):
        jpeg = encode_image(np.zeros((36, 64, 3), np.uint8), "jpeg")
        decode_window(attacks.with_image(jpeg[: len(jpeg) // 3] + b"\0" * 64), pixels=False)
