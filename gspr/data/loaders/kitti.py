"""A KITTI odometry sequence:

    SEQ/velodyne/NNNNNN.bin   float32 N x 4 (x, y, z, reflectance) in the Velodyne frame
    SEQ/image_2/NNNNNN.png    left colour camera (rectified)
    SEQ/calib.txt             P0..P3 (3 x 4 projections in the rectified cam0 frame), Tr (Velodyne -> cam0, 3 x 4)
    SEQ/poses.txt             optional, one 3 x 4 row-major cam0 -> world pose per frame (ground truth)
    SEQ/times.txt             optional, seconds per frame

Frames come out in the canonical ego frame (``gspr.data.window``): the ego sits on the road below the Velodyne,
``sensor_height_m`` under it (KITTI's rig: 1.73 m), so ``lidar_to_ego`` is a lift by that height (the Velodyne's
axes are already x forward, y left, z up). KITTI's world is the first cam0 frame (x right, y down, z forward);
poses are turned into a z-up world (x = cam0 z, y = -cam0 x, z = -cam0 y) so that ``ego_pose[:2, 3]`` is the
position on the ground, as for every other source: ``ego_pose = W @ pose_cam0 @ Tr @ inv(lidar_to_ego)``.
Camera 2 sits at ``t2 = K^-1 P2[:, 3]`` in the rectified cam0 frame, giving
``cam_to_ego = lidar_to_ego @ Tr^-1 @ [I | -t2]``. KITTI odometry has no object boxes.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from gspr.data.codec import decode_image
from gspr.data.loaders.calibration import CalibrationError, check_sensor_height, height_transform, read_pose_rows
from gspr.data.window import Boxes, Camera, Frame, SensorWindow
from gspr.data.windowing import iter_windows

#: KITTI odometry runs at 10 Hz; used when times.txt is absent.
FRAME_PERIOD_S = 0.1
CAMERA_NAME = "image_2"
#: the Velodyne HDL-64E's height above the road on KITTI's recording car
KITTI_SENSOR_HEIGHT_M = 1.73
#: KITTI's cam0 world (x right, y down, z forward) -> a z-up world (x forward, y left, z up)
CAM0_WORLD_TO_Z_UP = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _rows_to_T(values: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :4] = np.asarray(values, dtype=np.float64).reshape(3, 4)
    return T


def read_calib(path: Path) -> dict[str, np.ndarray]:
    out = {}
    for line in path.read_text().splitlines():
        if ":" not in line:
            continue
        key, vals = line.split(":", 1)
        out[key.strip()] = np.array([float(v) for v in vals.split()], dtype=np.float64)
    for key in ("P2", "Tr"):
        if key not in out or out[key].size != 12:
            raise CalibrationError(f"{path}: {key} must have 12 values")
    return out


class KittiSequence:
    def __init__(self, root: Path | str, sensor_height_m: float = KITTI_SENSOR_HEIGHT_M):
        self.root = Path(root)
        self.lidar_to_ego = height_transform(check_sensor_height(sensor_height_m, "sensor_height_m"))
        calib = read_calib(self.root / "calib.txt")
        P2 = calib["P2"].reshape(3, 4)
        self.K = P2[:, :3].copy()
        t2 = np.linalg.solve(self.K, P2[:, 3])
        self.velo_to_cam0 = _rows_to_T(calib["Tr"])
        cam0_to_cam2 = np.eye(4)
        cam0_to_cam2[:3, 3] = t2
        self.cam_to_ego = self.lidar_to_ego @ np.linalg.inv(self.velo_to_cam0) @ np.linalg.inv(cam0_to_cam2)
        self.scans = sorted((self.root / "velodyne").glob("*.bin"))
        if not self.scans:
            raise FileNotFoundError(f"{self.root}/velodyne has no .bin scans")
        self.poses = self._read_poses()
        times = self.root / "times.txt"
        self.times = (
            np.loadtxt(times, dtype=np.float64).reshape(-1) if times.is_file()
            else np.arange(len(self.scans)) * FRAME_PERIOD_S
        )

    def _read_poses(self) -> np.ndarray | None:
        path = self.root / "poses.txt"
        if not path.is_file():
            return None
        cam0 = read_pose_rows(path, expected=len(self.scans))
        return CAM0_WORLD_TO_Z_UP @ cam0 @ self.velo_to_cam0 @ np.linalg.inv(self.lidar_to_ego)

    def __len__(self) -> int:
        return len(self.scans)

    def load_frame(self, i: int) -> Frame:
        scan = self.scans[i]
        lidar = np.fromfile(scan, dtype=np.float32).reshape(-1, 4)
        cameras = []
        image_path = self.root / "image_2" / f"{scan.stem}.png"
        if image_path.is_file():
            raw = image_path.read_bytes()
            cameras.append(Camera(CAMERA_NAME, decode_image(str(image_path), raw, "png"), self.K.copy(),
                                  self.cam_to_ego.copy(), None, raw, "png"))
        pose = self.poses[i] if self.poses is not None else np.eye(4)
        return Frame(float(self.times[i]), lidar, self.lidar_to_ego.copy(), pose, cameras, Boxes.empty())

    def windows(self, size: int = 3) -> Iterator[SensorWindow]:
        name = self.root.name

        def describe(c: int) -> tuple[str, dict[str, str]]:
            return f"kitti/{name}/{c:06d}", {"sequence": name, "frame": str(c)}

        return iter_windows(self.load_frame, len(self), size, describe)
