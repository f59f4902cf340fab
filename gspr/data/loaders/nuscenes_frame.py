"""The real nuScenes keyframe of ``shared/data/nuscenes_mini_frame`` (mmdetection3d demo layout).

Boxes there are ``[x, y, z, dx, dy, dz, yaw]`` in the LiDAR frame. The accompanying README calls z the bottom
centre, but the published ``num_lidar_pts`` only match with z as the geometric centre (61 of 69 boxes exact,
against 14 of 69 with bottom-centre z), so z is read as the centre. A box counts as moving when its
annotated speed exceeds ``MOVING_SPEED``.

Cameras fire at slightly different times from the LiDAR while the car moves, so ``cam2ego`` alone misplaces
them by up to 0.33 m here. ``lidar2cam`` in frame.json is motion-compensated (it goes through the global frame),
so each camera's ``cam_to_ego`` is taken as ``lidar2ego @ inv(lidar2cam)``: the camera in the LiDAR-time ego frame,
as the devkit loader does.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gspr.data.codec import decode_image
from gspr.data.window import Boxes, Camera, Frame, SensorWindow

#: m/s above which an annotated velocity marks a box as moving (nuScenes speeds of parked objects are ~0).
MOVING_SPEED = 0.5
#: nuScenes LIDAR_TOP .pcd.bin rows: x, y, z, intensity, ring index.
LIDAR_COLUMNS = 5


def read_lidar_bin(path: Path, columns: int = LIDAR_COLUMNS) -> np.ndarray:
    return np.fromfile(path, dtype=np.float32).reshape(-1, columns)


def load_frame(root: Path | str) -> tuple[Frame, list[dict]]:
    """The frame and the raw box records (with ``num_lidar_pts``) for tests that check conventions."""
    root = Path(root)
    meta = json.loads((root / "frame.json").read_text())
    lidar_to_ego = np.array(meta["lidar"]["lidar2ego"], dtype=np.float64)
    lidar = read_lidar_bin(root / meta["lidar"]["file"])
    cameras = []
    for name, c in meta["cameras"].items():
        data = (root / c["file"]).read_bytes()
        image = decode_image(f"cameras.{name}.image", data, "jpeg")
        cameras.append(
            Camera(name, image, np.array(c["cam2img"], dtype=np.float64),
                   lidar_to_ego @ np.linalg.inv(np.array(c["lidar2cam"], dtype=np.float64)), None, data, "jpeg")
        )
    records = meta["boxes"]
    raw = np.array([b["bbox_3d"] for b in records], dtype=np.float64).reshape(-1, 7)
    speed = np.array([np.hypot(*b["velocity"]) for b in records], dtype=np.float64)
    in_lidar = Boxes(raw[:, :3], raw[:, 3:6], raw[:, 6], [b["label"] for b in records], speed > MOVING_SPEED)
    frame = Frame(float(meta["timestamp"]), lidar, lidar_to_ego, np.array(meta["ego2global"], dtype=np.float64),
                  cameras, in_lidar.transformed(lidar_to_ego))
    return frame, records


def load_frame_window(root: Path | str) -> SensorWindow:
    frame, _ = load_frame(root)
    name = Path(root).name
    return SensorWindow([frame], 0, "global", window_id=f"nuscenes-frame/{name}", meta={"source": "nuscenes-frame"})
