"""Scan Context (G. Kim and A. Kim, "Scan Context: Egocentric Spatial Descriptor for Place Recognition within
3D Point Cloud Map", IROS 2018), the LiDAR-only baseline, written from the paper.

1. **Descriptor.** The bird's-eye plane around the sensor is cut into ``num_rings`` rings (radial bins of
   ``max_range / num_rings``) by ``num_sectors`` sectors (azimuth bins of ``360 / num_sectors`` degrees). Each
   bin holds the maximum point height in it (z plus the sensor's height above ground, so ground-level structure
   is positive; empty bins, and bins whose points all lie below ground, are 0). A yaw rotation of the vehicle
   by a whole number of sectors is then a circular shift of the columns.
2. **Ring key.** A rotation-invariant vector with one value per ring: the fraction of occupied bins in the ring
   (the paper's ||r||_0 / N_s), or optionally the ring's mean height. A kd-tree over ring keys proposes
   ``num_candidates`` (10) candidates.
3. **Distance.** For two descriptors, the mean over columns of (1 - cosine similarity) between corresponding
   columns, minimised over all circular column shifts; only columns non-empty in both are averaged (an empty
   column has no direction), and the distance is 1 when no column pair qualifies. The candidates are re-ranked
   by it. All shifts are searched at once (vectorised); no sector-key pre-alignment is needed at 60 sectors.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from gspr.eval.baselines.grid_index import GridIndex, query_and_candidates


@dataclass(frozen=True)
class ScanContextConfig:
    #: radial bins N_r (paper: 20).
    num_rings: int = 20
    #: azimuth bins N_s (paper: 60, i.e. 6 degrees each).
    num_sectors: int = 60
    #: points beyond this horizontal range are ignored, L_max (paper: 80 m).
    max_range_m: float = 80.0
    #: sensor height above ground added to z so bins hold heights above ground (Kim's code uses 2.0 m; the
    #: nuScenes LIDAR_TOP sits about 1.84 m up). Use 0 for points already in a ground-level ego frame.
    lidar_height_m: float = 2.0
    #: ring-key neighbours re-ranked by the full distance (paper: 10).
    num_candidates: int = 10
    #: "occupancy": fraction of non-empty bins per ring (the paper); "mean": mean bin height per ring.
    ring_key: Literal["occupancy", "mean"] = "occupancy"

    def __post_init__(self) -> None:
        for name in ("num_rings", "num_sectors", "num_candidates"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        if not self.max_range_m > 0:
            raise ValueError(f"max_range_m: expected a positive range, got {self.max_range_m}")
        if self.ring_key not in ("occupancy", "mean"):
            raise ValueError(f"ring_key: expected 'occupancy' or 'mean', got {self.ring_key!r}")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.num_rings, self.num_sectors)


def make_descriptor(points: np.ndarray, config: ScanContextConfig | None = None) -> np.ndarray:
    """(num_rings, num_sectors) float32 Scan Context of a point cloud (N, 3+) in the sensor frame (x forward,
    z up). Sector j covers azimuths [j, j + 1) * 360 / num_sectors degrees counter-clockwise from +x."""
    config = config or ScanContextConfig()
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points: expected shape (N, 3+), got {pts.shape}")
    xyz = pts[:, :3].astype(np.float64)
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    rng = np.hypot(xyz[:, 0], xyz[:, 1])
    keep = rng < config.max_range_m
    xyz, rng = xyz[keep], rng[keep]
    azimuth = np.mod(np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0])), 360.0)
    ring = np.minimum((rng * (config.num_rings / config.max_range_m)).astype(np.int64), config.num_rings - 1)
    sector = np.minimum((azimuth * (config.num_sectors / 360.0)).astype(np.int64), config.num_sectors - 1)
    desc = np.zeros(config.shape, dtype=np.float64)
    np.maximum.at(desc, (ring, sector), xyz[:, 2] + config.lidar_height_m)
    return desc.astype(np.float32)


def ring_key(descriptors: np.ndarray, config: ScanContextConfig | None = None) -> np.ndarray:
    """Rotation-invariant ring keys, (..., num_rings), of descriptors (..., num_rings, num_sectors)."""
    config = config or ScanContextConfig()
    d = np.asarray(descriptors, dtype=np.float32)
    if config.ring_key == "occupancy":
        return (d > 0).mean(axis=-1, dtype=np.float32)
    return d.mean(axis=-1)


def scan_context_distance(query: np.ndarray, candidates: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column-shift cosine distance of ``query`` (R, S) to each of ``candidates`` (m, R, S) (or one (R, S)).

    Returns (distances (m,) in [0, 2], shifts (m,)): ``np.roll(candidate, shift, axis=1)`` is the alignment that
    attains the distance, i.e. the candidate seen rotated by ``shift`` sectors counter-clockwise."""
    q, c = query_and_candidates(query, candidates, np.float32)
    q_norm = np.linalg.norm(q, axis=0)  # (S,)
    c_norm = np.linalg.norm(c, axis=1)  # (m, S)
    qn = q / np.where(q_norm > 0, q_norm, 1.0)
    cn = c / np.where(c_norm > 0, c_norm, 1.0)[:, None, :]
    s = q.shape[1]
    # rolled[s, j] = (j - s) mod S, so that column j of roll(c, s) is column rolled[s, j] of c
    rolled = (np.arange(s)[None, :] - np.arange(s)[:, None]) % s
    sim = np.einsum("rj,mrsj->msj", qn, cn[:, :, rolled], optimize=True)  # (m, shift, column)
    valid = (q_norm > 0)[None, None, :] & (c_norm > 0)[:, rolled]
    count = valid.sum(axis=-1)
    dist = np.where(count > 0, 1.0 - np.where(valid, sim, 0.0).sum(axis=-1) / np.maximum(count, 1), 1.0)
    shift = dist.argmin(axis=1)
    return dist[np.arange(dist.shape[0]), shift].astype(np.float32), shift.astype(np.int64)


class ScanContextIndex(GridIndex):
    """Database of Scan Context descriptors: ring-key kd-tree proposals re-ranked by the column-shift distance.
    Entries are numbered in insertion order; a search asks the kd-tree for max(num_candidates, k) of them."""

    def __init__(self, config: ScanContextConfig | None = None):
        self.config = config or ScanContextConfig()
        super().__init__(self.config.shape)
        self._tree: cKDTree | None = None

    def add(self, descriptors: np.ndarray) -> None:
        super().add(descriptors)
        self._tree = None

    def _rank(self, queries: np.ndarray, k: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        if self._tree is None:
            self._tree = cKDTree(ring_key(self._descriptors, self.config))
        m = min(max(self.config.num_candidates, k), len(self))
        _, cand = self._tree.query(ring_key(queries, self.config), k=m)
        cand = np.asarray(cand, dtype=np.int64).reshape(queries.shape[0], m)
        for q, c in zip(queries, cand, strict=True):
            yield c, scan_context_distance(q, self._descriptors[c])[0]


__all__ = ["ScanContextConfig", "ScanContextIndex", "make_descriptor", "ring_key", "scan_context_distance"]
