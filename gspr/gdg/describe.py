"""Scene -> descriptor: the one call the pipeline makes into the descriptor generator."""

from __future__ import annotations

import numpy as np

from gspr.gdg.model import GDGModel
from gspr.gdg.voxelize import voxelize
from gspr.mgs.scene import GaussianScene


def describe_scene(scene: GaussianScene, model: GDGModel) -> np.ndarray:
    """Voxelise ``scene`` with the model's own voxel settings and return its (descriptor_dim,) float32
    unit descriptor; deterministic for a given scene and model."""
    rows = voxelize(scene, model.config.voxel).rows[: model.config.input_rows]
    return model.describe(rows[None])[0]
