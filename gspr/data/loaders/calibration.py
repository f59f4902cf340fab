"""Reading poses, extrinsics and sensor heights from recordings, with errors that name the file and the line.

Every loader ends in the canonical ego frame of ``gspr.data.window`` (origin on the road below the vehicle
reference point, x forward, y left, z up); these helpers are the checks that keep a bad calibration from
silently moving the road away from z = 0.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gspr.data.ground import RoadCheck, road_height
from gspr.data.window import is_rigid

#: sensor heights outside this range are refused: no road vehicle carries its LiDAR lower or higher.
SENSOR_HEIGHT_RANGE_M = (0.5, 4.0)
#: largest pose or extrinsic text file read (a pose row is ~200 bytes: this is 80,000 of them)
MAX_TEXT_BYTES = 16 * 1024 * 1024
#: a pose farther than this from its world origin is refused (a drive's map spans kilometres, not 1e4 km)
MAX_POSE_TRANSLATION_M = 1e7


class CalibrationError(ValueError):
    """A pose, extrinsic or sensor height that cannot be used; the message names the file (and line)."""


def rows_to_transform(values: np.ndarray) -> np.ndarray:
    """12 row-major numbers of a 3 x 4 [R | t] -> 4 x 4."""
    T = np.eye(4)
    T[:3, :4] = np.asarray(values, dtype=np.float64).reshape(3, 4)
    return T


def _text(path: Path, name: str) -> str:
    size = path.stat().st_size
    if size > MAX_TEXT_BYTES:
        raise CalibrationError(f"{name}: {size} bytes, more than the {MAX_TEXT_BYTES} a calibration file may have")
    try:
        return path.read_text()
    except UnicodeDecodeError:
        raise CalibrationError(f"{name}: not a text file") from None


def read_pose_rows(path: Path, expected: int | None = None, shown: str | None = None) -> np.ndarray:
    """(F, 4, 4) poses from a text file of 12 numbers per line (KITTI's poses.txt layout); every pose must be
    rigid. ``expected`` is the number of scans the poses must match; ``shown`` names the file in errors
    (default: the path as given)."""
    path = Path(path)
    name = shown or str(path)
    if not path.is_file():
        raise CalibrationError(f"{name}: missing (one 3 x 4 pose per scan is required)")
    poses = []
    for number, line in enumerate(_text(path, name).splitlines(), start=1):
        if not line.strip():
            continue
        try:
            if "_" in line:  # float() reads "1_010.5" as 1010.5; no pose file writes that
                raise ValueError(line)
            values = np.array([float(v) for v in line.split()], dtype=np.float64)
        except ValueError:
            raise CalibrationError(f"{name}:{number}: not a row of numbers") from None
        if values.size != 12:
            raise CalibrationError(f"{name}:{number}: expected 12 numbers (a 3 x 4 pose), got {values.size}")
        T = rows_to_transform(values)
        if not is_rigid(T):
            raise CalibrationError(f"{name}:{number}: not a rigid transform (R must be a rotation, t finite)")
        if np.abs(T[:3, 3]).max() > MAX_POSE_TRANSLATION_M:
            raise CalibrationError(f"{name}:{number}: the position lies more than {MAX_POSE_TRANSLATION_M:g} m "
                                   "from the world origin")
        poses.append(T)
    if expected is not None and len(poses) != expected:
        raise CalibrationError(f"{name}: {len(poses)} poses for {expected} scans")
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


def read_extrinsic(path: Path, shown: str | None = None) -> np.ndarray:
    """A 4 x 4 LiDAR -> ego transform from ``path``: a text file of 12 or 16 numbers, or a JSON file holding
    a 4 x 4 list under ``lidar_to_ego`` or, as in a nuScenes frame.json, ``lidar.lidar2ego``. It must be rigid and
    lift the LiDAR by a plausible mounting height (``SENSOR_HEIGHT_RANGE_M``): the ego origin is on the road."""
    path = Path(path)
    name = shown or str(path)
    if not path.is_file():
        raise CalibrationError(f"{name}: extrinsic file not found")
    text = _text(path, name)
    if path.suffix == ".json":
        try:
            data = json.loads(text)
            value = data["lidar_to_ego"] if "lidar_to_ego" in data else data["lidar"]["lidar2ego"]
            T = np.asarray(value, dtype=np.float64)
        except (ValueError, KeyError, TypeError, RecursionError):
            raise CalibrationError(f"{name}: expected a 4 x 4 list under 'lidar_to_ego' or 'lidar.lidar2ego'") from None
        if T.shape != (4, 4):
            raise CalibrationError(f"{name}: the extrinsic must be 4 x 4, got shape {T.shape}")
    else:
        try:
            values = np.array(text.split(), dtype=np.float64)
        except ValueError:
            raise CalibrationError(f"{name}: not a list of numbers") from None
        if values.size not in (12, 16):
            raise CalibrationError(f"{name}: expected 12 (3 x 4) or 16 (4 x 4) numbers, got {values.size}")
        T = rows_to_transform(values[:12])
        if values.size == 16 and not np.allclose(values[12:], [0, 0, 0, 1]):
            raise CalibrationError(f"{name}: the last row of a 4 x 4 extrinsic must be 0 0 0 1")
    if not is_rigid(T):
        raise CalibrationError(f"{name}: the extrinsic is not a rigid transform")
    check_sensor_height(T[2, 3], f"{name} (the LiDAR's height above the road, row 3 column 4)")
    return T


def check_sensor_height(height_m: float, source: str) -> float:
    """``height_m`` when it is a plausible mounting height, else a CalibrationError naming ``source``."""
    lo, hi = SENSOR_HEIGHT_RANGE_M
    if not np.isfinite(height_m) or not lo <= height_m <= hi:
        raise CalibrationError(f"{source}: sensor height {height_m} m is outside {lo}-{hi} m")
    return float(height_m)


def height_transform(height_m: float) -> np.ndarray:
    """The sensor -> ego transform of a level sensor ``height_m`` above the road, axes already x forward, y left."""
    T = np.eye(4)
    T[2, 3] = height_m
    return T


def estimate_sensor_height(xyz: np.ndarray, ring_m: tuple[float, float] = (3.0, 20.0),
                           bin_m: float = 0.02) -> float | None:
    """The sensor's height above the road from one scan in the sensor frame (z up): the densest height among
    the low returns 3-20 m away, which on a road is the ground. None when too few returns lie there."""
    lo, hi = SENSOR_HEIGHT_RANGE_M
    below = road_height(xyz, RoadCheck(ring_m=ring_m, z_range_m=(-hi, -lo), bin_m=bin_m, min_fraction=0.0))
    return None if below is None else -below
