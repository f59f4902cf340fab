"""A LiDAR sequence in KITTI layout with world <- sensor poses and a sensor -> ego extrinsic:

    SEQ/velodyne/NNNNNN.bin     float32 N x C (x, y, z, intensity, ...) in the LiDAR sensor frame (C = 4 by default)
    SEQ/poses.txt               one row-major 3 x 4 pose world <- sensor per scan
    SEQ/labels/NNNNNN.label     optional per-point classes: uint8 (nuScenes-lidarseg) or uint32 (SemanticKITTI)
    SEQ/boundingbox/NNNNNN.npy  optional object boxes: rows [class name, class id, moving flag, [x, y, z, dx, dy, dz, yaw]]
                                in the sensor frame, z the geometric centre
    SEQ/lidar_to_ego.txt        optional (here or in the parent directory): the sensor -> ego extrinsic

This is the layout of ``shared/data/real_nuscenes_lidar`` (SegNet4D's conversion of nuScenes). Frames come out in
the canonical ego frame (``gspr.data.window``): ``ego_pose = world <- sensor @ inv(lidar_to_ego)``. The extrinsic
is the argument, else ``lidar_to_ego.txt`` beside the scans or one level up, else a level sensor at
``sensor_height_m``, else that height estimated from the first scan's ground (``height_source`` says which).
Box files are numpy object arrays, i.e. pickles: they are read with an unpickler that admits only numpy's array
reconstruction, so a hostile file cannot run code. Every file's size is checked before it is read, and errors
name files relative to the sequence's parent directory (``scene-0001/velodyne/000009.bin``), never a resolved
server path.
"""

from __future__ import annotations

import io
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from numpy.lib import format as npy_format

from gspr.data.loaders.calibration import (
    CalibrationError,
    check_sensor_height,
    estimate_sensor_height,
    height_transform,
    read_extrinsic,
    read_pose_rows,
)
from gspr.data.semantics import LidarLabelSet, lidar_label_set
from gspr.data.validate import DEFAULT_LIMITS
from gspr.data.window import Boxes, Frame, SensorWindow
from gspr.data.windowing import iter_windows

EXTRINSIC_FILE = "lidar_to_ego.txt"
#: nuScenes keyframes come at 2 Hz; used for timestamps (the layout has no times file)
DEFAULT_FRAME_PERIOD_S = 0.5


@dataclass(frozen=True)
class LidarSequenceConfig:
    point_columns: int = 4  # float32 values per point in velodyne/*.bin
    frame_period_s: float = DEFAULT_FRAME_PERIOD_S
    sensor_height_m: float | None = None  # a level sensor this high, when no extrinsic is given or found
    max_scan_points: int = 2_000_000  # a scan file holding more is refused before it is read (a real sweep: ~35k)
    max_box_file_bytes: int = 1 << 20  # a box file larger than this is refused unread (a real one: ~1 KB)
    max_boxes: int = DEFAULT_LIMITS.max_boxes  # boxes a frame may have: the wire's limit


class _ArrayUnpickler(pickle.Unpickler):
    """Admits only what numpy needs to rebuild an object array of strings, numbers and float arrays."""

    _ALLOWED = {("numpy", "dtype"), ("numpy", "ndarray"), ("numpy.core.multiarray", "_reconstruct"),
                ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
                ("numpy._core.multiarray", "scalar")}

    def find_class(self, module: str, name: str):
        if (module, name) not in self._ALLOWED:
            raise pickle.UnpicklingError(f"{module}.{name} is not allowed in a box file")
        return super().find_class(module, name)


def _box_params(value) -> np.ndarray:
    """A box row's 7 parameters as floats; anything but 7 numbers is refused before it is converted."""
    if isinstance(value, np.ndarray):
        if value.size != 7 or value.dtype.hasobject:
            raise ValueError(f"box parameters must be 7 numbers, got {value.size} of {value.dtype}")
        return value.astype(np.float64).reshape(7)
    if not isinstance(value, (list, tuple)) or len(value) != 7:
        raise ValueError("box parameters must be 7 numbers")
    return np.array([float(v) for v in value], dtype=np.float64)


def _box_label(value) -> str:
    """A box row's class name; anything but a short string is refused (the text of a nested list is not)."""
    if not isinstance(value, str) or len(value) > 128:
        raise ValueError("a box's class name must be a string of at most 128 characters")
    return str(value)


def read_box_file(path: Path, lidar_to_ego: np.ndarray, shown: str | None = None,
                  max_bytes: int = LidarSequenceConfig.max_box_file_bytes,
                  max_boxes: int = LidarSequenceConfig.max_boxes) -> Boxes:
    """Boxes of one ``boundingbox/*.npy`` file, in the ego frame; raises CalibrationError naming the file
    (``shown``, default the path as given)."""
    name = shown or str(path)
    size = path.stat().st_size
    if size > max_bytes:
        raise CalibrationError(f"{name}: {size} bytes, more than a box file may have ({max_bytes})")
    data = path.read_bytes()
    try:
        f = io.BytesIO(data)
        version = npy_format.read_magic(f)
        shape, _, dtype = (npy_format.read_array_header_1_0(f) if version == (1, 0)
                           else npy_format.read_array_header_2_0(f))
        if 0 in shape:
            return Boxes.empty()
        if len(shape) != 2 or shape[1] != 4 or shape[0] > max_boxes:
            raise ValueError(f"expected at most {max_boxes} rows of 4 entries, got shape {shape}")
        rows = _ArrayUnpickler(f).load() if dtype.hasobject else np.frombuffer(f.read(), dtype=dtype).reshape(shape)
        # checked before any conversion: a small pickle can reference one list many times over
        if not isinstance(rows, np.ndarray) or rows.shape != tuple(shape):
            raise ValueError(f"the data is not an array of the header's shape {shape}")
        params = np.stack([_box_params(r[3]) for r in rows])
        labels = [_box_label(r[0]) for r in rows]
        moving = np.array([int(r[2]) == 1 for r in rows], dtype=bool)
    except (ValueError, TypeError, IndexError, EOFError, pickle.UnpicklingError) as exc:
        raise CalibrationError(f"{name}: not a box file ({str(exc)[:200]})") from None
    if not np.all(np.isfinite(params)) or np.any(params[:, 3:6] < 0):
        raise CalibrationError(f"{name}: box values must be finite with non-negative sizes")
    return Boxes(params[:, :3], params[:, 3:6], params[:, 6], labels, moving).transformed(lidar_to_ego)


class LidarSequence:
    def __init__(self, root: Path | str, lidar_to_ego: np.ndarray | None = None,
                 config: LidarSequenceConfig = LidarSequenceConfig()):
        self.root = Path(root)
        self.config = config
        self.scans = sorted(p for p in (self.root / "velodyne").glob("*.bin") if not p.name.startswith("."))
        if not self.scans:
            raise CalibrationError(f"{self.shown(self.root / 'velodyne')}: no .bin scans")
        for path in self.scans:  # a FIFO or device would block or stream without end when read
            if not path.is_file():
                raise CalibrationError(f"{self.shown(path)}: not a regular file")
        self.sensor_poses = read_pose_rows(self.root / "poses.txt", len(self.scans), self.shown(self.root / "poses.txt"))
        self.lidar_to_ego, self.height_source = self._extrinsic(lidar_to_ego)
        self.label_set: LidarLabelSet | None = None

    def _extrinsic(self, given: np.ndarray | None) -> tuple[np.ndarray, str]:
        if given is not None:
            return np.asarray(given, dtype=np.float64), "extrinsic"
        for candidate in (self.root / EXTRINSIC_FILE, self.root.parent / EXTRINSIC_FILE):
            if candidate.is_file():
                return read_extrinsic(candidate, self.shown(candidate)), str(candidate.name)
        if self.config.sensor_height_m is not None:
            h = check_sensor_height(self.config.sensor_height_m, "sensor_height_m")
            return height_transform(h), "setting"
        h = estimate_sensor_height(self.read_points(0)[:, :3])
        if h is None:
            raise CalibrationError(f"{self.shown(self.scans[0])}: no extrinsic given and too few ground returns to estimate "
                                   "the sensor height; pass lidar_to_ego or sensor_height_m")
        return height_transform(check_sensor_height(h, f"{self.shown(self.scans[0])} (estimated)")), "estimated"

    def __len__(self) -> int:
        return len(self.scans)

    def shown(self, path: Path) -> str:
        """``path`` as errors name it: relative to the sequence's parent directory."""
        try:
            return str(Path(self.root.name) / Path(path).relative_to(self.root))
        except ValueError:
            return Path(path).name

    @property
    def sensor_height_m(self) -> float:
        return float(self.lidar_to_ego[2, 3])

    def read_points(self, i: int) -> np.ndarray:
        path = self.scans[i]
        size, row = path.stat().st_size, 4 * self.config.point_columns
        if size > row * self.config.max_scan_points:
            raise CalibrationError(f"{self.shown(path)}: {size // row} points, more than the limit "
                                   f"{self.config.max_scan_points}")
        if size % row:
            raise CalibrationError(f"{self.shown(path)}: {size} bytes is not a whole number of "
                                   f"{self.config.point_columns}-float points (truncated?)")
        raw = np.fromfile(path, dtype=np.float32)
        return raw.reshape(-1, self.config.point_columns)

    def labels(self, i: int) -> np.ndarray | None:
        """Per-point classes of scan i in gspr's vocabulary (``gspr.data.semantics.Label``), or None."""
        raw = self.raw_labels(i)
        return None if raw is None else self.label_set.to_gspr(raw)

    def moving_points(self, i: int) -> np.ndarray | None:
        """(N,) bool: points labelled as moving objects, or None without labels."""
        raw = self.raw_labels(i)
        return None if raw is None else self.label_set.is_moving(raw)

    def raw_labels(self, i: int) -> np.ndarray | None:
        path = self.root / "labels" / f"{self.scans[i].stem}.label"
        if not path.is_file():
            return None
        n = self.read_points(i).shape[0]
        size = path.stat().st_size
        if size == n:
            dtype = np.uint8
        elif size == 4 * n:
            dtype = np.uint32
        else:
            raise CalibrationError(f"{self.shown(path)}: {size} bytes for {n} points (expected 1 or 4 bytes a point)")
        raw = np.fromfile(path, dtype=dtype)
        if self.label_set is None:
            self.label_set = lidar_label_set(dtype)
        return raw

    def load_frame(self, i: int) -> Frame:
        box_path = self.root / "boundingbox" / f"{self.scans[i].stem}.npy"
        boxes = (read_box_file(box_path, self.lidar_to_ego, self.shown(box_path), self.config.max_box_file_bytes,
                               self.config.max_boxes) if box_path.is_file() else Boxes.empty())
        return Frame(self.timestamp(i), self.read_points(i), self.lidar_to_ego.copy(), self.ego_pose(i), [], boxes)

    def ego_pose(self, i: int) -> np.ndarray:
        """Frame i's ego -> world (canonical ego frame), without reading its scan."""
        return self.sensor_poses[i] @ np.linalg.inv(self.lidar_to_ego)

    def timestamp(self, i: int) -> float:
        return i * self.config.frame_period_s

    def describe(self, c: int) -> tuple[str, dict[str, str]]:
        """The id and meta of the window centred on frame ``c``."""
        name = self.root.name
        return f"lidar/{name}/{c:06d}", {"sequence": name, "frame": str(c),
                                          "sensor_height_m": f"{self.sensor_height_m:.3f}",
                                          "extrinsic": self.height_source}

    def windows(self, size: int = 3, centres: list[int] | None = None) -> Iterator[SensorWindow]:
        return iter_windows(self.load_frame, len(self), size, self.describe, centres)
