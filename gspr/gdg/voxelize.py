"""Cylindrical voxelisation of a Gaussian scene into GSPR's fixed-size input rows.

The partition follows the spconv-style ``points_to_voxel`` that GSPR uses: cell index ``floor((p - lo) / s)``
on (azimuth, radius, z), grid ``round((hi - lo) / s)`` cells per axis, points outside dropped, voxels created
in row order up to ``max_voxels`` and the first ``max_per_voxel`` members of each kept. Each voxel becomes the
mean of its members' 59 raw values, with xyz in Cartesian metres. Everything is vectorised over Gaussians.

Deviations from the reference, all below float rounding or cosmetic:
- the adaptive size is ``initial + k * step`` for an integer k instead of a running float sum;
- member xyz is averaged from the input's Cartesian values rather than converted back from the polar ones;
- the random draws use one NumPy generator seeded from ``VoxelConfig.seed`` and a hash of the rows, so a
  scene always gives the same output (the reference uses the global NumPy state); or, with
  ``VoxelConfig.sampling = "spatial"``, no draws at all: voxels are kept by spatial priority
  (gspr.gdg.sampling), so a slightly perturbed scene keeps nearly the same voxels.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from gspr.gdg.config import VoxelConfig
from gspr.gdg.sampling import SpatialPriority, cell_priorities, lowest, lowest_of
from gspr.mgs.scene import ROW_WIDTH, GaussianScene

#: azimuth exactly 360 (atan2 = +pi) is moved just inside the range, as the reference does.
_THETA_WRAP_EPS_DEG = 1e-4


@dataclass(frozen=True)
class VoxelisedScene:
    """GSPR input rows and how they were made."""

    rows: np.ndarray  # (sample_size, 59) float32 voxel means, shuffled
    voxel_size: float  # the adaptive edge s that was used
    voxel_count: int  # voxels at that size (before subsetting or padding)
    padded: int  # rows of the target_voxels pool that came from the initial-size grid


@dataclass(frozen=True)
class Partition:
    """Voxel membership at one cell size: ``members`` are row indices grouped by voxel (first-come order)."""

    members: np.ndarray  # (M,) int64 row indices, voxel by voxel, file order inside a voxel
    starts: np.ndarray  # (V,) int64 offset of each voxel's first member in ``members``
    counts: np.ndarray  # (V,) int64 members per voxel, each <= max_per_voxel

    @property
    def voxel_count(self) -> int:
        return int(self.counts.shape[0])


def cylindrical(xyz: np.ndarray) -> np.ndarray:
    """(N, 3) Cartesian -> (N, 3) float64 (theta = 180 + atan2(y, x) in degrees, rho, z)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    theta = 180.0 + np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
    theta = np.where(theta == 360.0, theta - _THETA_WRAP_EPS_DEG, theta)
    rho = np.hypot(xyz[:, 0], xyz[:, 1])
    return np.stack([theta, rho, xyz[:, 2]], axis=1)


def _voxel_keys(cyl: np.ndarray, size: float, config: VoxelConfig) -> tuple[np.ndarray, np.ndarray]:
    """Row indices inside the grid and their flat cell keys."""
    lo = np.array([config.theta_range_deg[0], config.rho_range_m[0], config.z_range_m[0]])
    hi = np.array([config.theta_range_deg[1], config.rho_range_m[1], config.z_range_m[1]])
    grid = np.round((hi - lo) / size).astype(np.int64)
    cell = np.floor((cyl - lo) / size).astype(np.int64)
    inside = np.all((cell >= 0) & (cell < grid), axis=1)
    rows = np.flatnonzero(inside)
    cell = cell[rows]
    keys = (cell[:, 0] * grid[1] + cell[:, 1]) * grid[2] + cell[:, 2]
    return rows, keys


def cell_keys(xyz: np.ndarray, size: float, config: VoxelConfig) -> np.ndarray:
    """(N,) int64 flat key of the cell of edge ``size`` each point lies in (-1 outside the grid). A voxel's mean
    lies in its own cell, so this names the voxel a mean came from."""
    keys = np.full(np.asarray(xyz).shape[0], -1, dtype=np.int64)
    inside, k = _voxel_keys(cylindrical(xyz), size, config)
    keys[inside] = k
    return keys


def count_voxels(cyl: np.ndarray, size: float, config: VoxelConfig) -> int:
    """Voxels the partition at ``size`` creates (capped at max_voxels), without building it."""
    _, keys = _voxel_keys(cyl, size, config)
    return min(int(np.unique(keys).shape[0]), config.max_voxels)


def partition(cyl: np.ndarray, size: float, config: VoxelConfig) -> Partition:
    """First-come voxel membership at cell edge ``size`` (the reference's point-by-point loop, vectorised)."""
    rows, keys = _voxel_keys(cyl, size, config)
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    # voxel id = rank of the voxel's first appearance in row order
    rank = np.empty(first.shape[0], dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(first.shape[0])
    voxel = rank[inverse.reshape(-1)]
    kept = voxel < config.max_voxels
    rows, voxel = rows[kept], voxel[kept]
    order = np.argsort(voxel, kind="stable")  # stable: row order inside each voxel
    rows, voxel = rows[order], voxel[order]
    counts_all = np.bincount(voxel, minlength=min(first.shape[0], config.max_voxels))
    starts_all = np.cumsum(counts_all) - counts_all
    within = np.arange(rows.shape[0]) - starts_all[voxel]
    capped = within < config.max_per_voxel
    counts = np.minimum(counts_all, config.max_per_voxel)
    return Partition(members=rows[capped], starts=np.cumsum(counts) - counts, counts=counts)


def voxel_means(rows: np.ndarray, part: Partition) -> np.ndarray:
    """(V, 59) mean of every voxel's members over all 59 raw values (MeanVFE)."""
    if part.voxel_count == 0:
        return np.zeros((0, rows.shape[1]), dtype=np.float32)
    sums = np.add.reduceat(rows[part.members].astype(np.float64), part.starts, axis=0)
    return (sums / part.counts[:, None]).astype(np.float32)


def adaptive_size(cyl: np.ndarray, config: VoxelConfig) -> tuple[float, int, bool]:
    """The reference's search for the edge s: shrink by one step while there are fewer than target_voxels,
    then grow while there are more. Returns (s, voxel count at s, whether the max_size cap was hit)."""
    step = 0
    initial_count = count_voxels(cyl, config.initial_size, config)
    count = initial_count

    def size_of(k: int) -> float:
        return round(config.initial_size + k * config.size_step, 10)

    while count < config.target_voxels:
        step -= 1
        if size_of(step) <= config.min_size:
            return config.initial_size, initial_count, False
        count = count_voxels(cyl, size_of(step), config)
    while count > config.target_voxels:
        step += 1
        if size_of(step) >= config.max_size:
            return config.max_size, count_voxels(cyl, config.max_size, config), True
        count = count_voxels(cyl, size_of(step), config)
    return size_of(step), count, False


def scene_seed(rows: np.ndarray, seed: int) -> np.random.Generator:
    """A generator seeded from ``seed`` and the bytes of ``rows``: the same scene always draws the same."""
    digest = hashlib.blake2b(np.ascontiguousarray(rows).tobytes(), digest_size=8).digest()
    return np.random.default_rng([seed, int.from_bytes(digest, "little")])


def voxelize_rows(rows: np.ndarray, config: VoxelConfig | None = None) -> VoxelisedScene:
    """(N, 59) Gaussian rows -> ``config.sample_size`` voxel-mean rows."""
    config = config or VoxelConfig()
    rows = np.asarray(rows)
    if rows.ndim != 2 or rows.shape[1] != ROW_WIDTH:
        raise ValueError(f"rows: expected shape (N, {ROW_WIDTH}), got {rows.shape}")
    rows = rows.astype(np.float32, copy=False)
    if not np.all(np.isfinite(rows[:, :3])):
        raise ValueError("rows: xyz contains non-finite values")
    cyl = cylindrical(rows[:, :3])
    base = partition(cyl, config.initial_size, config)
    if base.voxel_count == 0:
        raise ValueError("rows: no Gaussian lies inside the cylindrical voxel range")
    if config.adaptive:
        size, _, capped = adaptive_size(cyl, config)
    else:  # one fixed grid: a perturbation cannot flip the whole partition to the next cell size
        size, capped = config.initial_size, base.voxel_count > config.target_voxels
    chosen = base if size == config.initial_size else partition(cyl, size, config)
    voxels = voxel_means(rows, chosen)
    base_voxels = voxel_means(rows, base)
    if config.sampling in ("spatial", "cell"):
        sample = _spatial_sample(voxels, base_voxels, capped, config)
    else:
        sample = _hashed_sample(voxels, base_voxels, capped, config, scene_seed(rows, config.seed))
    return VoxelisedScene(
        rows=np.ascontiguousarray(sample),
        voxel_size=size,
        voxel_count=chosen.voxel_count,
        padded=max(config.target_voxels - min(voxels.shape[0], config.target_voxels), 0),
    )


def _hashed_sample(voxels: np.ndarray, base_voxels: np.ndarray, capped: bool, config: VoxelConfig,
                   rng: np.random.Generator) -> np.ndarray:
    """GSPR's draws: a random target_voxels subset when capped, padding from the initial-size grid, then a
    random sample_size of the shuffled pool."""
    if capped:
        voxels = voxels[rng.permutation(voxels.shape[0])[: config.target_voxels]]
    shortfall = config.target_voxels - voxels.shape[0]
    if shortfall < base_voxels.shape[0]:
        extra = rng.permutation(base_voxels.shape[0])[:shortfall]
    else:
        extra = rng.choice(base_voxels.shape[0], size=shortfall, replace=True)
    pool = np.concatenate([voxels, base_voxels[extra]], axis=0)
    pool = pool[rng.permutation(pool.shape[0])]
    return pool[rng.choice(pool.shape[0], size=config.sample_size, replace=False)]


def _spatial_sample(voxels: np.ndarray, base_voxels: np.ndarray, capped: bool, config: VoxelConfig) -> np.ndarray:
    """The same pool by spatial priority instead of draws; rows come out in priority order, so any prefix (the
    model's ``points``) is itself a spread subset."""
    def pick(v: np.ndarray, count: int, seed: int) -> np.ndarray:
        if config.sampling == "cell":  # a fixed grid (checked by VoxelConfig): every row is named by its cell
            return lowest_of(cell_priorities(cell_keys(v[:, :3], config.initial_size, config), seed), count)
        return lowest(v[:, :3], count, seed, SpatialPriority(*config.priority_cells_m))

    if capped:
        voxels = voxels[pick(voxels, config.target_voxels, config.seed)]
    shortfall = config.target_voxels - voxels.shape[0]
    order = pick(base_voxels, base_voxels.shape[0], config.seed + 1)
    extra = np.resize(order, shortfall) if shortfall > 0 else order[:0]  # repeats only when the grid is short
    pool = np.concatenate([voxels, base_voxels[extra]], axis=0)
    return pool[pick(pool, config.sample_size, config.seed + 2)]


def voxelize(scene: GaussianScene, config: VoxelConfig | None = None) -> VoxelisedScene:
    """Voxelise a fitted MGS scene; see :func:`voxelize_rows`."""
    if len(scene) == 0:
        raise ValueError("scene: has no Gaussians")
    return voxelize_rows(scene.rows(), config)
