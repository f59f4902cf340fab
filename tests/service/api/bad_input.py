"""The bad-input catalogue: hostile requests, the 4xx each must get, and the table in docs/bad-input.md.

One case list feeds both the test (tests/service/api/test_bad_input.py asserts every outcome and that the
committed table is what the cases produce now) and the table. Regenerate the table after changing a case or
an error message:

    PYTHONPATH=. python -m tests.service.api.bad_input        # writes docs/bad-input.md
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import msgpack
import numpy as np

from gspr.data.codec import encode_image, encode_window, window_to_wire
from tests.factories import make_window
from tests.service.api import attacks
from tests.service.conftest import ADMIN, CLIENT, MSGPACK, make_settings, running_client

DOC_PATH = Path(__file__).resolve().parents[3] / "docs" / "bad-input.md"
MAP = "bad"
#: the catalogue's server accepts bodies up to this size: large enough for the 100k-box window (~6 MB), so
#: that it reaches the box limit instead of the body limit.
MAX_BODY_BYTES = 16 * 1024 * 1024
#: the declared size of the oversized body (2 GiB); none of it is sent.
DECLARED_BYTES = 2 * 1024**3


@dataclass(frozen=True)
class Request:
    method: str
    url: str
    headers: dict[str, str]
    content: bytes = b""


@dataclass(frozen=True)
class Case:
    name: str
    what: str  # the input, in words, for the table
    build: Callable[[], Request]
    status: int
    field: str | None
    message: str  # a fragment the error message must contain


@dataclass(frozen=True)
class Outcome:
    status: int
    field: str | None
    message: str


def _query(wire_or_bytes: dict | bytes, headers: dict[str, str] = CLIENT, map_name: str = MAP) -> Request:
    body = wire_or_bytes if isinstance(wire_or_bytes, bytes) else msgpack.packb(wire_or_bytes, use_bin_type=True)
    return Request("POST", f"/v1/maps/{map_name}/queries", {**headers, "content-type": MSGPACK}, body)


def _wire() -> dict:
    return window_to_wire(make_window().as_query())


def _nd(a: np.ndarray) -> dict:
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": a.tobytes()}


def _edit(edit: Callable[[dict], object]) -> Callable[[], Request]:
    def build() -> Request:
        wire = _wire()
        edit(wire)
        return _query(wire)
    return build


def _truncated() -> Request:
    data = encode_window(make_window().as_query())
    return _query(data[: len(data) // 2])


def _many_boxes(wire: dict, n: int = 100_000) -> None:
    wire["frames"][0]["boxes"] = {"frame": "ego", "center": _nd(np.zeros((n, 3))), "size": _nd(np.ones((n, 3))),
                                  "yaw": _nd(np.zeros(n)), "label": ["vehicle.car"] * n,
                                  "moving": _nd(np.zeros(n, bool))}


def _declared_2gb() -> Request:
    return Request("POST", f"/v1/maps/{MAP}/queries",
                   {**CLIENT, "content-type": MSGPACK, "content-length": str(DECLARED_BYTES)}, b"")


def _corrupt_jpeg(wire: dict) -> None:
    jpeg = encode_image(np.zeros((36, 64, 3), np.uint8), "jpeg")
    wire["frames"][1]["cameras"][0]["image"] = {"encoding": "jpeg", "data": jpeg[: len(jpeg) // 3] + b"\x00" * 64}


CASES: list[Case] = [
    Case("truncated msgpack", "a valid window's msgpack cut in half", _truncated, 422, "body", "not valid msgpack"),
    Case("not msgpack", "random bytes sent as `application/msgpack`",
         lambda: _query(bytes(np.random.default_rng(0).integers(0, 256, 64, dtype=np.uint8))), 422, "body", "msgpack"),
    Case("wrong dtype", "LiDAR points as float64", _edit(lambda w: w["frames"][0].update(
        lidar=_nd(np.zeros((10, 4), np.float64)))), 422, "frames[0].lidar", "expected dtype float32"),
    Case("unknown dtype", "an array of `complex128`", _edit(lambda w: w["frames"][0]["lidar"].update(
        dtype="complex128")), 422, "frames[0].lidar.dtype", "unsupported dtype"),
    Case("dtype not a string", "`dtype` a list", _edit(lambda w: w["frames"][0]["lidar"].update(
        dtype=["float32"])), 422, "frames[0].lidar.dtype", "unsupported dtype"),
    Case("wrong shape", "LiDAR points (N, 3) instead of (N, 4+)", _edit(lambda w: w["frames"][0].update(
        lidar=_nd(np.zeros((10, 3), np.float32)))), 422, "frames[0].lidar", "(N, 4+)"),
    Case("shape and bytes disagree", "shape [7, 4] over 200 points' bytes", _edit(lambda w: w["frames"][1]["lidar"]
         .update(shape=[7, 4])), 422, "frames[1].lidar.data", "bytes"),
    Case("overflowing shape", "shape [2^40, 2^40] (wraps round in int64)", _edit(lambda w: w["frames"][1]["lidar"]
         .update(shape=[2**40, 2**40])), 422, "frames[1].lidar.shape", "too large"),
    Case("pose shape", "a 3x3 `lidar_to_ego`", _edit(lambda w: w["frames"][0].update(lidar_to_ego=_nd(np.eye(3)))),
         422, "frames[0].lidar_to_ego", "(4, 4)"),
    Case("NaN pose", "an `ego_pose` of NaNs", _edit(lambda w: w["frames"][2].update(
        ego_pose=_nd(np.full((4, 4), np.nan)))), 422, "frames[2].ego_pose", "NaN"),
    Case("NaN points", "LiDAR points with NaN coordinates", _edit(lambda w: w["frames"][0].update(
        lidar=_nd(np.full((5, 4), np.nan, np.float32)))), 422, "frames[0].lidar", "NaN"),
    Case("corrupt JPEG", "a JPEG cut to a third and padded with zeros", _edit(_corrupt_jpeg), 422,
         "frames[1].cameras[0].image", "could not be decoded as jpeg"),
    Case("0 LiDAR points", "the current frame's point cloud empty", _edit(lambda w: w["frames"][1].update(
        lidar=_nd(np.zeros((0, 4), np.float32)))), 422, "frames[1].lidar", "has no points"),
    Case("100k boxes", "100,000 boxes in one frame (limit 10,000)", _edit(_many_boxes), 422, "frames[0].boxes",
         "more than the limit"),
    Case("huge timestamp", "a JSON timestamp of 10^400", lambda: Request(
        "POST", f"/v1/maps/{MAP}/queries", {**CLIENT, "content-type": "application/json"},
        _json_with_timestamp("1" + "0" * 400)), 422, "frames[0].timestamp", "finite"),
    Case("JSON not UTF-8", "a JSON body of non-UTF-8 bytes (creating a map)", lambda: Request(
        "POST", "/v1/admin/maps", {**ADMIN, "content-type": "application/json"}, b'{"name": "\xff\xfe"}'), 422,
         "body", "not valid JSON"),
    Case("2 GB declared body", "`Content-Length: 2147483648`, nothing sent", _declared_2gb, 413, "body",
         f"exceeds the limit of {MAX_BODY_BYTES} bytes"),
    Case("unknown map", "a query to a map that does not exist", lambda: _query(_wire(), map_name="no-such-map"),
         404, "map", "no-such-map"),
    Case("bad map name", "a map name with a space", lambda: _query(_wire(), map_name="bad%20name"), 422, "path.map",
         "pattern"),
    Case("missing key", "no `X-API-Key`", lambda: _query(_wire(), headers={}), 401, "X-API-Key", "required"),
    Case("wrong key", "an unknown `X-API-Key`", lambda: _query(_wire(), headers={"X-API-Key": "guess"}), 401,
         "X-API-Key", "unknown"),
    Case("client key on admin route", "a client key creating a map", lambda: Request(
        "POST", "/v1/admin/maps", {**CLIENT, "content-type": "application/json"}, b'{"name": "x"}'), 403, "X-API-Key",
         "admin"),
    Case("wrong content type", "a window as `text/plain`", lambda: Request(
        "POST", f"/v1/maps/{MAP}/queries", {**CLIENT, "content-type": "text/plain"}, b"x"), 415, "Content-Type",
         "application/msgpack"),
    Case("JPEG bomb", "a JPEG of 631 bytes whose header declares 30000 x 30000", lambda: _query(
        attacks.with_image(attacks.jpeg_declaring(30000, 30000))), 422, "frames[1].cameras[0].image",
         "declares 30000x30000 = 900000000 pixels, more than the limit"),
    Case("JPEG bomb past OpenCV's limit", "a JPEG whose header declares 60000 x 60000", lambda: _query(
        attacks.with_image(attacks.jpeg_declaring(60000, 60000))), 422, "frames[1].cameras[0].image",
         "more than the limit"),
    Case("PNG bomb in labels", "a 15000 x 15000 label PNG (deflated zeros)", lambda: _query(
        attacks.with_labels(attacks.png_declaring(15000, 15000, grey=True))), 422, "frames[1].cameras[0].labels",
         "more than the limit"),
    Case("40 cameras", "40 cameras of a 4096 x 3072 PNG in one frame", lambda: _query(attacks.many_cameras(40)),
         422, "frames[1].cameras", "has 40 cameras, more than the limit 12"),
    Case("window pixel budget", "3 frames of 12 cameras at 1600 x 1200 (each under the image limit)",
         lambda: _query(attacks.over_pixel_budget()), 422, "frames", "window's limit"),
    Case("image not JPEG or PNG", "a BMP sent as `png`", lambda: _query(attacks.with_image(attacks.bmp(), "png")),
         422, "frames[1].cameras[0].image", "neither a JPEG nor a PNG"),
    Case("JSON nested 100,000 deep", "`[[[...]]]` 100,000 deep as a JSON window", lambda: Request(
        "POST", f"/v1/maps/{MAP}/queries", {**CLIENT, "content-type": "application/json"}, attacks.nested_json()),
         422, "body", "nested too deeply"),
    Case("JSON nested deep (one window)", "a JSON object 100,000 deep to `PUT .../windows/0`", lambda: Request(
        "PUT", f"/v1/admin/maps/{MAP}/traversals/db/windows/0", {**ADMIN, "content-type": "application/json"},
        attacks.nested_json_object()), 422, "body", "nested too deeply"),
    Case("JSON nested deep (batch)", "`[[[...]]]` 100,000 deep to `POST .../windows`", lambda: Request(
        "POST", f"/v1/admin/maps/{MAP}/traversals/db/windows", {**ADMIN, "content-type": "application/json"},
        attacks.nested_json()), 422, "body", "nested too deeply"),
    Case("2M empty arrays", "a window with an extra key holding 2M empty msgpack arrays (2 MB)", lambda: _query(
        attacks.unknown_key_window(2_000_000)), 422, "body", "more than 1000000 values"),
    Case("unknown window key", "a window with an extra top-level key", lambda: _query(attacks.unknown_key_window(3)),
         422, "padding", "is not a window field"),
    Case("place id past int64", "`GET .../places/9223372036854775808`", lambda: Request(
        "GET", f"/v1/maps/{MAP}/places/{2**63}", CLIENT), 422, "path.place_id", "less than or equal"),
    Case("page start past int64", "`GET .../places?start=2^63`", lambda: Request(
        "GET", f"/v1/maps/{MAP}/places?start={2**63}", CLIENT), 422, "query.start", "less than or equal"),
    Case("batch start past int64", "`POST .../windows?start=2^63`", lambda: Request(
        "POST", f"/v1/admin/maps/{MAP}/traversals/db/windows?start={2**63}", {**ADMIN, "content-type": MSGPACK},
        msgpack.packb([])), 422, "query.start", "less than or equal"),
    Case("window index past int64", "a described place with `window_index` 2^63", lambda: Request(
        "POST", f"/v1/admin/maps/{MAP}/traversals/db/places", {**ADMIN, "content-type": "application/json"},
        json.dumps({"places": [{"window_index": 2**63, "timestamp": 0, "pose": [1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0,
                                                                              1.0, 0, 0, 0, 0, 1.0],
                                "descriptor": [1.0] * 8}]}).encode()), 422, "body.places.0.window_index",
         "less than or equal"),
    Case("large JSON document", "a 3 MB JSON body creating a map (JSON documents are limited to 2 MiB)",
         lambda: Request("POST", "/v1/admin/maps", {**ADMIN, "content-type": "application/json"},
                         attacks.large_json(3 * 2**20)), 413, "body", "exceeds the limit of 2097152 bytes"),
    Case("unauthenticated body", "a 12 MB window without `X-API-Key` (refused before it is read)",
         lambda: _query(b"\0" * (12 * 2**20), headers={}), 401, "X-API-Key", "required"),
    Case("NUL byte in a dataset path", "`source.path` holding a NUL byte", lambda: _traversal(
        "nul", "/data/ds\u0000x"), 422, "body.source.path", "pattern"),
    Case("dataset path through /proc", "`source.path` `/proc/self/cwd` (no resolved path in the answer)",
         lambda: _traversal("proc", "/proc/self/cwd"), 422, "source.path", "'/proc/self/cwd' is outside the dataset roots"),
    Case("dataset.json a list", "a dataset whose `dataset.json` is a JSON list", lambda: _traversal(
        "list", str(_DATASETS["list"])), 422, "source.path", "dataset.json: expected a JSON object, got list"),
    Case("index.csv a directory", "a dataset whose `t/index.csv` is a directory", lambda: _traversal(
        "dir", str(_DATASETS["dir"])), 422, "source.path", "t/index.csv: cannot be read (Is a directory)"),
    Case("index.csv naming /etc/passwd", "a frame file outside the traversal (`/etc/passwd`)", lambda: _traversal(
        "passwd", str(_DATASETS["passwd"])), 422, "source.path", "t/index.csv line 2: file '/etc/passwd' must be"),
    Case("K of 1e308", "a focal length of 1e308 (overflowed in the pipeline before)", _edit(lambda w: w["frames"][1][
        "cameras"][0].update(K=_nd(np.array([[1e308, 0, 32], [0, 1e308, 18], [0, 0, 1.0]])))), 422,
         "frames[1].cameras[0].K", "beyond the limit"),
    Case("relative poses in an ingest", "a query window uploaded to a database traversal", lambda: Request(
        "PUT", f"/v1/admin/maps/{MAP}/traversals/db/windows/0", {**ADMIN, "content-type": MSGPACK},
        encode_window(make_window().as_query())), 422, "body.pose_kind", "global"),
]


def _json_with_timestamp(literal: str) -> bytes:
    import json

    wire = window_to_wire(make_window().as_query(), binary=False)
    wire["frames"][0]["timestamp"] = 0.25
    return json.dumps(wire).replace('"timestamp": 0.25', f'"timestamp": {literal}', 1).encode()


#: server-side datasets broken in one way each, written by ``collect`` under the server's dataset root.
_DATASETS: dict[str, Path] = {}


def _traversal(name: str, path: str) -> Request:
    return Request("POST", f"/v1/admin/maps/{MAP}/traversals", {**ADMIN, "content-type": "application/json"},
                   json.dumps({"name": name, "source": {"path": path, "traversal": "t"}}).encode())


def write_bad_datasets(root: Path) -> dict[str, Path]:
    import json

    manifest = {"format": "gspr-dataset", "version": 1, "name": "bad", "meta": {},
                "traversals": [{"name": "t", "frames": 1, "meta": {}}]}
    out = {name: root / f"bad-{name}" for name in ("list", "dir", "passwd")}
    for path in out.values():
        (path / "t").mkdir(parents=True, exist_ok=True)
        (path / "dataset.json").write_text(json.dumps(manifest))
    (out["list"] / "dataset.json").write_text("[1, 2]")
    (out["dir"] / "t" / "index.csv").mkdir(exist_ok=True)
    pose = " ".join(["1.0", "0", "0", "0", "0", "1.0", "0", "0", "0", "0", "1.0", "0", "0", "0", "0", "1.0"])
    (out["passwd"] / "t" / "index.csv").write_text(f"frame,timestamp,file,pose,gt_pose\n0,0.0,/etc/passwd,{pose},{pose}\n")
    return out


def prepare(client) -> None:
    """The map and traversal the cases address."""
    assert client.post("/v1/admin/maps", json={"name": MAP, "descriptor_dim": 8}, headers=ADMIN).status_code == 201
    r = client.post(f"/v1/admin/maps/{MAP}/traversals", json={"name": "db"}, headers=ADMIN)
    assert r.status_code == 201, r.text


def run_case(client, case: Case) -> Outcome:
    req = case.build()
    r = client.request(req.method, req.url, headers=req.headers, content=req.content)
    error = (r.json().get("error") or {}) if r.headers.get("content-type", "").startswith("application/json") else {}
    return Outcome(r.status_code, error.get("field"), str(error.get("message", r.text)))


def render(outcomes: dict[str, Outcome]) -> str:
    lines = [
        "# Bad input: what the service answers",
        "",
        "Generated by `PYTHONPATH=. python -m tests.service.api.bad_input` from the case list that",
        "`tests/service/api/test_bad_input.py` asserts (that test fails when this file is stale). Every error body is",
        '`{"error": {"field": ..., "message": ...}}`; window requests go to `POST /v1/maps/{map}/queries` unless the',
        f"input says otherwise, on a server with a {MAX_BODY_BYTES // 2**20} MiB body limit.",
        "",
        "| case | input | status | field | message |",
        "| --- | --- | --- | --- | --- |",
    ]
    for case in CASES:
        o = outcomes[case.name]
        message = o.message.replace("|", "\\|").replace("\n", " ")
        lines.append(f"| {case.name} | {case.what} | {o.status} | `{o.field}` | {message} |")
    return "\n".join(lines) + "\n"


def settings(root: Path):
    return make_settings(root, max_body_bytes=MAX_BODY_BYTES)


def collect(root: Path) -> dict[str, Outcome]:
    from tests.service.jobs.work_functions import range_histogram

    _DATASETS.update(write_bad_datasets(root))
    with running_client(settings(root), range_histogram) as client:
        prepare(client)
        return {case.name: run_case(client, case) for case in CASES}


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="gspr-bad-input-") as root:
        DOC_PATH.write_text(render(collect(Path(root))))
    print(f"wrote {DOC_PATH}")


if __name__ == "__main__":
    main()
