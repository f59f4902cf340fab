"""gspr.recording: every layout the loaders read as tracks with random access to window i, the same windows
``open_windows`` streams, and poses and times without reading the frames' files."""

from __future__ import annotations

from itertools import islice

import numpy as np
import pytest

from gspr.data.loaders import open_windows
from gspr.recording import open_recording
from tests.data.test_nuscenes_loader import devkit_root  # noqa: F401 - a fixture: the devkit layout, real frame
from tests.service.datasets import write_route_dataset
from tests.service.recordings import kitti_sequence, lidar_sequence


def _same_windows(path, size: int, track_name: str | None = None) -> int:
    rec = open_recording(path)
    track = rec.track(track_name)
    streamed = list(islice(open_windows(path, size), len(track.centres(size))))
    assert len(track.centres(size)) >= 1
    for i, ref in enumerate(streamed):
        w = track.window(i, size)
        assert (w.window_id, w.meta, w.current) == (ref.window_id, ref.meta, ref.current)
        assert all(np.array_equal(a.lidar, b.lidar) for a, b in zip(w.frames, ref.frames))
        centre = track.centres(size)[i]
        assert np.allclose(track.pose(centre), w.pose) and track.timestamp(centre) == pytest.approx(
            w.current_frame.timestamp)
        assert track.describe(centre)[0] == w.window_id
    return len(streamed)


def test_real_recordings(tmp_path, nuscenes_frame_dir):
    assert _same_windows(lidar_sequence(tmp_path / "nus", frames=5), 3) == 3
    assert _same_windows(kitti_sequence(tmp_path / "kitti"), 3) == 2
    assert _same_windows(nuscenes_frame_dir, 1) == 1


def test_nuscenes_devkit_scene(devkit_root):  # noqa: F811
    rec = open_recording(devkit_root)
    assert rec.format == "nuscenes" and len(rec.tracks) == 1
    assert _same_windows(devkit_root, 1) == len(next(iter(rec.tracks.values())).centres(1))


def test_gspr_dataset_tracks_and_bounds(tmp_path):
    root = write_route_dataset(tmp_path / "route", n_frames=5)
    rec = open_recording(root)
    assert set(rec.tracks) == {"day", "night"}
    with pytest.raises(ValueError, match="holds 2 traversals"):
        rec.track()
    night = rec.track("night")
    assert night.window(2).window_id == "route/night/000003"
    assert np.allclose(night.pose(3), night.window(2).pose)  # the ground truth the place is stored with
    with pytest.raises(IndexError, match="no window 3"):
        night.window(3)
    with pytest.raises(ValueError, match="no traversal 'dusk'"):
        rec.track("dusk")
