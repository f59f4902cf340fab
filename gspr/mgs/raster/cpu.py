"""The compiled CPU backend: the C++ kernel of csrc/raster.cpp behind a torch.autograd.Function."""

from __future__ import annotations

import torch
from torch import Tensor

from gspr.mgs.raster import native
from gspr.mgs.raster.config import RasterConfig, RasterTimings, RenderOutput


def _settings(width: int, height: int, background: Tensor, config: RasterConfig) -> tuple:
    return (
        width, height, background, config.tile, config.near, config.eps2d, config.alpha_min, config.alpha_max,
        config.t_min, config.sigma_extent, config.jacobian_margin,
    )


class _RasterizeCPU(torch.autograd.Function):
    @staticmethod
    def forward(ctx, means, quats, scales, opacities, colors, world_to_cam, K, width, height, background, config,
                timings):
        settings = _settings(width, height, background, config)
        image, alpha, fg, trans, splats, rects, offsets, ids, t = native.load().rasterize_forward(
            means, quats, scales, opacities, colors, world_to_cam, K, *settings
        )
        ctx.save_for_backward(means, quats, scales, opacities, colors, world_to_cam, K, background, fg, trans,
                              splats, rects, offsets, ids)
        ctx.sizes = (width, height)
        ctx.config = config
        ctx.timings = timings
        if timings is not None:
            timings.add_forward(float(t[0]), float(t[1]))
        return image, alpha

    @staticmethod
    def backward(ctx, grad_image, grad_alpha):
        means, quats, scales, opacities, colors, world_to_cam, K, background, *saved = ctx.saved_tensors
        settings = _settings(*ctx.sizes, background, ctx.config)
        g_means, g_quats, g_scales, g_opac, g_colors, t = native.load().rasterize_backward(
            means, quats, scales, opacities, colors, world_to_cam, K, *settings, *saved, grad_image, grad_alpha
        )
        if ctx.timings is not None:
            ctx.timings.add_backward(float(t[0]), float(t[1]))
        return g_means, g_quats, g_scales, g_opac, g_colors, None, None, None, None, None, None, None


def rasterize_cpu(
    means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor, world_to_cam: Tensor,
    K: Tensor, width: int, height: int, background: Tensor, config: RasterConfig, timings: RasterTimings | None,
) -> RenderOutput:
    def f32(t: Tensor) -> Tensor:
        return t.to(torch.float32).contiguous()

    image, alpha = _RasterizeCPU.apply(
        f32(means), f32(quats), f32(scales), f32(opacities), f32(colors), f32(world_to_cam).detach(),
        f32(K).detach(), width, height, f32(background).detach(), config, timings,
    )
    return RenderOutput(image=image.to(means.dtype), alpha=alpha.to(means.dtype))
