"""The KITTI odometry loader, on a sequence written in KITTI's exact layout from the real nuScenes frame.

velodyne/NNNNNN.bin holds the real sweep's x, y, z, intensity; image_2 is CAM_FRONT as PNG; calib.txt puts
camera 2 at t2 = (0.06, 0, 0) m from the rectified cam0 (as in KITTI), so P2 = K [I | t2] and
Tr = inv([I | t2]) @ lidar2cam. poses.txt holds cam0 poses chosen so that the Velodyne moves 1 m per frame
along its +y (the nuScenes LiDAR's forward axis).
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from gspr.data.loaders import detect_format, open_windows
from gspr.data.loaders.kitti import KittiSequence
from gspr.data.loaders.nuscenes_frame import load_frame
from tests.data.test_nuscenes_frame import EXPECTED_IN_IMAGE

T2 = np.array([0.06, 0.0, 0.0])


def _row(T: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in T[:3, :4].reshape(-1))


@pytest.fixture(scope="module")
def kitti_seq(tmp_path_factory, nuscenes_frame_dir):
    root = tmp_path_factory.mktemp("kitti") / "00"
    (root / "velodyne").mkdir(parents=True)
    (root / "image_2").mkdir()
    meta = json.loads((nuscenes_frame_dir / "frame.json").read_text())
    frame, _ = load_frame(nuscenes_frame_dir)
    cam = frame.cameras[0]
    lidar2cam = np.linalg.inv(cam.cam_to_ego) @ frame.lidar_to_ego
    cam0_to_cam2 = np.eye(4)
    cam0_to_cam2[:3, 3] = T2
    Tr = np.linalg.inv(cam0_to_cam2) @ lidar2cam
    P2 = np.hstack([cam.K, (cam.K @ T2)[:, None]])
    P0 = np.hstack([cam.K, np.zeros((3, 1))])
    (root / "calib.txt").write_text("".join(f"{k}: {_row(np.vstack([P, [0, 0, 0, 1]]))}\n"
                                            for k, P in (("P0", P0), ("P1", P0), ("P2", P2), ("P3", P2)))
                                    + f"Tr: {_row(Tr)}\n")
    poses = []
    for k in range(3):
        velo_pose = np.eye(4)
        velo_pose[1, 3] = float(k)
        poses.append(_row(velo_pose @ np.linalg.inv(Tr)))
        frame.lidar[:, :4].astype(np.float32).tofile(root / "velodyne" / f"{k:06d}.bin")
        cv2.imwrite(str(root / "image_2" / f"{k:06d}.png"), cv2.cvtColor(cam.image, cv2.COLOR_RGB2BGR))
    (root / "poses.txt").write_text("\n".join(poses) + "\n")
    assert meta["cameras"]["CAM_FRONT"]["file"] == "CAM_FRONT.jpg"
    return root


def test_detect_and_windows(kitti_seq):
    assert detect_format(kitti_seq) == "kitti"
    windows = list(open_windows(kitti_seq))
    assert len(windows) == 1
    w = windows[0].validate()
    np.testing.assert_allclose(w.frame_to_current(2)[:3, 3], [0, 1.0, 0], atol=1e-9)
    assert len(list(KittiSequence(kitti_seq).windows(size=1))) == 3


def test_calibration_reproduces_the_camera(kitti_seq, nuscenes_frame_dir):
    frame, _ = load_frame(nuscenes_frame_dir)
    seq = KittiSequence(kitti_seq)
    f = seq.load_frame(0)
    cam = f.cameras[0]
    np.testing.assert_allclose(f.lidar_to_ego[:3, 3], [0, 0, 1.73])  # the ego sits on the road below the sensor
    np.testing.assert_allclose(cam.cam_to_ego,
                               f.lidar_to_ego @ np.linalg.inv(frame.lidar_to_ego) @ frame.cameras[0].cam_to_ego,
                               atol=1e-9)
    pts = f.lidar_in_ego()
    T = np.linalg.inv(cam.cam_to_ego)
    pc = pts @ T[:3, :3].T + T[:3, 3]
    front = pc[:, 2] > 1e-3
    uv = pc[front, :2] / pc[front, 2:3] @ cam.K[:2, :2].T + cam.K[:2, 2]
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
    assert inside.sum() == EXPECTED_IN_IMAGE["CAM_FRONT"]
    assert cam.image.tobytes() == frame.cameras[0].image.tobytes()  # PNG is lossless


def test_bad_calib_is_rejected(tmp_path):
    (tmp_path / "velodyne").mkdir()
    (tmp_path / "calib.txt").write_text("P2: 1 2 3\n")
    with pytest.raises(ValueError, match="P2 must have 12 values"):
        KittiSequence(tmp_path)


def test_world_is_z_up(kitti_seq, tmp_path):
    """cam0 driving along its z (forward) in KITTI's y-down world: the ego moves along the ground, z stays up."""
    import shutil

    root = tmp_path / "seq"
    shutil.copytree(kitti_seq, root)
    (root / "poses.txt").write_text("".join(f"1 0 0 0 0 1 0 0 0 0 1 {k:.1f}\n" for k in range(3)))
    poses = np.stack([KittiSequence(root).load_frame(i).ego_pose for i in range(3)])
    np.testing.assert_allclose(poses[:, :3, 2], np.tile([0, 0, 1.0], (3, 1)), atol=0.03)  # ego z is world z (camera pitch ~1 deg)
    np.testing.assert_allclose(poses[1, :3, 3] - poses[0, :3, 3], [1.0, 0, 0], atol=1e-9)


def test_real_sequence_07_poses_lie_on_the_ground():
    """KITTI's sequence 07 ground truth (1,101 poses): after loading, the height varies by metres while the
    ground position spans the 200 m drive; read through the loader's calibration and world turn."""
    from tests.conftest import SHARED_DATA
    from gspr.data.loaders.calibration import read_pose_rows
    from gspr.data.loaders.kitti import CAM0_WORLD_TO_Z_UP, read_calib

    meta = SHARED_DATA / "kitti_odometry_meta"
    Tr = np.eye(4)
    Tr[:3, :4] = read_calib(meta / "calib" / "seq04-12_calib.txt")["Tr"].reshape(3, 4)
    poses = CAM0_WORLD_TO_Z_UP @ read_pose_rows(meta / "poses" / "07.txt") @ Tr
    spread = poses[:, :3, 3].max(axis=0) - poses[:, :3, 3].min(axis=0)
    assert spread[0] > 150 and spread[1] > 150 and spread[2] < 8, spread


@pytest.mark.parametrize("height", [0.2, 4.5, float("nan")])
def test_implausible_sensor_height_is_refused(kitti_seq, height):
    with pytest.raises(ValueError, match="sensor height"):
        KittiSequence(kitti_seq, sensor_height_m=height)


def test_bad_pose_line_is_named(kitti_seq, tmp_path):
    import shutil

    root = tmp_path / "seq"
    shutil.copytree(kitti_seq, root)
    lines = (root / "poses.txt").read_text().splitlines()
    lines[1] = " ".join(["2"] + lines[1].split()[1:])  # R no longer a rotation
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"poses.txt:2: not a rigid transform"):
        KittiSequence(root)
