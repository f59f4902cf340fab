"""The one rasterisation entry point: validates its arguments and dispatches to a backend."""

from __future__ import annotations

import torch
from torch import Tensor

from gspr.mgs.raster.config import RasterConfig, RasterTimings, RenderOutput


def resolve_backend(name: str) -> str:
    """``auto`` -> gsplat when CUDA is usable, else the compiled CPU kernel (never by probing for nvcc)."""
    if name == "auto":
        return "gsplat" if torch.cuda.is_available() else "cpu"
    return name


def _check(name: str, t: object, shape: tuple[int | None, ...]) -> None:
    if not isinstance(t, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if not t.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {t.dtype}")
    if t.ndim != len(shape) or any(want is not None and got != want for got, want in zip(t.shape, shape)):
        expected = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {expected}, got {tuple(t.shape)}")


def _validate(means, quats, scales, opacities, colors, world_to_cam, K, width, height, background) -> None:
    _check("means", means, (None, 3))
    n = means.shape[0]
    _check("quats", quats, (n, 4))
    _check("scales", scales, (n, 3))
    _check("opacities", opacities, (n,))
    _check("colors", colors, (n, 3))
    _check("world_to_cam", world_to_cam, (4, 4))
    _check("K", K, (3, 3))
    if background is not None:
        _check("background", background, (3,))
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    devices = {t.device for t in (means, quats, scales, opacities, colors)}
    if len(devices) > 1:
        raise ValueError(f"means, quats, scales, opacities and colors must share a device, got {devices}")


def rasterize(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    world_to_cam: Tensor,
    K: Tensor,
    width: int,
    height: int,
    background: Tensor | None = None,
    config: RasterConfig = RasterConfig(),
    timings: RasterTimings | None = None,
) -> RenderOutput:
    """Render N 3D Gaussians into one pinhole camera, differentiably w.r.t. the five Gaussian tensors.

    means (N, 3) world; quats (N, 4) unnormalised (w, x, y, z); scales (N, 3) activated (> 0); opacities (N,) in
    (0, 1); colors (N, 3) RGB; world_to_cam (4, 4) OpenCV camera; K (3, 3) OpenCV intrinsics at this resolution;
    background (3,) or None for black. ``timings`` collects the compiled kernel's stage times (cpu backend).
    """
    _validate(means, quats, scales, opacities, colors, world_to_cam, K, width, height, background)
    if background is None:
        background = torch.zeros(3, dtype=means.dtype, device=means.device)
    background = background.to(device=means.device, dtype=means.dtype)
    world_to_cam = world_to_cam.to(device=means.device, dtype=means.dtype)
    K = K.to(device=means.device, dtype=means.dtype)
    backend = resolve_backend(config.backend)
    if backend == "cpu":
        from gspr.mgs.raster.cpu import rasterize_cpu

        if means.device.type != "cpu":
            raise ValueError(f"the cpu backend needs CPU tensors, means is on {means.device}")
        return rasterize_cpu(means, quats, scales, opacities, colors, world_to_cam, K, width, height, background,
                             config, timings)
    if backend == "torch":
        from gspr.mgs.raster.reference import rasterize_torch

        return rasterize_torch(means, quats, scales, opacities, colors, world_to_cam, K, width, height, background,
                               config)
    from gspr.mgs.raster.gsplat_backend import rasterize_gsplat

    return rasterize_gsplat(means, quats, scales, opacities, colors, world_to_cam, K, width, height, background,
                            config)
