"""The LiDAR-sequence loader and the canonical ego frame, on the real recordings in ../shared/data."""

from __future__ import annotations

import pickle
import shutil

import numpy as np
import pytest

from gspr.data.errors import WindowValidationError
from gspr.data.ground import road_height, side_road_gaps
from gspr.data.loaders import detect_format, open_windows
from gspr.data.loaders.calibration import read_extrinsic
from gspr.data.loaders.lidar_sequence import LidarSequence, LidarSequenceConfig, read_box_file
from gspr.data.semantics import Label
from gspr.data.window import Frame, SensorWindow
from tests.conftest import NUSCENES_FRAME, SHARED_DATA

REAL = SHARED_DATA / "real_nuscenes_lidar"
KITTI07 = SHARED_DATA / "real_kitti_seq07_start"


@pytest.fixture(scope="module")
def lidar_to_ego() -> np.ndarray:
    return read_extrinsic(NUSCENES_FRAME / "frame.json")


@pytest.mark.parametrize("scene", ["scene-0001", "scene-1072"])
def test_real_nuscenes_road_lies_at_zero(scene, lidar_to_ego):
    seq = LidarSequence(REAL / scene, lidar_to_ego)
    for i in (0, len(seq) // 2, len(seq) - 1):
        frame = seq.load_frame(i)
        road = frame.lidar_in_ego()[seq.labels(i) == Label.ROAD]
        assert road.shape[0] > 1000
        assert abs(np.median(road[:, 2])) < 0.15, np.median(road[:, 2])
        assert abs(road_height(frame.lidar_in_ego())) < 0.15
        # the pose is world <- ego: the ego origin sits on the road, so world z of the ego is the road's
        assert abs(frame.ego_pose[2, 3] - (seq.sensor_poses[i][2, 3] - lidar_to_ego[2, 3])) < 0.05  # up to the small tilts


def test_a_window_on_the_road_agrees_on_where_the_road_is(lidar_to_ego):
    """nuScenes' poses climb scene 1072's slopes tilted but at constant height: as given, a window's side frames
    put the road 0.1-0.2 m off the current frame's; stood on the current road (``SensorWindow.on_road``, what the
    lidar-only pipeline does) they agree within 0.05 m."""
    seq = LidarSequence(REAL / "scene-1072", lidar_to_ego)
    given, on_road = [], []
    for c in (5, 15, 25, 35):
        window = next(seq.windows(3, [c]))
        road = [seq.labels(i) == Label.ROAD for i in (c - 1, c, c + 1)]
        given.append(np.median(side_road_gaps(window, road)))
        on_road.append(np.median(side_road_gaps(window.on_road(), road)))
    assert np.median(given) > 0.1, given
    assert max(on_road) < 0.05, on_road


def test_a_side_frame_sharing_no_road_has_no_gap(lidar_to_ego):
    """A side frame placed 500 m off (no road in common with the current frame) gives NaN, without numpy's
    empty-median warning; the other side frame keeps its gap."""
    import warnings

    seq = LidarSequence(REAL / "scene-1072", lidar_to_ego)
    window = next(seq.windows(3, [15]))
    road = [seq.labels(i) == Label.ROAD for i in (14, 15, 16)]
    far = window.frames[0]
    pose = far.ego_pose.copy()
    pose[:3, 3] += pose[:3, :3] @ np.array([500.0, 0.0, 0.0])
    window.frames[0] = Frame(far.timestamp, far.lidar, far.lidar_to_ego, pose, far.cameras, far.boxes)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gaps = side_road_gaps(window, road)
    assert np.isnan(gaps[0]) and np.isfinite(gaps[1]), gaps


def test_real_kitti_road_lies_at_zero():
    """A real HDL-64 scan (SemanticKITTI labels) lifted by KITTI's 1.73 m: road within 0.15 m of z = 0."""
    from gspr.data.loaders.calibration import height_transform
    from gspr.data.loaders.kitti import KITTI_SENSOR_HEIGHT_M

    root = KITTI07
    for stem in ("000000", "000003"):
        xyz = np.fromfile(root / "velodyne" / f"{stem}.bin", dtype=np.float32).reshape(-1, 4)
        raw = np.fromfile(root / "labels" / f"{stem}.label", dtype=np.uint32)
        frame = Frame(0.0, xyz, height_transform(KITTI_SENSOR_HEIGHT_M), np.eye(4))
        from gspr.data.semantics import SEMANTIC_KITTI

        road = frame.lidar_in_ego()[SEMANTIC_KITTI.to_gspr(raw) == Label.ROAD]
        assert road.shape[0] > 10000
        assert abs(np.median(road[:, 2])) < 0.15, np.median(road[:, 2])


def test_detected_and_windowed(lidar_to_ego, tmp_path):
    """Found by layout; an extrinsic file beside the scans is used; windows are global and valid."""
    root = tmp_path / "scene-0005"
    root.mkdir()
    for sub in ("velodyne", "labels", "boundingbox"):
        (root / sub).mkdir()
        for f in sorted((REAL / "scene-0005" / sub).iterdir())[:4]:
            (root / sub / f.name).symlink_to(f)
    (root / "poses.txt").write_text("\n".join((REAL / "scene-0005" / "poses.txt").read_text().splitlines()[:4]) + "\n")
    (tmp_path / "lidar_to_ego.txt").write_text(" ".join(f"{v:.9f}" for v in lidar_to_ego[:3].reshape(-1)))
    assert detect_format(root) == "lidar-sequence"
    windows = list(open_windows(root))
    assert [w.window_id for w in windows] == ["lidar/scene-0005/000001", "lidar/scene-0005/000002"]
    for w in windows:
        w.validate()
        assert w.meta["extrinsic"] == "lidar_to_ego.txt"
        np.testing.assert_allclose(w.current_frame.lidar_to_ego, lidar_to_ego, atol=1e-8)
    assert len(windows[0].current_frame.boxes) > 0


def test_sensor_height_is_estimated_without_extrinsic():
    seq = LidarSequence(REAL / "scene-0001")
    assert seq.height_source == "estimated"
    assert abs(seq.sensor_height_m - 1.84) < 0.1


def test_boxes_are_read_without_running_code(tmp_path, lidar_to_ego):
    boxes = read_box_file(REAL / "scene-0001" / "boundingbox" / "000000.npy", lidar_to_ego)
    assert len(boxes) == 10 and "truck" in boxes.label

    class Evil:
        def __reduce__(self):
            return (shutil.rmtree, (str(tmp_path / "victim"),))

    (tmp_path / "victim").mkdir()
    bad = tmp_path / "bad.npy"
    np.save(bad, np.array([[Evil(), 1, 0, np.zeros(7)]], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="bad.npy: not a box file"):
        read_box_file(bad, lidar_to_ego)
    assert (tmp_path / "victim").is_dir()
    assert pickle  # the unpickler is pickle's, restricted


def test_bad_recordings_name_file_and_line(tmp_path, lidar_to_ego):
    root = tmp_path / "seq"
    (root / "velodyne").mkdir(parents=True)
    src = sorted((REAL / "scene-0001" / "velodyne").iterdir())[:2]
    for f in src:
        (root / "velodyne" / f.name).symlink_to(f)
    with pytest.raises(ValueError, match="poses.txt: missing"):
        LidarSequence(root, lidar_to_ego)
    (root / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(ValueError, match=r"poses.txt:2: expected 12 numbers"):
        LidarSequence(root, lidar_to_ego)
    (root / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(ValueError, match="1 poses for 2 scans"):
        LidarSequence(root, lidar_to_ego)
    (root / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 2)
    (root / "lidar_to_ego.txt").write_text("1 0 0 0 0 3 0 0 0 0 1 1.8")
    with pytest.raises(ValueError, match="lidar_to_ego.txt: the extrinsic is not a rigid transform"):
        LidarSequence(root)
    (root / "lidar_to_ego.txt").unlink()
    with pytest.raises(ValueError, match="sensor height 9.0 m is outside"):
        LidarSequence(root, config=LidarSequenceConfig(sensor_height_m=9.0))
    (root / "velodyne" / "000009.bin").write_bytes(b"\0" * 10)
    (root / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 3)
    with pytest.raises(ValueError, match="^seq/velodyne/000009.bin: 10 bytes is not a whole number") as err:
        LidarSequence(root, lidar_to_ego).read_points(2)
    assert str(tmp_path) not in str(err.value)  # named relative to the sequence's parent, never resolved


def _copy_of_scene_0001(tmp_path, frames: int = 3):
    """The first ``frames`` scans of real scene 0001 (linked) with their poses, under tmp_path/seq."""
    root = tmp_path / "seq"
    (root / "velodyne").mkdir(parents=True)
    for f in sorted((REAL / "scene-0001" / "velodyne").iterdir())[:frames]:
        (root / "velodyne" / f.name).symlink_to(f)
    poses = (REAL / "scene-0001" / "poses.txt").read_text().splitlines()[:frames]
    (root / "poses.txt").write_text("\n".join(poses) + "\n")
    return root


@pytest.mark.parametrize("height", [8.0, 0.2, -1.84, 0.0])
def test_an_extrinsic_that_does_not_lift_the_lidar_onto_the_road_is_refused(tmp_path, lidar_to_ego, height):
    """A sensor height outside 0.5-4 m in lidar_to_ego.txt (too high, too low, sunk, the identity) is refused
    naming the file, as the sensor_height_m setting is."""
    root = _copy_of_scene_0001(tmp_path)
    T = lidar_to_ego.copy()
    T[2, 3] = height
    (root / "lidar_to_ego.txt").write_text(" ".join(f"{v:.6f}" for v in T.ravel()))
    with pytest.raises(ValueError, match=rf"^seq/lidar_to_ego.txt .*: sensor height {height} m is outside 0.5-4.0 m"):
        LidarSequence(root)
    T[2, 3] = lidar_to_ego[2, 3]
    (root / "lidar_to_ego.txt").write_text(" ".join(f"{v:.6f}" for v in T.ravel()))
    assert LidarSequence(root).height_source == "lidar_to_ego.txt"


def test_poses_far_off_or_oddly_written_name_their_line(tmp_path, lidar_to_ego):
    root = _copy_of_scene_0001(tmp_path)
    rows = (root / "poses.txt").read_text().splitlines()
    far = rows[1].split()
    far[3] = "1e300"
    (root / "poses.txt").write_text("\n".join([rows[0], " ".join(far), rows[2]]) + "\n")
    with pytest.raises(ValueError, match=r"seq/poses.txt:2: the position lies more than 1e\+07 m"):
        LidarSequence(root, lidar_to_ego)
    odd = rows[2].split()
    odd[3] = "1_010.5"
    (root / "poses.txt").write_text("\n".join([rows[0], rows[1], " ".join(odd)]) + "\n")
    with pytest.raises(ValueError, match=r"seq/poses.txt:3: not a row of numbers"):
        LidarSequence(root, lidar_to_ego)


def test_a_scan_that_is_no_regular_file_is_refused_unread(tmp_path, lidar_to_ego):
    """A FIFO among the scans would block the reader until someone writes to it: refused by name when the
    sequence is opened, before any scan is read; hidden files are not scans."""
    import os

    root = _copy_of_scene_0001(tmp_path)
    (root / "velodyne" / ".000000.bin").write_bytes(b"\0" * 16)
    assert len(LidarSequence(root, lidar_to_ego)) == 3
    (root / "velodyne" / "000001.bin").unlink()
    os.mkfifo(root / "velodyne" / "000001.bin")
    with pytest.raises(ValueError, match=r"^seq/velodyne/000001.bin: not a regular file"):
        LidarSequence(root)  # without an extrinsic it would estimate the height from a scan


def _npy(path, shape, payload) -> None:
    """A .npy file of object dtype with the header ``shape`` and ``payload`` pickled after it."""
    from numpy.lib import format as npy_format

    with open(path, "wb") as f:
        npy_format.write_array_header_1_0(f, {"descr": "|O", "fortran_order": False, "shape": shape})
        pickle.dump(payload, f, protocol=2)


def test_a_small_box_file_cannot_make_the_reader_build_a_huge_array(tmp_path, lidar_to_ego):
    """A 4 KB pickle can reference one list 600 x 600 times: the header's shape, the data's type and each box's 7
    numbers are checked before anything is converted, so such files fail at once and in little memory."""
    import time
    import tracemalloc

    inner = list(range(600))
    nested = [[inner] * 600] * 600
    cases = {"huge.npy": ((600, 600, 600), nested),  # the header declares 216M entries
             "list.npy": ((1, 4), nested),  # the data is no array
             "params.npy": ((1, 4), np.array([["car", 1, 0, nested]], dtype=object)),  # a box's numbers nest
             "label.npy": ((1, 4), np.array([[nested, 1, 0, np.zeros(7)]], dtype=object))}  # so does its name
    tracemalloc.start()
    t = time.perf_counter()
    for name, (shape, payload) in cases.items():
        _npy(tmp_path / name, shape, payload)
        assert (tmp_path / name).stat().st_size < 1 << 20
        with pytest.raises(ValueError, match=f"{name}: not a box file"):
            read_box_file(tmp_path / name, lidar_to_ego)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert time.perf_counter() - t < 5.0 and peak < 64 << 20, peak
    _npy(tmp_path / "many.npy", (10_001, 4), [])
    with pytest.raises(ValueError, match="at most 10000 rows"):
        read_box_file(tmp_path / "many.npy", lidar_to_ego)

def test_oversized_files_are_refused_before_they_are_read(tmp_path, lidar_to_ego):
    root = tmp_path / "seq"
    (root / "velodyne").mkdir(parents=True)
    (root / "boundingbox").mkdir()
    with open(root / "velodyne" / "000000.bin", "wb") as f:  # a sparse file: 64 MB declared, nothing written
        f.truncate(64 << 20)
    (root / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    seq = LidarSequence(root, lidar_to_ego, LidarSequenceConfig(max_scan_points=1_000_000))
    with pytest.raises(ValueError, match="seq/velodyne/000000.bin: 4194304 points, more than the limit 1000000"):
        seq.read_points(0)
    with open(root / "boundingbox" / "000000.npy", "wb") as f:
        f.truncate(8 << 20)
    with pytest.raises(ValueError, match="seq/boundingbox/000000.npy: 8388608 bytes, more than a box file may"):
        seq.load_frame(0)
    with open(root / "poses.txt", "wb") as f:
        f.truncate(32 << 20)
    with pytest.raises(ValueError, match="seq/poses.txt: 33554432 bytes, more than"):
        LidarSequence(root, lidar_to_ego)


def test_sensor_frame_upload_is_refused(lidar_to_ego):
    """A client that leaves lidar_to_ego at the identity puts the road at -1.8 m: a 422-class error."""
    seq = LidarSequence(REAL / "scene-0001", lidar_to_ego)
    frame = seq.load_frame(3)
    bad = Frame(frame.timestamp, frame.lidar, np.eye(4), frame.ego_pose)
    with pytest.raises(WindowValidationError, match=r"frames\[0\].lidar_to_ego: the road lies at z = -1.8"):
        SensorWindow([bad]).validate()
    SensorWindow([frame]).validate()


def test_every_frame_of_a_window_must_stand_on_the_road(lidar_to_ego):
    """A side frame in the sensor frame is refused by name as the current one is; so is a frame lifted so far
    (6.5 m) that its road would lie outside the heights a sensor is mounted at."""
    seq = LidarSequence(REAL / "scene-0001", lidar_to_ego)
    window = next(seq.windows(3, [4]))
    window.validate()
    side = window.frames[0]
    window.frames[0] = Frame(side.timestamp, side.lidar, np.eye(4), side.ego_pose)
    with pytest.raises(WindowValidationError, match=r"frames\[0\].lidar_to_ego: the road lies at z = -1.8"):
        window.validate()
    lifted = lidar_to_ego.copy()
    lifted[2, 3] = 6.5
    window.frames[0] = Frame(side.timestamp, side.lidar, lifted, side.ego_pose)
    with pytest.raises(WindowValidationError, match=r"frames\[0\].lidar_to_ego: the road lies at z = 4.6"):
        window.validate()
