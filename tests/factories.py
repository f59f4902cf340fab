"""Small, fully specified sensor windows for tests that need exact control over every field."""

from __future__ import annotations

import numpy as np

from gspr.data.window import Boxes, Camera, Frame, SensorWindow


def tree_paths(tree, prefix: tuple = ()):
    """Every key path into a nested dict/list tree (a decoded wire window), parents before children."""
    if prefix:
        yield prefix
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    for key, value in items:
        yield from tree_paths(value, prefix + (key,))


def replace_at(tree, path: tuple, value) -> None:
    """Set the node at ``path`` (one of ``tree_paths(tree)``) to ``value``, in place."""
    parent = tree
    for key in path[:-1]:
        parent = parent[key]
    parent[path[-1]] = value


def pose(x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = [x, y]
    return T


def forward_camera(width: int = 64, height: int = 36) -> tuple[np.ndarray, np.ndarray]:
    """K and cam_to_ego of a camera looking along ego +x (OpenCV axes: z forward, x right, y down)."""
    K = np.array([[width * 0.8, 0, width / 2], [0, width * 0.8, height / 2], [0, 0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    T[:3, 3] = [1.5, 0, 1.6]
    return K, T


def make_window(n_frames: int = 3, n_points: int = 200, width: int = 64, height: int = 36, seed: int = 0,
                labels: bool = True) -> SensorWindow:
    rng = np.random.default_rng(seed)
    K, cam_to_ego = forward_camera(width, height)
    frames = []
    for i in range(n_frames):
        lidar = rng.normal(0, 10, (n_points, 4)).astype(np.float32)
        image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        lab = rng.integers(0, 5, (height, width), dtype=np.uint8) if labels else None
        boxes = Boxes(rng.normal(0, 5, (2, 3)), np.array([[4.5, 1.9, 1.6], [0.7, 0.7, 1.8]]), rng.normal(0, 1, 2),
                      ["vehicle.car", "human.pedestrian.adult"], np.array([True, False]))
        frames.append(Frame(100.0 + 0.5 * i, lidar, pose(0, 0, 0.0), pose(3.0 * i, 0.1 * i, 0.01 * i),
                            [Camera("CAM_FRONT", image, K, cam_to_ego, lab)], boxes))
    return SensorWindow(frames, current=n_frames // 2, pose_kind="global", window_id="test/w0", meta={"k": "v"})
