"""The devkit-layout nuScenes loader, on a fixture written in that exact layout from the real frame.

The fixture is one scene of three keyframes. Each uses the real LiDAR sweep and camera images; the ego pose of
keyframe k is the real one moved 2k m along the heading; each camera's ego pose is offset a further 0.3 m
(cameras fire at other times than the LiDAR); annotations are the real boxes placed in the global frame through
each keyframe's pose, with attributes chosen per box. Quaternions are written with scipy, independently of the
loader's own conversion.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gspr.data.loaders import detect_format, open_windows
from gspr.data.loaders.nuscenes import NuScenesLoader
from gspr.data.loaders.nuscenes_frame import load_frame

CAMERA_TIME_OFFSET_M = 0.3


def _quat(R: np.ndarray) -> list[float]:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return [float(w), float(x), float(y), float(z)]


def _pose_record(token: str, T: np.ndarray, ts: int) -> dict:
    return {"token": token, "timestamp": ts, "rotation": _quat(T[:3, :3]), "translation": T[:3, 3].tolist()}


def _attribute_for(label: str, moving: bool) -> str | None:
    if label in ("car", "truck", "bus", "construction_vehicle"):
        return "vehicle.moving" if moving else "vehicle.parked"
    if label == "pedestrian":
        return "pedestrian.moving" if moving else "pedestrian.standing"
    if label == "bicycle":
        return "cycle.with_rider" if moving else "cycle.without_rider"
    return None


CATEGORY = {"car": "vehicle.car", "truck": "vehicle.truck", "bus": "vehicle.bus.rigid",
            "construction_vehicle": "vehicle.construction", "pedestrian": "human.pedestrian.adult",
            "bicycle": "vehicle.bicycle", "barrier": "movable_object.barrier",
            "traffic_cone": "movable_object.trafficcone", "ignore": "movable_object.debris"}


def keyframe_pose(base: np.ndarray, k: int, extra: float = 0.0) -> np.ndarray:
    T = base.copy()
    T[:3, 3] += T[:3, 0] * (2.0 * k + extra)
    return T


@pytest.fixture(scope="module")
def devkit_root(tmp_path_factory, nuscenes_frame_dir) -> Path:
    root = tmp_path_factory.mktemp("nuscenes")
    meta = json.loads((nuscenes_frame_dir / "frame.json").read_text())
    frame, records = load_frame(nuscenes_frame_dir)
    base = np.array(meta["ego2global"])
    tables = {t: [] for t in ("scene", "sample", "sample_data", "calibrated_sensor", "sensor", "ego_pose",
                              "sample_annotation", "instance", "category", "attribute", "log")}
    tables["log"].append({"token": "log0", "location": "singapore-onenorth"})
    tables["category"] = [{"token": f"cat-{c}", "name": c} for c in sorted(set(CATEGORY.values()))]
    attrs = sorted({a for lab in CATEGORY for a in (_attribute_for(lab, True), _attribute_for(lab, False)) if a})
    tables["attribute"] = [{"token": f"attr-{a}", "name": a} for a in attrs]
    channels = ["LIDAR_TOP", *meta["cameras"]]
    for ch in channels:
        tables["sensor"].append({"token": f"sensor-{ch}", "channel": ch, "modality": "lidar" if ch == "LIDAR_TOP" else "camera"})
        if ch == "LIDAR_TOP":
            T, K = np.array(meta["lidar"]["lidar2ego"]), []
        else:
            T, K = np.array(meta["cameras"][ch]["cam2ego"]), meta["cameras"][ch]["cam2img"]
        tables["calibrated_sensor"].append({"token": f"cs-{ch}", "sensor_token": f"sensor-{ch}",
                                            "rotation": _quat(T[:3, :3]), "translation": T[:3, 3].tolist(),
                                            "camera_intrinsic": K})
        (root / "samples" / ch).mkdir(parents=True)
    for i, (rec, moving) in enumerate(zip(records, frame.boxes.moving)):
        tables["instance"].append({"token": f"inst{i}", "category_token": f"cat-{CATEGORY[rec['label']]}"})
    n = 3
    for k in range(n):
        tok, ts = f"sample{k}", 1_532_402_927_000_000 + 500_000 * k
        tables["sample"].append({"token": tok, "timestamp": ts, "scene_token": "scene0",
                                 "prev": f"sample{k - 1}" if k else "", "next": f"sample{k + 1}" if k < n - 1 else ""})
        ego = keyframe_pose(base, k)
        for ch in channels:
            src = nuscenes_frame_dir / (meta["lidar"]["file"] if ch == "LIDAR_TOP" else meta["cameras"][ch]["file"])
            fname = f"samples/{ch}/{tok}__{ch}{''.join(src.suffixes)}"
            shutil.copy(src, root / fname)
            pose = ego if ch == "LIDAR_TOP" else keyframe_pose(base, k, CAMERA_TIME_OFFSET_M)
            tables["ego_pose"].append(_pose_record(f"ep-{tok}-{ch}", pose, ts))
            tables["sample_data"].append({"token": f"sd-{tok}-{ch}", "sample_token": tok, "ego_pose_token": f"ep-{tok}-{ch}",
                                          "calibrated_sensor_token": f"cs-{ch}", "filename": fname, "is_key_frame": True,
                                          "timestamp": ts})
        for i, rec in enumerate(records):
            c_ego = frame.boxes.center[i]
            R_ego = Rotation.from_euler("z", frame.boxes.yaw[i]).as_matrix()
            l, w, h = frame.boxes.size[i]
            attr = _attribute_for(rec["label"], bool(frame.boxes.moving[i]))
            tables["sample_annotation"].append({
                "token": f"ann-{tok}-{i:03d}", "sample_token": tok, "instance_token": f"inst{i}",
                "attribute_tokens": [f"attr-{attr}"] if attr else [],
                "translation": (ego[:3, :3] @ c_ego + ego[:3, 3]).tolist(), "size": [w, l, h],
                "rotation": _quat(ego[:3, :3] @ R_ego), "num_lidar_pts": rec["num_lidar_pts"]})
    tables["scene"].append({"token": "scene0", "name": "scene-0061", "log_token": "log0",
                            "first_sample_token": "sample0", "last_sample_token": f"sample{n - 1}", "nbr_samples": n})
    (root / "v1.0-mini").mkdir()
    for name, rows in tables.items():
        (root / "v1.0-mini" / f"{name}.json").write_text(json.dumps(rows))
    (root / "sweeps" / "LIDAR_TOP").mkdir(parents=True)
    return root


def test_detects_and_windows_the_scene(devkit_root):
    assert detect_format(devkit_root) == "nuscenes"
    windows = list(open_windows(devkit_root, size=3))
    assert len(windows) == 1  # only the middle keyframe has both neighbours
    w = windows[0].validate()
    assert w.current == 1 and w.meta["scene"] == "scene-0061" and w.meta["location"] == "singapore-onenorth"
    assert [len(f.cameras) for f in w.frames] == [6, 6, 6]
    # frames are 2 m apart along the heading
    np.testing.assert_allclose(w.frame_to_current(0)[:3, 3], [-2.0, 0, 0], atol=1e-6)
    assert len(list(open_windows(devkit_root, size=1))) == 3


def test_frame_matches_the_real_frame(devkit_root, nuscenes_frame_dir):
    real, _ = load_frame(nuscenes_frame_dir)
    f = NuScenesLoader(devkit_root).load_frame("sample1")
    assert f.lidar.tobytes() == real.lidar.tobytes()
    np.testing.assert_allclose(f.lidar_to_ego, real.lidar_to_ego, atol=1e-6)
    np.testing.assert_allclose(f.boxes.corners(), real.boxes.corners(), atol=1e-5)
    assert f.boxes.label[0].startswith(("human", "vehicle", "movable_object"))


def test_moving_from_attributes(devkit_root, nuscenes_frame_dir):
    real, records = load_frame(nuscenes_frame_dir)
    f = NuScenesLoader(devkit_root).load_frame("sample0")
    for i, rec in enumerate(records):
        objectlike = _attribute_for(rec["label"], True) is not None
        assert f.boxes.moving[i] == (objectlike and bool(real.boxes.moving[i])), rec["label"]


def test_cameras_are_motion_compensated(devkit_root, nuscenes_frame_dir):
    """A global point projects to the same pixel through the devkit chain (global -> camera-time ego -> camera)
    and through our frame (global -> LiDAR-time ego -> inv(cam_to_ego))."""
    meta = json.loads((nuscenes_frame_dir / "frame.json").read_text())
    base = np.array(meta["ego2global"])
    f = NuScenesLoader(devkit_root).load_frame("sample2")
    p_global = keyframe_pose(base, 2) @ np.array([12.0, 1.0, 1.5, 1.0])
    cam = f.cameras[0]
    devkit = np.linalg.inv(np.array(meta["cameras"][cam.name]["cam2ego"])) @ np.linalg.inv(
        keyframe_pose(base, 2, CAMERA_TIME_OFFSET_M)) @ p_global
    ours = np.linalg.inv(cam.cam_to_ego) @ np.linalg.inv(f.ego_pose) @ p_global
    np.testing.assert_allclose(ours, devkit, atol=1e-6)
    # and the compensation is real: without it the point lands 0.3 m off
    naive = np.linalg.inv(np.array(meta["cameras"][cam.name]["cam2ego"])) @ np.linalg.inv(f.ego_pose) @ p_global
    assert np.linalg.norm(naive[:3] - devkit[:3]) == pytest.approx(CAMERA_TIME_OFFSET_M, abs=1e-3)
