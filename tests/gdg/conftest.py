"""Shared fixtures: a tiny model configuration and synthetic scenes, so the suite runs on two shared cores."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gspr.gdg.config import ModelConfig, VoxelConfig
from gspr.gdg.synthetic import SyntheticWorld

torch.set_num_threads(2)

#: same architecture, toy widths: 256 rows -> 64 -> 16 points, J = 8.
TINY = ModelConfig(
    name="tiny", points=256, copies=1, neighbours=8, channels=(16, 16, 32, 32), position_hidden=32,
    heads=2, ffn=64, clusters=8, descriptor_dim=256,
)
#: a voxeliser sized for toy scenes of a few thousand Gaussians.
SMALL_VOXELS = VoxelConfig(target_voxels=2048, sample_size=1024)


@pytest.fixture(scope="session")
def world() -> SyntheticWorld:
    return SyntheticWorld(seed=0)


def rows_from_polar(cells: list[tuple[float, float, float]], size: float = 1.0) -> np.ndarray:
    """59-value rows whose xyz sit at the centres of the given (theta, rho, z) cells; features are the row
    number so that voxel means are easy to predict."""
    out = np.zeros((len(cells), 59), dtype=np.float32)
    for i, (t, r, z) in enumerate(cells):
        theta = np.radians((t + 0.5) * size - 180.0)
        rho = (r + 0.5) * size
        out[i, :3] = [rho * np.cos(theta), rho * np.sin(theta), (z + 0.5) * size]
        out[i, 3:] = i
    return out

