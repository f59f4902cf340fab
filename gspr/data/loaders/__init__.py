"""Loaders: each turns a recording on disk into SensorWindows of consecutive frames (3 by default, 1 allowed).

- ``nuscenes_frame``: the single real nuScenes keyframe in ``shared/data`` (mmdetection3d demo layout).
- ``nuscenes``: a nuScenes dataset as the official devkit lays it out (v1.0-* tables, samples/, sweeps/).
- ``kitti``: a KITTI odometry sequence (velodyne/, image_2/, calib.txt, poses.txt).
- ``lidar_sequence``: a LiDAR sequence in KITTI layout with world <- sensor poses (velodyne/, poses.txt, labels/,
  boundingbox/), as ``shared/data/real_nuscenes_lidar``.
- the project's own format: ``gspr.data.dataset.Dataset``.

``open_windows(path)`` picks the right one by what is on disk. Every loader returns frames in the canonical ego
frame of ``gspr.data.window``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

from gspr.data.window import SensorWindow


def detect_format(path: Path | str) -> str:
    p = Path(path)
    if (p / "dataset.json").is_file():
        return "gspr"
    if (p / "frame.json").is_file():
        return "nuscenes-frame"
    if any(p.glob("v1.0-*/sample.json")):
        return "nuscenes"
    if (p / "calib.txt").is_file() and (p / "velodyne").is_dir():
        return "kitti"
    if (p / "poses.txt").is_file() and (p / "velodyne").is_dir():
        return "lidar-sequence"
    raise ValueError(f"{p}: not a recognised dataset (gspr dataset.json, nuScenes frame.json or v1.0-* tables, "
                     "KITTI sequence, LiDAR sequence with velodyne/ and poses.txt)")


def open_windows(path: Path | str, size: int = 3) -> Iterator[SensorWindow]:
    """All windows of the recording at ``path``, whatever its format."""
    fmt = detect_format(path)
    if fmt == "gspr":
        from gspr.data.dataset import Dataset

        ds = Dataset(path)
        for t in ds.traversals:
            yield from ds.windows(t, size)
    elif fmt == "nuscenes-frame":
        from gspr.data.loaders.nuscenes_frame import load_frame_window

        yield load_frame_window(path)
    elif fmt == "nuscenes":
        from gspr.data.loaders.nuscenes import NuScenesLoader

        yield from NuScenesLoader(path).windows(size=size)
    elif fmt == "kitti":
        from gspr.data.loaders.kitti import KittiSequence

        yield from KittiSequence(path).windows(size=size)
    else:
        from gspr.data.loaders.lidar_sequence import LidarSequence

        yield from LidarSequence(path).windows(size=size)
