"""The sensor window: the unit a vehicle uploads and the pipeline describes.

A window is a few consecutive frames (3 by default, 1 allowed) around a *current* frame. All geometry is
expressed with 4x4 rigid transforms; ``a_to_b`` maps homogeneous points of frame ``a`` into frame ``b``.

Conventions (every loader converts to these):
- The ego frame is canonical for every source: origin on the road surface below the vehicle reference point,
  x forward, y left, z up, metres. Sensor frames live only in ``lidar_to_ego`` / ``cam_to_ego`` (a roof LiDAR's
  ``lidar_to_ego`` lifts it by its mounting height), and world frames are z up, so ``ego_pose[:2, 3]`` is always
  the position on the ground. Uploads whose road lies far from z = 0 are refused (gspr.data.validate).
- LiDAR points are in the LiDAR frame, float32 N x (4+): x, y, z, intensity, extra columns.
- Cameras follow the OpenCV pinhole convention (x right, y down, z forward); ``K`` maps camera coordinates
  to pixels, ``cam_to_ego`` places the camera on the vehicle.
- Boxes are in the ego frame of their frame: centre is the geometric centre (not the bottom), size is
  (length along heading, width, height), yaw is the heading about ego +z.
- ``ego_pose`` is ego -> world for database traversals (``pose_kind == "global"``) and ego -> current-frame ego
  for queries (``pose_kind == "relative"``, so the current frame's pose is the identity). Poses from a 2-D
  localisation (nuScenes': z = 0 on every road, attitude tilted) are accepted as they are; a pipeline that
  stands its frames on the current road (``SensorWindow.on_road``, the lidar-only preset) repairs the height
  offsets they give a window's side frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gspr.data.errors import WindowValidationError

PoseKind = Literal["global", "relative"]

#: tolerance on R^T R = I and det R = 1 for a transform to count as rigid.
RIGID_TOL = 1e-3


@dataclass
class Camera:
    """One camera image with its calibration.

    ``image`` is always the decoded H x W x 3 uint8 RGB array. ``encoded`` keeps the original JPEG/PNG bytes
    when the image arrived compressed, so that re-encoding a window is lossless and compact.
    """

    name: str
    image: np.ndarray
    K: np.ndarray
    cam_to_ego: np.ndarray
    labels: np.ndarray | None = None
    encoded: bytes | None = None
    encoding: Literal["jpeg", "png"] | None = None

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])


@dataclass
class Boxes:
    """3D object boxes of one frame as parallel arrays (M may be 0), in the ego frame."""

    center: np.ndarray  # (M, 3) float64, geometric centre
    size: np.ndarray  # (M, 3) float64: length, width, height
    yaw: np.ndarray  # (M,) float64, radians about ego +z
    label: list[str] = field(default_factory=list)
    moving: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # (M,) bool

    @staticmethod
    def empty() -> "Boxes":
        return Boxes(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), [], np.zeros(0, dtype=bool))

    def __len__(self) -> int:
        return int(self.center.shape[0])

    def corners(self) -> np.ndarray:
        """(M, 8, 3) corners in the ego frame."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        local = signs[None] * (self.size[:, None, :] / 2.0)
        c, s = np.cos(self.yaw)[:, None], np.sin(self.yaw)[:, None]
        x = local[..., 0] * c - local[..., 1] * s
        y = local[..., 0] * s + local[..., 1] * c
        return np.stack([x, y, local[..., 2]], axis=-1) + self.center[:, None, :]

    def contains(self, points: np.ndarray, scale: float = 1.0) -> np.ndarray:
        """(M, N) bool: point n lies inside box m enlarged by ``scale`` (points in the ego frame)."""
        if len(self) == 0 or points.shape[0] == 0:
            return np.zeros((len(self), points.shape[0]), dtype=bool)
        d = points[None, :, :3] - self.center[:, None, :]
        c, s = np.cos(self.yaw)[:, None], np.sin(self.yaw)[:, None]
        lx = d[..., 0] * c + d[..., 1] * s
        ly = -d[..., 0] * s + d[..., 1] * c
        half = self.size[:, None, :] * (scale / 2.0)
        return (np.abs(lx) <= half[..., 0]) & (np.abs(ly) <= half[..., 1]) & (np.abs(d[..., 2]) <= half[..., 2])

    def transformed(self, T: np.ndarray) -> "Boxes":
        """These boxes under the rigid transform ``T`` (yaw follows T's rotation about z)."""
        center = self.center @ T[:3, :3].T + T[:3, 3]
        dyaw = np.arctan2(T[1, 0], T[0, 0])
        return Boxes(center, self.size.copy(), self.yaw + dyaw, list(self.label), self.moving.copy())


@dataclass
class Frame:
    timestamp: float
    lidar: np.ndarray  # (N, 4+) float32 in the LiDAR frame
    lidar_to_ego: np.ndarray  # (4, 4)
    ego_pose: np.ndarray  # (4, 4), see module docstring
    cameras: list[Camera] = field(default_factory=list)
    boxes: Boxes = field(default_factory=Boxes.empty)

    def lidar_in_ego(self) -> np.ndarray:
        """(N, 3) float64 LiDAR xyz in this frame's ego frame."""
        xyz = self.lidar[:, :3].astype(np.float64)
        return xyz @ self.lidar_to_ego[:3, :3].T + self.lidar_to_ego[:3, 3]


@dataclass
class SensorWindow:
    frames: list[Frame]
    current: int = 0
    pose_kind: PoseKind = "global"
    window_id: str | None = None
    meta: dict[str, str] = field(default_factory=dict)

    @property
    def current_frame(self) -> Frame:
        return self.frames[self.current]

    @property
    def pose(self) -> np.ndarray:
        """The current frame's ego pose (identity for a relative query window)."""
        return self.current_frame.ego_pose

    def frame_to_current(self, i: int) -> np.ndarray:
        """4x4 transform from frame i's ego frame into the current frame's ego frame."""
        cur = self.frames[self.current].ego_pose
        return np.linalg.inv(cur) @ self.frames[i].ego_pose

    def on_road(self) -> "SensorWindow":
        """The same window with every frame's vehicle standing on the current frame's road: each relative pose
        keeps its rotation and horizontal offset, and its height offset becomes zero. Within a window's few
        metres a road is a plane, so a real height offset there is at most the road's curvature (centimetres);
        poses from a 2-D localisation, which climb a slope tilted but never change height (nuScenes'), put it at
        0.1-0.3 m and smear the window's road into layers."""
        frames = []
        for i, f in enumerate(self.frames):
            rel = self.frame_to_current(i)
            rel[2, 3] = 0.0
            pose = f.ego_pose if i == self.current else self.pose @ rel
            frames.append(Frame(f.timestamp, f.lidar, f.lidar_to_ego, pose, f.cameras, f.boxes))
        return SensorWindow(frames, self.current, self.pose_kind, self.window_id, dict(self.meta))

    def as_query(self) -> "SensorWindow":
        """The same window with poses made relative to the current frame, as a vehicle would upload it."""
        frames = [
            Frame(f.timestamp, f.lidar, f.lidar_to_ego, self.frame_to_current(i), f.cameras, f.boxes)
            for i, f in enumerate(self.frames)
        ]
        return SensorWindow(frames, self.current, "relative", self.window_id, dict(self.meta))

    def validate(self) -> "SensorWindow":
        """Raise WindowValidationError naming the first offending field; return self when valid."""
        from gspr.data.validate import validate_window

        validate_window(self)
        return self


def is_rigid(T: np.ndarray, tol: float = RIGID_TOL) -> bool:
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=tol):
        return False
    if abs(np.linalg.det(R) - 1.0) > tol:
        return False
    return bool(np.allclose(T[3], [0, 0, 0, 1], atol=1e-9))


__all__ = ["Boxes", "Camera", "Frame", "PoseKind", "SensorWindow", "WindowValidationError", "is_rigid"]
