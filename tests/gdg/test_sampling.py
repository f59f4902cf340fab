"""Spatial sampling priorities (gspr.gdg.sampling) and the stable voxel and pooling subsets built on them."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from gspr.gdg.config import VoxelConfig, preset
from gspr.gdg.model import GDGModel
from gspr.gdg.sampling import lowest, priorities
from gspr.gdg.voxelize import voxelize_rows
from gspr.mgs.scene import ROW_WIDTH


def _cloud(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform([-40, -40, 0], [40, 40, 6], (n, 3))


def test_a_small_perturbation_keeps_nearly_the_same_subset():
    xyz = _cloud(20000)
    moved = xyz + np.random.default_rng(1).normal(0, 0.01, xyz.shape)
    a, b = set(lowest(xyz, 2000).tolist()), set(lowest(moved, 2000).tolist())
    assert len(a & b) / 2000 > 0.9
    # a draw seeded from the points' bytes would share only ~10 % (2000 of 20000 at random)
    seeded = [set(np.random.default_rng(abs(hash(p.tobytes())) % 2**32).permutation(20000)[:2000].tolist())
              for p in (xyz, moved)]
    assert len(seeded[0] & seeded[1]) / 2000 < 0.2


def test_row_order_does_not_matter_and_values_are_fixed():
    xyz = _cloud(5000)
    perm = np.random.default_rng(2).permutation(5000)
    assert set(perm[lowest(xyz[perm], 500)].tolist()) == set(lowest(xyz, 500).tolist())
    # the same cells give the same priorities on any machine: integer hashing of floor(x / cell)
    assert priorities(np.array([[0.0, 0.0, 0.0], [1.26, -3.36, 0.22]]), seed=3).tolist() == \
        priorities(np.array([[0.01, 0.02, 0.03], [1.27, -3.37, 0.21]]), seed=3).tolist()


def test_spatial_subset_is_spread_like_a_random_one():
    xyz = _cloud(40000)
    keep = xyz[lowest(xyz, 4000)]
    counts, _, _ = np.histogram2d(keep[:, 0], keep[:, 1], bins=4, range=[[-40, 40], [-40, 40]])
    assert counts.min() > 0.8 * 4000 / 16


def _rows(xyz: np.ndarray) -> np.ndarray:
    rows = np.zeros((xyz.shape[0], ROW_WIDTH), dtype=np.float32)
    rows[:, :3] = xyz
    rows[:, 3:6] = -2.0
    rows[:, 6] = 1.0
    return rows


def test_spatial_voxelisation_is_stable_under_jitter():
    xyz = _cloud(60000)
    cfg = VoxelConfig(sampling="spatial")
    a = voxelize_rows(_rows(xyz), cfg).rows
    b = voxelize_rows(_rows(xyz + np.random.default_rng(3).normal(0, 0.01, xyz.shape)), cfg).rows
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(a[:2048, :3]).query(b[:2048, :3])
    assert np.mean(dist < 0.05) > 0.8
    hashed = VoxelConfig()
    c = voxelize_rows(_rows(xyz), hashed).rows
    d = voxelize_rows(_rows(xyz + np.random.default_rng(3).normal(0, 0.01, xyz.shape)), hashed).rows
    dist, _ = cKDTree(c[:2048, :3]).query(d[:2048, :3])
    assert np.mean(dist < 0.05) < 0.5  # what the spatial order fixes


def test_spatial_pooling_is_deterministic_and_the_same_at_every_heading():
    cfg = dataclasses.replace(preset("fast-cpu"), pool_order="spatial", pool_draws=2, points=512,
                              channels=(8, 8, 16, 16), position_hidden=16, heads=2, ffn=16, clusters=4,
                              descriptor_dim=16, neighbours=8, voxel=VoxelConfig(sample_size=512, target_voxels=1024))
    torch.manual_seed(0)
    model = GDGModel(cfg)
    rows = _rows(_cloud(512)).astype(np.float32)
    a = model.describe(rows[None])
    perm = np.random.default_rng(4).permutation(512)
    b = model.describe(rows[perm][None])
    np.testing.assert_allclose(a, b, atol=1e-5)  # row order changes nothing
    orders = model._spatial_orders(torch.from_numpy(rows), 0, 128, 32)
    assert len(set(orders[0].tolist())) == 128 and set(orders[1].tolist()) <= set(range(128))


def test_centred_clouds_ignore_a_shift_in_x_and_y():
    cfg = dataclasses.replace(preset("fast-cpu"), centre_xy=True, pool_draws=1, points=512, channels=(8, 8, 16, 16),
                              position_hidden=16, heads=2, ffn=16, clusters=4, descriptor_dim=16, neighbours=8,
                              voxel=VoxelConfig(sample_size=512, target_voxels=1024))
    torch.manual_seed(0)
    model = GDGModel(cfg)
    rows = _rows(_cloud(512)).astype(np.float32)
    shifted = rows.copy()
    shifted[:, :2] += np.array([6.0, -9.0], dtype=np.float32)
    np.testing.assert_allclose(model.describe(rows[None]), model.describe(shifted[None]), atol=1e-4)
    plain = GDGModel(dataclasses.replace(cfg, centre_xy=False))
    plain.load_state_dict(model.state_dict())
    assert np.abs(plain.describe(rows[None]) - plain.describe(shifted[None])).max() > 1e-3


def _cell_voxel_config(**kw) -> VoxelConfig:
    return VoxelConfig(sampling="cell", adaptive=False, initial_size=0.9, **kw)


def test_cell_sampling_keeps_a_voxel_rank_while_the_voxel_stays():
    from gspr.gdg.sampling import cell_priorities
    from gspr.gdg.voxelize import cell_keys

    cfg = _cell_voxel_config()
    xyz = _cloud(3000)
    keys = cell_keys(xyz, 0.9, cfg)
    assert keys.min() >= 0 and keys.dtype == np.int64
    # a mean that moves inside its cell keeps the key, so the priority, bit for bit
    moved = xyz + np.random.default_rng(5).normal(0, 0.005, xyz.shape)
    same = keys == cell_keys(moved, 0.9, cfg)
    assert same.mean() > 0.9
    pa, pb = cell_priorities(keys, 4), cell_priorities(cell_keys(moved, 0.9, cfg), 4)
    assert np.array_equal(pa[same], pb[same]) and not np.array_equal(pa[~same], pb[~same])
    assert cell_keys(np.array([[0.0, 0.0, 50.0]]), 0.9, cfg).tolist() == [-1]  # above the grid


def test_cell_voxelisation_is_more_stable_under_jitter_than_the_spatial_one():
    from scipy.spatial import cKDTree

    xyz = _cloud(60000)
    jittered = xyz + np.random.default_rng(3).normal(0, 0.01, xyz.shape)

    def kept(cfg: VoxelConfig) -> float:
        a = voxelize_rows(_rows(xyz), cfg).rows
        b = voxelize_rows(_rows(jittered), cfg).rows
        dist, _ = cKDTree(a[:, :3]).query(b[:, :3])
        return float(np.mean(dist < 0.05))

    cell = kept(_cell_voxel_config())
    spatial = kept(VoxelConfig(sampling="spatial", adaptive=False, initial_size=0.9))
    assert cell > 0.9 and cell > spatial  # measured 0.93 against 0.92 (and 0.34 for the hashed draws)


def test_cell_order_needs_a_fixed_grid_and_takes_the_whole_voxel_sample():
    import pytest

    with pytest.raises(ValueError, match="sampling 'cell'"):
        VoxelConfig(sampling="cell")  # adaptive by default
    base = preset("fast-cpu")
    with pytest.raises(ValueError, match="pool_order 'cell'"):
        dataclasses.replace(base, pool_order="cell")  # the shipped voxel stage is adaptive
    cfg = dataclasses.replace(base, pool_order="cell", pool_draws=2, points=512, channels=(8, 8, 16, 16),
                              position_hidden=16, heads=2, ffn=16, clusters=4, descriptor_dim=16, neighbours=8,
                              voxel=_cell_voxel_config(sample_size=1024, target_voxels=1024))
    assert cfg.input_rows == 1024 and dataclasses.replace(cfg, pool_order="spatial").input_rows == 512
    torch.manual_seed(0)
    model = GDGModel(cfg).eval()
    rows = _rows(_cloud(1024)).astype(np.float32)
    with pytest.raises(ValueError, match=r"\(B, 1024, "):
        model.describe(rows[None, :512])
    a = model.describe(rows[None])
    perm = np.random.default_rng(6).permutation(1024)
    np.testing.assert_allclose(a, model.describe(rows[perm][None]), atol=1e-5)  # row order changes nothing
    # each draw keeps its own rows of the sample: the draws' first subsets differ
    first = [set(model._spatial_orders(torch.from_numpy(rows), d, 128, 32)[0].tolist()) for d in range(2)]
    assert len(first[0]) == 512 and len(first[0] & first[1]) < 400
