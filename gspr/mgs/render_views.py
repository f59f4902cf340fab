"""Rendering a fitted scene back into its training views: the masked L1 it reaches and a real-vs-render PNG."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from gspr.mgs.fit import FitConfig, TrainView
from gspr.mgs.raster import RasterConfig, rasterize
from gspr.mgs.raster.sh import sh_to_rgb
from gspr.mgs.scene import GaussianScene


@torch.no_grad()
def render_view(scene: GaussianScene, view: TrainView, raster: RasterConfig = RasterConfig()) -> np.ndarray:
    """(H, W, 3) float32 render of the scene's DC colour (the only SH term 400 iterations move)."""
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))  # noqa: E731
    colors = sh_to_rgb(t(scene.sh[:, :1]), None, 0)
    out = rasterize(t(scene.means), t(scene.quats), torch.exp(t(scene.log_scales)), torch.sigmoid(t(scene.opacity_logits)),
                    colors, view.world_to_cam.float(), view.K.float(), view.width, view.height, None, raster)
    return out.image.numpy()


def masked_l1(scene: GaussianScene, views: list[TrainView], raster: RasterConfig = RasterConfig()) -> float:
    """Mean L1 over every view's pixels outside the dynamic mask (static-masked pixels are black targets)."""
    total, count = 0.0, 0
    for v in views:
        err = np.abs(render_view(scene, v, raster) - v.image.numpy()).mean(axis=2)
        keep = np.ones(err.shape, bool) if v.dynamic_mask is None else ~v.dynamic_mask.numpy()
        total += float(err[keep].sum())
        count += int(keep.sum())
    return total / max(count, 1)


def write_comparison(path: Path, scene: GaussianScene, views: list[TrainView], config: FitConfig,
                     max_views: int = 3) -> None:
    """A PNG with one row per view: the masked training image, then the render."""
    step = max(1, len(views) // max_views)
    rows = []
    for v in views[::step][:max_views]:
        real = v.image.numpy()
        render = np.clip(render_view(scene, v, config.raster), 0.0, 1.0)
        rows.append(np.concatenate([real, np.ones((real.shape[0], 4, 3), np.float32), render], axis=1))
    sheet = np.concatenate([np.concatenate([r, np.ones((4, r.shape[1], 3), np.float32)]) for r in rows])
    cv2.imwrite(str(path), cv2.cvtColor((sheet * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
