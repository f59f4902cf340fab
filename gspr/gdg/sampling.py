"""Spatial sampling priorities: which voxels a scene keeps, decided by where they are, not by the scene's bits.

GSPR keeps random subsets twice: 4096 (or 8192) of the voxels, then 1/4 and 1/16 of the points in the network's
poolings. Seeding those draws from a hash of the scene's bytes makes a scene reproducible, but any change of a
single bit (1 mm of LiDAR jitter, another CPU's rounding of a fit) draws entirely different subsets, and with only
a hundred points left after the second pooling the descriptor moves as far as it does between places 4 m apart.

Here each point gets a priority from the cells it falls in: a hash of its position quantised at ``coarse_m``,
ties broken by a hash at ``fine_m``. A subset is the points of lowest priority. The subset is as spread as a
uniform random one, but a point keeps its rank while it stays in its cell, so a small perturbation swaps only the
few points that cross a cell boundary, and a reordering of the rows changes nothing.

Voxel means move, though: one member crossing a voxel's boundary moves the mean by centimetres, enough to cross
the tie-break's cells. On a fixed voxel grid a voxel has a better name, its cell: :func:`cell_priorities` ranks
voxel means by a hash of the cylindrical cell they lie in (a voxel's mean always lies in its own cell), so a voxel
keeps its rank under any perturbation that keeps it non-empty.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_MASK64 = np.uint64(0xFFFFFFFFFFFFFFFF)


@dataclass(frozen=True)
class SpatialPriority:
    coarse_m: float = 0.5  # cell of the primary hash: a point must move this far to change rank
    fine_m: float = 0.05  # cell of the tie-break inside a coarse cell


def _mix(x: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser on uint64: a well-spread hash of each value."""
    with np.errstate(over="ignore"):
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def _cell_hash(xyz: np.ndarray, size_m: float, seed: int) -> np.ndarray:
    cells = np.floor(np.asarray(xyz, dtype=np.float64) / size_m).astype(np.int64).view(np.uint64)
    h = _mix(np.full(cells.shape[0], np.uint64((seed * 0x9E3779B97F4A7C15 + 1) & 0xFFFFFFFFFFFFFFFF), dtype=np.uint64))
    with np.errstate(over="ignore"):
        for axis in range(3):
            h = _mix(h ^ (cells[:, axis] + np.uint64(0x9E3779B97F4A7C15)))
    return h


def priorities(xyz: np.ndarray, seed: int = 0, config: SpatialPriority = SpatialPriority()) -> np.ndarray:
    """(N,) uint64 priority of each point: the coarse cell's hash in the high half, the fine cell's in the low."""
    coarse = _cell_hash(xyz, config.coarse_m, seed) & np.uint64(0xFFFFFFFF00000000)
    fine = _cell_hash(xyz, config.fine_m, seed + 0x5BD1E995) >> np.uint64(32)
    return coarse | fine


def cell_priorities(keys: np.ndarray, seed: int = 0) -> np.ndarray:
    """(V,) uint64 priority of each voxel from its integer cell key (gspr.gdg.voxelize.cell_keys)."""
    h = _mix(np.full(keys.shape[0], np.uint64((seed * 0x9E3779B97F4A7C15 + 7) & 0xFFFFFFFFFFFFFFFF), dtype=np.uint64))
    with np.errstate(over="ignore"):
        return _mix(h ^ (np.asarray(keys, dtype=np.int64).view(np.uint64) + np.uint64(0x9E3779B97F4A7C15)))


def lowest_of(priority: np.ndarray, count: int) -> np.ndarray:
    """Indices of the ``count`` entries of lowest ``priority``, in priority order (ties by index)."""
    if count > priority.shape[0]:
        raise ValueError(f"count: {count} points asked of {priority.shape[0]}")
    return np.argsort(priority, kind="stable")[:count]


def lowest(xyz: np.ndarray, count: int, seed: int = 0, config: SpatialPriority = SpatialPriority()) -> np.ndarray:
    """Indices of the ``count`` points of lowest priority, in priority order (ties by index)."""
    if count > xyz.shape[0]:
        raise ValueError(f"count: {count} points asked of {xyz.shape[0]}")
    return lowest_of(priorities(xyz, seed, config), count)
