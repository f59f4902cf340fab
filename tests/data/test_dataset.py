from __future__ import annotations

import hashlib

import numpy as np
import pytest

from gspr.data.dataset import Dataset, DatasetWriter
from gspr.data.loaders import detect_format, open_windows
from tests.data.test_codec import assert_windows_equal
from tests.factories import make_window


def write(root, frames=5):
    w = make_window(n_frames=frames)
    dw = DatasetWriter(root, "town", {"seed": 1})
    tw = dw.traversal("t0", {"weather": "rain"})
    for i, f in enumerate(w.frames):
        gt = f.ego_pose.copy()
        gt[0, 3] += 0.25
        tw.add(f, gt)
    tw.close()
    dw.close()
    return w


def tree_digest(root) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_round_trip_and_windows(tmp_path):
    src = write(tmp_path)
    ds = Dataset(tmp_path)
    assert detect_format(tmp_path) == "gspr"
    assert list(ds.traversals) == ["t0"] and ds.traversals["t0"].meta == {"weather": "rain"}
    rec = ds.traversals["t0"].records
    assert len(rec) == 5
    np.testing.assert_array_equal(rec[2].pose, src.frames[2].ego_pose)
    np.testing.assert_array_equal(rec[2].gt_pose[0, 3], src.frames[2].ego_pose[0, 3] + 0.25)
    windows = list(ds.windows("t0", size=3))
    assert [w.meta["frame"] for w in windows] == ["1", "2", "3"]
    w = windows[0]
    assert w.window_id == "town/t0/000001" and w.current == 1
    for a, b in zip(w.frames, src.frames[0:3]):
        assert a.lidar.tobytes() == b.lidar.tobytes()
    assert len(list(open_windows(tmp_path, size=1))) == 5
    one = ds.window("t0", 2, size=3)
    assert_windows_equal(one, list(ds.windows("t0", 3, centres=[2]))[0])


def test_writing_is_deterministic(tmp_path):
    write(tmp_path / "a")
    write(tmp_path / "b")
    assert tree_digest(tmp_path / "a") == tree_digest(tmp_path / "b")


def test_rejects_other_directories(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a gspr dataset"):
        Dataset(tmp_path)
    with pytest.raises(ValueError, match="plain directory name"):
        DatasetWriter(tmp_path, "x").traversal("../evil")
