"""A directory of real drives read as a dataset: what ``gspr eval run`` and ``gspr prepare`` run on besides gspr datasets.

    ROOT/<drive>/...   each sub-directory a recording in any layout the loaders detect (LiDAR sequence, KITTI
                       odometry with poses, nuScenes devkit tree); each of its tracks becomes one traversal

A nuScenes devkit tree as ROOT itself also works (one traversal per scene). Positions are the recordings' own
poses (ego -> world in the canonical frame), which for real drives are the ground truth there is. The reading
interface is :class:`gspr.data.dataset.Dataset`'s (``name``, ``traversals`` with their records, ``load_frame``,
``window``), so evaluation and the scene cache need not know which one they have.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from gspr.data.dataset import Dataset, FrameRecord, TraversalInfo
from gspr.data.window import Frame, SensorWindow
from gspr.data.windowing import iter_windows, window_centres


class DriveCollection:
    def __init__(self, root: Path | str, lidar_to_ego: Path | str | None = None):
        from gspr.data.loaders import detect_format
        from gspr.data.loaders.lidar_sequence import LidarSequence
        from gspr.recording import Track, lidar_sequence_track, open_recording

        self.root = Path(root)
        self.name = self.root.name
        self.lidar_to_ego = Path(lidar_to_ego) if lidar_to_ego is not None else None
        extrinsic = None
        if self.lidar_to_ego is not None:
            from gspr.data.loaders.calibration import read_extrinsic

            extrinsic = read_extrinsic(self.lidar_to_ego)
        drives = [self.root] if _is_recording(self.root) else sorted(p for p in self.root.iterdir() if p.is_dir())
        self._tracks: dict[str, Track] = {}
        for path in drives:
            if extrinsic is not None and detect_format(path) == "lidar-sequence":
                tracks = [lidar_sequence_track(LidarSequence(path, extrinsic))]
            else:
                tracks = list(open_recording(path).tracks.values())
            for track in tracks:
                if track.name in self._tracks:
                    raise ValueError(f"{self.root}: two drives are both named {track.name!r}")
                self._tracks[track.name] = track
        if not self._tracks:
            raise ValueError(f"{self.root}: no recordings found (expected one drive per sub-directory)")
        self.traversals: dict[str, TraversalInfo] = {}
        for name, track in self._tracks.items():
            records = []
            for i in range(track.n_frames):
                pose = np.asarray(track.pose(i), dtype=np.float64)
                records.append(FrameRecord(i, float(track.timestamp(i)), "", pose, pose))
            self.traversals[name] = TraversalInfo(name, {}, records)

    def load_frame(self, traversal: str, i: int) -> Frame:
        return self._tracks[traversal].load_frame(i)

    def window_centres(self, traversal: str, size: int = 3) -> list[int]:
        return window_centres(self._tracks[traversal].n_frames, size)

    def window(self, traversal: str, centre: int, size: int = 3) -> SensorWindow:
        return next(self.windows(traversal, size, [centre]))

    def windows(self, traversal: str, size: int = 3, centres: list[int] | None = None) -> Iterator[SensorWindow]:
        track = self._tracks[traversal]
        return iter_windows(track.load_frame, track.n_frames, size, track.describe, centres)


def _is_recording(path: Path) -> bool:
    """Whether ``path`` is itself one recording (else a directory of them)."""
    from gspr.data.loaders import detect_format

    try:
        detect_format(path)
    except ValueError:
        return False
    return True


AnyDataset = Dataset | DriveCollection


def unannotated(frame: Frame) -> Frame:
    """The frame without its annotated boxes: what a vehicle uploads, which has no ground truth."""
    return Frame(frame.timestamp, frame.lidar, frame.lidar_to_ego, frame.ego_pose, frame.cameras)


def without_boxes(window: SensorWindow) -> SensorWindow:
    """The window with every frame :func:`unannotated`."""
    frames = [unannotated(f) for f in window.frames]
    return SensorWindow(frames, window.current, window.pose_kind, window.window_id, dict(window.meta))


def open_dataset(path: Path | str, lidar_to_ego: Path | str | None = None) -> AnyDataset:
    """A gspr dataset where ``dataset.json`` is, else the drives under ``path``."""
    path = Path(path)
    if (path / "dataset.json").is_file():
        return Dataset(path)
    return DriveCollection(path, lidar_to_ego)
