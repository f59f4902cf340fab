"""A recording on disk as named tracks of frames with random access to window i: what ingest needs.

``gspr.data.loaders.open_windows`` streams every window of a recording, which suits describing one. Ingest
needs more: the traversals a recording holds, how many windows each has, the pose and time of a window
without decoding its images, and window ``i`` alone (a server worker describes one window per job; a resumed
upload starts in the middle). Every format the loaders read is covered: a gspr dataset (one track per
traversal), a nuScenes devkit tree (one per scene), a KITTI odometry sequence, a LiDAR sequence and the single
nuScenes keyframe (one track each, named after the directory).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from gspr.data.window import Frame, SensorWindow
from gspr.data.windowing import iter_windows, window_centres


@dataclass(frozen=True)
class Track:
    """One drive: ``n_frames`` frames loaded by index, with cheap per-frame pose (ego -> world) and time."""

    name: str
    n_frames: int
    load_frame: Callable[[int], Frame]
    describe: Callable[[int], tuple[str, dict[str, str]]]  # centre -> (window id, meta)
    pose: Callable[[int], np.ndarray]
    timestamp: Callable[[int], float]

    def centres(self, size: int) -> list[int]:
        return window_centres(self.n_frames, size)

    def window(self, index: int, size: int = 3) -> SensorWindow:
        """Window number ``index`` (0-based among the windows of ``size`` frames)."""
        centres = self.centres(size)
        if not 0 <= index < len(centres):
            raise IndexError(f"{self.name}: no window {index} of {size} frames (it has {len(centres)})")
        return next(self.windows(size, index, index + 1))

    def window_at(self, centre: int, size: int = 3) -> SensorWindow:
        """The window of ``size`` frames around frame ``centre``."""
        if centre not in self.centres(size):
            raise IndexError(f"{self.name}: frame {centre} is no centre of a {size}-frame window "
                             f"({self.n_frames} frames)")
        return next(iter_windows(self.load_frame, self.n_frames, size, self.describe, [centre]))

    def windows(self, size: int = 3, start: int = 0, stop: int | None = None) -> Iterator[SensorWindow]:
        """Windows ``start .. stop - 1`` in order; neighbouring windows share decoded frames."""
        return iter_windows(self.load_frame, self.n_frames, size, self.describe, self.centres(size)[start:stop])


@dataclass(frozen=True)
class Recording:
    path: Path
    format: str  # gspr.data.loaders.detect_format's name
    tracks: dict[str, Track]

    def track(self, name: str | None = None) -> Track:
        """The named track; without a name, the only one (a recording of several must be told which)."""
        if name is None:
            if len(self.tracks) != 1:
                raise ValueError(f"{self.path} holds {len(self.tracks)} traversals ({', '.join(self.tracks)}); "
                                 "name one")
            return next(iter(self.tracks.values()))
        if name not in self.tracks:
            raise ValueError(f"{self.path} has no traversal {name!r} ({', '.join(self.tracks)})")
        return self.tracks[name]


def open_recording(path: Path | str) -> Recording:
    """The recording at ``path`` in whichever format the loaders detect there."""
    from gspr.data.loaders import detect_format

    path = Path(path)
    fmt = detect_format(path)
    opener = {"gspr": _gspr, "nuscenes": _nuscenes, "kitti": _kitti, "lidar-sequence": _lidar_sequence,
              "nuscenes-frame": _nuscenes_frame}[fmt]
    return Recording(path, fmt, {t.name: t for t in opener(path)})


def _gspr(path: Path) -> list[Track]:
    from gspr.data.dataset import Dataset

    ds = Dataset(path)

    def track(name: str) -> Track:
        records = ds.traversals[name].records
        return Track(name, len(records), lambda i: ds.load_frame(name, i),
                     lambda c: (f"{ds.name}/{name}/{c:06d}", {"dataset": ds.name, "traversal": name, "frame": str(c)}),
                     # the dataset's ground truth is the best pose a map can have for its places
                     lambda i: np.asarray(records[i].gt_pose, dtype=np.float64), lambda i: float(records[i].timestamp))

    return [track(name) for name in ds.traversals]


def _kitti(path: Path) -> list[Track]:
    from gspr.data.loaders.kitti import KittiSequence

    seq = KittiSequence(path)
    name = path.name
    return [Track(name, len(seq), seq.load_frame,
                  lambda c: (f"kitti/{name}/{c:06d}", {"sequence": name, "frame": str(c)}),
                  lambda i: seq.poses[i].copy() if seq.poses is not None else np.eye(4),
                  lambda i: float(seq.times[i]))]


def _lidar_sequence(path: Path) -> list[Track]:
    from gspr.data.loaders.lidar_sequence import LidarSequence

    return [lidar_sequence_track(LidarSequence(path))]


def lidar_sequence_track(seq) -> Track:
    """A LiDAR sequence (gspr.data.loaders.lidar_sequence.LidarSequence) as one track named after its directory."""
    return Track(seq.root.name, len(seq), seq.load_frame, seq.describe, seq.ego_pose, seq.timestamp)


def _nuscenes(path: Path) -> list[Track]:
    from gspr.data.loaders.nuscenes import NuScenesLoader

    loader = NuScenesLoader(path)

    def track(scene) -> Track:
        tokens = scene.sample_tokens
        return Track(scene.name, len(tokens), lambda i: loader.load_frame(tokens[i]),
                     lambda c: (f"nuscenes/{tokens[c]}", {"scene": scene.name, "location": scene.location,
                                                          "sample_token": tokens[c]}),
                     lambda i: loader.ego_pose(tokens[i]), lambda i: loader.timestamp(tokens[i]))

    return [track(s) for s in loader.scenes()]


def _nuscenes_frame(path: Path) -> list[Track]:
    from gspr.data.loaders.nuscenes_frame import load_frame_window

    window = load_frame_window(path)
    frame = window.frames[0]
    return [Track(path.name, 1, lambda i: frame, lambda c: (window.window_id or path.name, dict(window.meta)),
                  lambda i: frame.ego_pose, lambda i: float(frame.timestamp))]
