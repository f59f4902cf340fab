"""A place's compact local map: the window's static, non-ground LiDAR structure, voxelised and quantised.

This is what a map stores next to a place's descriptor so that a query can be registered against it. The points
are in the current frame's canonical ego frame (origin on the road below the vehicle, x forward, y left, z up),
so a registration's transform is directly the query's pose in the place's frame. Ground points are dropped
(a flat road constrains neither heading nor position along the street), as are the sensor's near field and
everything inside vehicle, person and cycle boxes (they move between visits).

Byte encoding (little endian), version 1::

    magic  b"GSPG"   4 bytes
    version          u8   (1)
    reserved         u8   (0)
    voxel size       u16  millimetres
    point count      u32
    crc32            u32  of the point payload
    payload          count x 3 int16, centimetres (x, y, z)

A blob that does not match this exactly (magic, version, length, checksum, finite sizes) is refused with
``GeometryDecodeError``, so a corrupt row is reported, never registered.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gspr.data.window import SensorWindow
from gspr.mgs.prior import GroundConfig, near_keep, object_boxes, outside_boxes, split_ground
from gspr.mgs.projection import transform_points

MAGIC = b"GSPG"
VERSION = 1
_HEADER = struct.Struct("<4sBBHII")
#: int16 centimetres reach +-327.67 m; points are kept well inside that
_CM_LIMIT = 32767


class GeometryDecodeError(ValueError):
    """A stored geometry blob that is not a valid encoding (truncated, wrong magic or version, bad checksum)."""


@dataclass(frozen=True)
class GeometryConfig:
    """How a window becomes a local map; defaults keep a sim or nuScenes window under the 64 KB budget."""

    #: voxel edge in metres; grown (up to ``max_voxel_m``) when the cloud would exceed ``max_points``
    voxel_m: float = 0.3
    max_voxel_m: float = 0.5
    #: horizontal range kept around the vehicle (far returns are sparse and register poorly)
    max_range_m: float = 50.0
    #: height band kept above the road (z in the ego frame)
    min_z_m: float = -1.0
    max_z_m: float = 12.0
    near_radius_m: float = 2.0
    box_scale: float = 1.3
    ground: GroundConfig = field(default_factory=GroundConfig)
    #: "current": the current frame's sweep only (its points need no odometry, so a pose error in the window's
    #: relative poses cannot smear the map); "all": every frame of the window, aggregated with those poses
    frames: Literal["current", "all"] = "current"
    #: 6 bytes per point: 10,000 points is 60 KB plus a 16-byte header, within the 64 KB budget
    max_points: int = 10_000

    def __post_init__(self) -> None:
        if not 0 < self.voxel_m <= self.max_voxel_m:
            raise ValueError(f"voxel_m: expected 0 < voxel_m <= max_voxel_m, got {self.voxel_m}, {self.max_voxel_m}")
        if not 0 < self.max_range_m < _CM_LIMIT / 100.0 / np.sqrt(2):
            raise ValueError(f"max_range_m: expected a range within int16 centimetres, got {self.max_range_m}")
        if not -300 < self.min_z_m < self.max_z_m < 300:
            raise ValueError(f"min_z_m, max_z_m: expected -300 < min < max < 300, got {self.min_z_m}, {self.max_z_m}")
        if self.frames not in ("current", "all"):
            raise ValueError(f"frames: expected 'current' or 'all', got {self.frames!r}")
        if self.max_points < 1:
            raise ValueError(f"max_points: expected a positive count, got {self.max_points}")


@dataclass(frozen=True)
class LocalMap:
    """Points (N, 3) float32 in metres, ego frame of the place's current frame, and the voxel size used."""

    points: np.ndarray
    voxel_m: float

    def __len__(self) -> int:
        return int(self.points.shape[0])


def voxel_centroids(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Mean of the points in each occupied voxel, in a deterministic (sorted voxel key) order."""
    if points.shape[0] == 0:
        return np.zeros((0, 3), np.float64)
    key = np.floor(points / voxel_m).astype(np.int64)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    m = counts.shape[0]
    sums = np.stack([np.bincount(inverse, points[:, j], minlength=m) for j in range(3)], axis=1)
    return sums / counts[:, None]


def window_points(window: SensorWindow, config: GeometryConfig) -> np.ndarray:
    """The window's static non-ground LiDAR points (N, 3) float64 in the current frame's ego frame."""
    kept = []
    for i, frame in enumerate(window.frames):
        if config.frames == "current" and i != window.current:
            continue
        if frame.lidar.shape[0] == 0:
            continue
        ego = frame.lidar_in_ego()[near_keep(frame.lidar[:, :3], config.near_radius_m)]
        ego = ego[outside_boxes(ego, object_boxes(frame.boxes), config.box_scale)]
        kept.append(transform_points(window.frame_to_current(i), ego))
    if not kept:
        return np.zeros((0, 3), np.float64)
    points = np.concatenate(kept)
    points = points[np.all(np.isfinite(points), axis=1)]
    if points.shape[0] == 0:
        return points
    points = points[~split_ground(points, config.ground).ground]
    inside = (np.hypot(points[:, 0], points[:, 1]) <= config.max_range_m) \
        & (points[:, 2] >= config.min_z_m) & (points[:, 2] <= config.max_z_m)
    return points[inside]


def local_map_from_points(points: np.ndarray, config: GeometryConfig) -> LocalMap:
    """Voxelise ego-frame points, growing the voxel until ``max_points`` fit; beyond ``max_voxel_m`` the
    farthest voxels are dropped (near structure registers best)."""
    voxel = config.voxel_m
    cells = voxel_centroids(points, voxel)
    while cells.shape[0] > config.max_points and voxel < config.max_voxel_m:
        voxel = min(voxel * 1.2, config.max_voxel_m)
        cells = voxel_centroids(points, voxel)
    if cells.shape[0] > config.max_points:
        order = np.argsort(np.hypot(cells[:, 0], cells[:, 1]), kind="stable")
        cells = cells[np.sort(order[: config.max_points])]
    return LocalMap(quantise(cells), float(voxel))


def extract_geometry(window: SensorWindow, config: GeometryConfig | None = None) -> LocalMap:
    """The local map of a window (database place or query): static non-ground structure, voxelised."""
    config = config or GeometryConfig()
    return local_map_from_points(window_points(window, config), config)


def quantise(points: np.ndarray) -> np.ndarray:
    """Points rounded to the centimetre grid the encoding stores (so encode/decode is lossless)."""
    cm = np.clip(np.rint(np.asarray(points, np.float64) * 100.0), -_CM_LIMIT, _CM_LIMIT)
    return (cm / 100.0).astype(np.float32)


def encode_geometry(local_map: LocalMap) -> bytes:
    """The versioned byte form of a local map (see the module docstring)."""
    pts = np.asarray(local_map.points, np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(pts)):
        raise ValueError("points: expected finite coordinates")
    cm = np.rint(pts * 100.0)
    if np.any(np.abs(cm) > _CM_LIMIT):
        raise ValueError("points: a coordinate lies beyond int16 centimetres (+-327 m)")
    payload = cm.astype("<i2").tobytes()
    voxel_mm = int(round(local_map.voxel_m * 1000.0))
    if not 0 < voxel_mm < 65536:
        raise ValueError(f"voxel_m: expected a size in (0, 65.5) m, got {local_map.voxel_m}")
    header = _HEADER.pack(MAGIC, VERSION, 0, voxel_mm, pts.shape[0], zlib.crc32(payload))
    return header + payload


def decode_geometry(blob: bytes) -> LocalMap:
    """Strictly decode a geometry blob; any mismatch raises ``GeometryDecodeError`` naming what is wrong."""
    if not isinstance(blob, (bytes, bytearray, memoryview)):
        raise GeometryDecodeError(f"geometry: expected bytes, got {type(blob).__name__}")
    blob = bytes(blob)
    if len(blob) < _HEADER.size:
        raise GeometryDecodeError(f"geometry: {len(blob)} bytes is shorter than the {_HEADER.size}-byte header")
    magic, version, reserved, voxel_mm, count, crc = _HEADER.unpack_from(blob)
    if magic != MAGIC:
        raise GeometryDecodeError(f"geometry: bad magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise GeometryDecodeError(f"geometry: unsupported version {version}, this build reads {VERSION}")
    if reserved != 0 or voxel_mm == 0:
        raise GeometryDecodeError("geometry: malformed header (reserved byte or voxel size)")
    expected = _HEADER.size + 6 * count
    if len(blob) != expected:
        raise GeometryDecodeError(f"geometry: {len(blob)} bytes, header says {count} points ({expected} bytes)")
    payload = blob[_HEADER.size:]
    if zlib.crc32(payload) != crc:
        raise GeometryDecodeError("geometry: checksum mismatch (corrupt payload)")
    cm = np.frombuffer(payload, dtype="<i2").reshape(count, 3)
    return LocalMap((cm.astype(np.float64) / 100.0).astype(np.float32), voxel_mm / 1000.0)


__all__ = ["GeometryConfig", "GeometryDecodeError", "LocalMap", "decode_geometry", "encode_geometry",
           "extract_geometry", "local_map_from_points", "quantise", "window_points"]
