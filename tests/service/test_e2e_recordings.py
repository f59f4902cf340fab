"""From the README's point of view: ``gspr serve``, ``gspr ingest`` of a real KITTI-layout and a real
nuScenes-layout recording, then a query with gspr.client. The descriptor the server computes for the query
matches ``gspr describe`` of the same window, and a window encoded by hand from docs/wire-format.md alone
(not with gspr.data.codec) gives the same descriptor too."""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
from typer.testing import CliRunner

from gspr.cli import app
from gspr.client import Client
from gspr.recording import open_recording
from tests.service.conftest import ADMIN_KEY, CLIENT_KEY, serve_process
from tests.service.recordings import SHARED, kitti_sequence

#: the cameras-free KITTI scans need the LiDAR-only pipeline; one server describes with one pipeline
PRESET = "lidar-only"
NUSCENES_FRAME = SHARED / "nuscenes_mini_frame"
COSINE = 0.9999


@pytest.fixture(scope="module")
def recordings():
    if not NUSCENES_FRAME.is_dir():
        pytest.skip(f"{NUSCENES_FRAME} is not available")
    root = Path(tempfile.mkdtemp(prefix="gspr-test-e2e-rec-"))
    yield root, kitti_sequence(root / "kitti-07")
    shutil.rmtree(root, ignore_errors=True)


def _cos(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(a @ b / np.linalg.norm(a) / np.linalg.norm(b))


def _describe(path: Path, tmp: Path, window_size: int, index: int = 0) -> np.ndarray:
    out = tmp / f"{path.name}-{index}.npy"
    r = CliRunner().invoke(app, ["describe", str(path), "--preset", PRESET, "--window-size", str(window_size),
                                 "--window", str(index), "--out", str(out)], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    return np.load(out)


def _nd(array: np.ndarray, dtype: str) -> dict:
    a = np.ascontiguousarray(array, dtype=dtype)
    return {"dtype": dtype, "shape": list(a.shape), "data": a.tobytes()}


def encode_from_the_doc(root: Path) -> bytes:
    """The nuScenes keyframe as a query window, following docs/wire-format.md ("From nuScenes") by hand."""
    meta = json.loads((root / "frame.json").read_text())
    lidar2ego = np.array(meta["lidar"]["lidar2ego"], dtype=np.float64)
    points = np.fromfile(root / meta["lidar"]["file"], dtype=np.float32).reshape(-1, 5)[:, :4]
    cameras = [{"name": name, "image": {"encoding": "jpeg", "data": (root / c["file"]).read_bytes()},
                "K": _nd(np.array(c["cam2img"]), "float64"),
                "cam_to_ego": _nd(lidar2ego @ np.linalg.inv(np.array(c["lidar2cam"])), "float64"), "labels": None}
               for name, c in meta["cameras"].items()]
    b = np.array([x["bbox_3d"] for x in meta["boxes"]], dtype=np.float64).reshape(-1, 7)
    speed = np.array([np.hypot(*x["velocity"]) for x in meta["boxes"]])
    boxes = {"frame": "lidar", "center": _nd(b[:, :3], "float64"), "size": _nd(b[:, 3:6], "float64"),
             "yaw": _nd(b[:, 6], "float64"), "label": [x["label"] for x in meta["boxes"]],
             "moving": _nd(speed > 0.5, "bool")}
    frame = {"timestamp": float(meta["timestamp"]), "lidar": _nd(points, "float32"),
             "lidar_to_ego": _nd(lidar2ego, "float64"), "ego_pose": _nd(np.eye(4), "float64"),
             "cameras": cameras, "boxes": boxes}
    window = {"version": 1, "window_id": "by-hand", "current": 0, "pose_kind": "relative", "meta": {},
              "frames": [frame]}
    return msgpack.packb(window, use_bin_type=True)


def _wait_described(client: Client, map_name: str, traversal: str, timeout: float = 300.0):
    deadline = time.monotonic() + timeout
    while (t := client.get_traversal(map_name, traversal)).pending or not t.expected_windows:
        assert time.monotonic() < deadline, t
        time.sleep(0.5)
    return t


def _ingest(url: str, path: Path, traversal: str, window_size: int):
    return CliRunner().invoke(app, ["ingest", "--server", url, "--api-key", ADMIN_KEY, "--map", "drives",
                                    "--traversal", traversal, "--window-size", str(window_size), str(path)],
                              env={"COLUMNS": "200"})


def test_ingest_real_recordings_and_query_them_like_describe(recordings, tmp_path):
    root, kitti = recordings
    with serve_process(root, GSPR_PIPELINE_PRESET=PRESET, GSPR_WORKERS="1") as server:
        for path, name, size in ((kitti, "kitti-07", 3), (NUSCENES_FRAME, "nuscenes-frame", 1)):
            r = _ingest(server.url, path, name, size)
            assert r.exit_code == 0, r.output
            assert "0 failed" in r.output and "window 0: job " in r.output, r.output
        with Client(server.url, ADMIN_KEY) as admin, Client(server.url, CLIENT_KEY) as client:
            m = admin.get_map("drives")
            assert m.places == 3 and m.model_id and m.model_id.startswith(f"{PRESET}-")
            assert client.ready()["checks"]["model"]["detail"].endswith(m.model_id)

            # the same KITTI drive read by the server itself (a traversal source under the dataset roots)
            admin.create_traversal("drives", "kitti-07-server", source={"path": str(kitti)})
            server_side = _wait_described(admin, "drives", "kitti-07-server")
            assert server_side.places == 2 and server_side.windows["failed"] == 0, server_side

            nus_track = open_recording(NUSCENES_FRAME).track()
            by_client = client.query("drives", nus_track.window(0, 1), k=3)
            by_doc = client.query("drives", encode_from_the_doc(NUSCENES_FRAME), k=3)
            kitti_query = client.query("drives", open_recording(kitti).track().window(0), k=3)
            every = list(client.places("drives", descriptors=True))
            stored = {p.window_id: p.descriptor for p in every if p.traversal != "kitti-07-server"}
            by_server = {p.window_id: p.descriptor for p in every if p.traversal == "kitti-07-server"}

    described = _describe(NUSCENES_FRAME, tmp_path, 1)
    assert _cos(by_client.descriptor, described) >= COSINE
    assert _cos(by_doc.descriptor, described) >= COSINE
    assert _cos(stored[nus_track.describe(0)[0]], described) >= COSINE  # the ingested place, too
    assert by_client.places[0].traversal == "nuscenes-frame" and by_doc.places[0].traversal == "nuscenes-frame"
    assert by_doc.places[0].score >= COSINE

    # the ingested KITTI window (global poses) as described locally; its query (poses relative to the current
    # frame) is the same geometry, but the shipped models' hash-seeded voxel sampling sees float-level
    # differences of the composed poses (cosine 0.985 here), so the query is checked by where it lands
    kitti_track = open_recording(kitti).track()
    assert _cos(stored[kitti_track.describe(kitti_track.centres(3)[0])[0]], _describe(kitti, tmp_path, 3)) >= COSINE
    assert kitti_query.places[0].window_index == 0
    assert kitti_query.places[0].traversal in ("kitti-07", "kitti-07-server")
    assert set(by_server) == {w for w in stored if w.startswith("kitti/")}
    for window_id, descriptor in by_server.items():  # uploaded or read on the server: the same descriptor
        assert _cos(descriptor, stored[window_id]) >= COSINE
