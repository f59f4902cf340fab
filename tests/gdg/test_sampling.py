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
