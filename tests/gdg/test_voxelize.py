from __future__ import annotations

import numpy as np
import pytest

from gspr.gdg.config import VoxelConfig
from gspr.gdg.voxelize import adaptive_size, count_voxels, cylindrical, partition, voxelize, voxelize_rows

from .conftest import SMALL_VOXELS, rows_from_polar


def loop_partition(cyl: np.ndarray, size: float, cfg: VoxelConfig) -> list[list[int]]:
    """The reference's point-by-point loop (spconv points_to_voxel), as a check on the vectorised one."""
    lo = np.array([cfg.theta_range_deg[0], cfg.rho_range_m[0], cfg.z_range_m[0]])
    hi = np.array([cfg.theta_range_deg[1], cfg.rho_range_m[1], cfg.z_range_m[1]])
    grid = np.round((hi - lo) / size).astype(int)
    voxel_of: dict[tuple, int] = {}
    members: list[list[int]] = []
    for i, p in enumerate(cyl):
        c = tuple(int(np.floor((p[j] - lo[j]) / size)) for j in range(3))
        if any(c[j] < 0 or c[j] >= grid[j] for j in range(3)):
            continue
        if c not in voxel_of:
            if len(members) >= cfg.max_voxels:
                continue
            voxel_of[c] = len(members)
            members.append([])
        if len(members[voxel_of[c]]) < cfg.max_per_voxel:
            members[voxel_of[c]].append(i)
    return members


def test_cylindrical_coordinates():
    cyl = cylindrical(np.array([[1.0, 0.0, 2.0], [0.0, 3.0, 0.0], [-1.0, 0.0, 0.0], [-1.0, -1e-12, 0.0]]))
    np.testing.assert_allclose(cyl[:, 0], [180.0, 270.0, 360.0 - 1e-4, 0.0], atol=1e-6)
    np.testing.assert_allclose(cyl[:, 1], [1.0, 3.0, 1.0, 1.0])
    np.testing.assert_allclose(cyl[:, 2], [2.0, 0.0, 0.0, 0.0])


def test_known_voxels_and_means():
    # three voxels at s = 1: cell A gets rows 0, 3; B gets 1, 4, 5; C gets 2. Nothing else.
    cells = [(10, 5, 2), (100, 20, 3), (200, 50, 10), (10, 5, 2), (100, 20, 3), (100, 20, 3)]
    rows = rows_from_polar(cells)
    cfg = VoxelConfig(target_voxels=3, sample_size=3)
    out = voxelize_rows(rows, cfg)
    assert out.voxel_size == 1.0 and out.voxel_count == 3 and out.padded == 0
    got = out.rows[np.argsort(out.rows[:, 3])]
    np.testing.assert_allclose(got[:, 3], [1.5, 2.0, (1 + 4 + 5) / 3])
    np.testing.assert_allclose(got[0, :3], rows[[0, 3], :3].mean(0), atol=1e-5)  # Cartesian member mean
    np.testing.assert_allclose(got[2, :3], rows[[1, 4, 5], :3].mean(0), atol=1e-5)


def test_cap_of_twenty_first_come():
    rows = rows_from_polar([(30, 7, 4)] * 25)
    out = voxelize_rows(rows, VoxelConfig(target_voxels=1, sample_size=1))
    assert out.voxel_count == 1
    assert out.rows[0, 3] == pytest.approx(np.mean(np.arange(20)))  # rows 0..19, not 20..24


def test_max_voxels_first_come():
    rows = rows_from_polar([(1, 1, 1), (2, 2, 2), (3, 3, 3), (1, 1, 1)])
    part = partition(cylindrical(rows[:, :3]), 1.0, VoxelConfig(max_voxels=2, target_voxels=2, sample_size=2))
    assert part.voxel_count == 2
    assert sorted(part.members[part.starts[0] : part.starts[0] + part.counts[0]].tolist()) == [0, 3]
    assert 2 not in part.members  # the third voxel came after the cap


def test_points_outside_range_dropped():
    rows = rows_from_polar([(5, 5, 5), (5, 130, 5), (5, 5, 30), (5, 5, -2)])
    part = partition(cylindrical(rows[:, :3]), 1.0, VoxelConfig())
    assert part.members.tolist() == [0]


def test_vectorised_partition_matches_reference_loop():
    rng = np.random.default_rng(3)
    xyz = np.column_stack([rng.normal(0, 8, 3000), rng.normal(0, 8, 3000), rng.uniform(-1, 6, 3000)])
    xyz[:500] = xyz[0] + rng.normal(0, 0.2, size=(500, 3))  # one crowded voxel region to exercise the cap
    cfg = VoxelConfig(max_voxels=700)
    cyl = cylindrical(xyz)
    for size in (1.0, 0.65, 1.95):
        part = partition(cyl, size, cfg)
        ref = loop_partition(cyl, size, cfg)
        got = [part.members[s : s + c].tolist() for s, c in zip(part.starts, part.counts)]
        assert got == ref
        assert count_voxels(cyl, size, cfg) == len(ref)


def test_adaptive_size_reaches_target(world):
    scene = world.scene_at(150.0, 150.0, 0.3, seed=1)
    cfg = VoxelConfig()
    cyl = cylindrical(scene.means)
    assert count_voxels(cyl, 1.0, cfg) < cfg.target_voxels  # so the size has to shrink
    size, count, capped = adaptive_size(cyl, cfg)
    assert size < 1.0 and not capped
    assert count <= cfg.target_voxels <= count_voxels(cyl, size - cfg.size_step, cfg)
    out = voxelize(scene, cfg)
    assert out.voxel_size == size and out.padded == cfg.target_voxels - count


def test_adaptive_size_grows_and_caps():
    rng = np.random.default_rng(0)
    dense = np.column_stack([rng.uniform(-100, 100, (60000, 2)), rng.uniform(0, 24, 60000)])
    rows = np.zeros((60000, 59), np.float32)
    rows[:, :3] = dense
    cfg = VoxelConfig(target_voxels=2000, sample_size=1000)
    size, count, capped = adaptive_size(cylindrical(dense), cfg)
    assert capped and size == cfg.max_size and count > cfg.target_voxels
    out = voxelize_rows(rows, cfg)
    assert out.padded == 0 and out.rows.shape == (1000, 59)


def test_sparse_scene_falls_back_and_pads():
    rows = rows_from_polar([(t, 3, 1) for t in range(0, 300, 3)])  # 100 voxels at s = 1, never the target
    out = voxelize_rows(rows, SMALL_VOXELS)
    assert out.voxel_size == 1.0 and out.voxel_count == 100 and out.padded == SMALL_VOXELS.target_voxels - 100
    assert out.rows.shape == (SMALL_VOXELS.sample_size, 59)
    assert set(np.unique(out.rows[:, 3])) <= set(range(100))  # every row is one of the s = 1 voxels


def test_deterministic_and_seeded(world):
    scene = world.scene_at(100.0, 120.0, 1.0, seed=4)
    a, b = voxelize(scene), voxelize(scene)
    assert a.rows.shape == (4096, 59) and a.rows.dtype == np.float32
    np.testing.assert_array_equal(a.rows, b.rows)
    c = voxelize(scene, VoxelConfig(seed=1))
    assert not np.array_equal(a.rows, c.rows)


def test_bad_input():
    with pytest.raises(ValueError, match="rows"):
        voxelize_rows(np.zeros((10, 58), np.float32))
    with pytest.raises(ValueError, match="no Gaussian"):
        voxelize_rows(rows_from_polar([(5, 5, 40)]))
    with pytest.raises(ValueError, match="sample_size"):
        VoxelConfig(target_voxels=100, sample_size=200)
