"""Hostile payloads of the hardening attack (issue 20), shared by the regression tests and bench/attack.py.

Each builder returns bytes a client could send: images whose headers declare far more pixels than their bytes
hold, windows with too many cameras, JSON nested past any parser's stack, and the like.
"""

from __future__ import annotations

import json
import zlib

import msgpack
import numpy as np

from gspr.data.codec import encode_image, encode_labels, window_to_wire
from tests.factories import make_window


def jpeg_declaring(width: int, height: int) -> bytes:
    """A valid 8x8 JPEG whose frame header is rewritten to declare ``width`` x ``height`` (about 600 bytes)."""
    data = bytearray(encode_image(np.zeros((8, 8, 3), np.uint8), "jpeg"))
    i = 2
    while data[i + 1] not in (0xC0, 0xC2):
        i += 2 + int.from_bytes(data[i + 2:i + 4], "big")
    data[i + 5:i + 7] = height.to_bytes(2, "big")
    data[i + 7:i + 9] = width.to_bytes(2, "big")
    return bytes(data)


def png_declaring(width: int, height: int, grey: bool = False) -> bytes:
    """A PNG of ``width`` x ``height`` zeros, deflated: a 15000^2 one is a few hundred KB."""
    colour, channels = (0, 1) if grey else (2, 3)
    ihdr = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, colour, 0, 0, 0])
    raw = zlib.compressobj(9)
    row = b"\x00" * (1 + width * channels)
    body = b"".join(raw.compress(row) for _ in range(height)) + raw.flush()

    def chunk(kind: bytes, payload: bytes) -> bytes:
        return (len(payload).to_bytes(4, "big") + kind + payload
                + zlib.crc32(kind + payload).to_bytes(4, "big"))

    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", body) + chunk(b"IEND", b"")


def query_wire() -> dict:
    return window_to_wire(make_window().as_query())


def pack(wire) -> bytes:
    return msgpack.packb(wire, use_bin_type=True)


def with_image(data: bytes, encoding: str = "jpeg", frame: int = 1) -> bytes:
    wire = query_wire()
    wire["frames"][frame]["cameras"][0]["image"] = {"encoding": encoding, "data": data}
    return pack(wire)


def with_labels(data: bytes) -> bytes:
    wire = query_wire()
    wire["frames"][1]["cameras"][0]["labels"] = {"encoding": "png", "data": data}
    return pack(wire)


def many_cameras(n: int = 40, width: int = 4096, height: int = 3072) -> bytes:
    """``n`` cameras of a ``width`` x ``height`` black PNG in one frame (the PNG is small, its pixels are not)."""
    wire = query_wire()
    cam = wire["frames"][1]["cameras"][0]
    png = png_declaring(width, height)
    wire["frames"][1]["cameras"] = [{**cam, "name": f"CAM_{i}", "image": {"encoding": "png", "data": png}, "labels": None}
                                    for i in range(n)]
    return pack(wire)


def over_pixel_budget(frames: int = 3, cameras: int = 12, width: int = 1600, height: int = 1200) -> bytes:
    """Every camera of every frame under the per-image limit, the window over its total pixel budget."""
    wire = window_to_wire(make_window(n_frames=frames).as_query())
    jpeg = jpeg_declaring(width, height)
    for f in wire["frames"]:
        cam = f["cameras"][0]
        f["cameras"] = [{**cam, "name": f"CAM_{i}", "image": {"encoding": "jpeg", "data": jpeg}, "labels": None}
                        for i in range(cameras)]
    return pack(wire)


def nested_json(depth: int = 100_000) -> bytes:
    return b"[" * depth + b"]" * depth


def nested_json_object(depth: int = 100_000) -> bytes:
    return b'{"a":' * depth + b"1" + b"}" * depth


def unknown_key_window(n: int = 1000) -> bytes:
    """A window with an extra top-level key holding ``n`` empty arrays (one byte each), in arrays of 1000: the
    msgpack bytes are written directly (building 8M lists here would cost this process 600 MB)."""
    wire = query_wire()
    out = bytearray(bytes([0x80 | (len(wire) + 1)]))  # fixmap header (fewer than 16 keys)
    for k, v in wire.items():
        out += pack(k) + pack(v)
    out += pack("padding")
    chunks, rest = divmod(n, 1000)
    out += b"\xdd" + (chunks + bool(rest)).to_bytes(4, "big")  # array 32
    out += (b"\xdc\x03\xe8" + b"\x90" * 1000) * chunks
    if rest:
        out += b"\xdc" + rest.to_bytes(2, "big") + b"\x90" * rest
    return bytes(out)


def large_json(size: int, key: str = "name") -> bytes:
    """A JSON object of about ``size`` bytes: one long string field."""
    return json.dumps({key: "x" * size}).encode()


def bmp() -> bytes:
    import cv2

    return cv2.imencode(".bmp", np.zeros((36, 64, 3), np.uint8))[1].tobytes()


def grey_png(width: int, height: int) -> bytes:
    return encode_labels(np.zeros((height, width), np.uint8))


def raw_request(url: str, method: str, path: str, headers: dict[str, str], body_len: int, sent: int = 65536,
                timeout: float = 10.0) -> tuple[int, float]:
    """Send the headers of a request declaring a ``body_len``-byte body and the first ``sent`` bytes of it, then
    wait for the answer: (status, seconds from the end of the headers to the status line). A server that reads
    the body before answering makes this wait for a body that never comes (``timeout``: status 0)."""
    import socket
    import time
    from urllib.parse import urlparse

    u = urlparse(url)
    head = "".join(f"{k}: {v}\r\n" for k, v in {**headers, "Content-Length": str(body_len), "Host": u.netloc}.items())
    with socket.create_connection((u.hostname, u.port), timeout=timeout) as sock:
        sock.sendall(f"{method} {path} HTTP/1.1\r\n{head}\r\n".encode())
        start = time.perf_counter()
        try:
            sock.sendall(b"\0" * min(sent, body_len))
        except OSError:  # the server answered and closed already
            pass
        try:
            line = sock.recv(64)
        except (socket.timeout, OSError):
            return 0, time.perf_counter() - start
        took = time.perf_counter() - start
    parts = line.split(b" ")
    return (int(parts[1]) if len(parts) > 1 and parts[1].isdigit() else 0), took


def ingest_batch(n: int = 40, cameras: int = 3, width: int = 1600, height: int = 900) -> bytes:
    """``n`` global-pose windows of three frames, each frame with ``cameras`` smooth ``width`` x ``height`` JPEGs
    (small to send, seconds to decode all together): an admin batch upload."""
    from gspr.data.codec import camera_with_encoded
    from gspr.data.window import Camera

    ramp = np.linspace(0, 255, width, dtype=np.float32)[None, :, None]
    rows = np.linspace(0, 255, height, dtype=np.float32)[:, None, None]
    image = ((ramp + rows) / 2).astype(np.uint8).repeat(3, axis=2)
    windows = []
    for i in range(n):
        w = make_window(seed=i, width=width, height=height, labels=False)
        for f in w.frames:
            cam = f.cameras[0]
            f.cameras = [camera_with_encoded(Camera(f"CAM_{j}", image, cam.K, cam.cam_to_ego), "jpeg", 80)
                         for j in range(cameras)]
        windows.append(window_to_wire(w))
    return pack(windows)
