"""The 3D-GS photometric loss, (1 - lambda) L1 + lambda (1 - SSIM), as GSPR trains with it (lambda = 0.2).

``ssim`` is the plain-PyTorch definition of 3D-GS (11 x 11 gaussian window of sigma 1.5, zero padding, mean of the
SSIM map); :func:`photometric_loss` computes the same loss either with it and autograd (``backend="torch"``, any
device) or with the fused C++ kernel (``backend="cpu"``) that returns loss and gradient in one pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

SSIM_C1 = 0.01**2  # 3D-GS / Wang et al. stabilisers for unit dynamic range
SSIM_C2 = 0.03**2


@dataclass(frozen=True)
class LossConfig:
    lambda_dssim: float = 0.2  # 3D-GS and GSPR
    window: int = 11  # SSIM window edge (3D-GS)
    sigma: float = 1.5  # SSIM gaussian window sigma (3D-GS)

    def __post_init__(self) -> None:
        if not 0 <= self.lambda_dssim <= 1:
            raise ValueError(f"LossConfig.lambda_dssim must be in [0, 1], got {self.lambda_dssim}")
        if self.window < 1 or self.window % 2 == 0:
            raise ValueError(f"LossConfig.window must be a positive odd int, got {self.window}")
        if self.sigma <= 0:
            raise ValueError(f"LossConfig.sigma must be > 0, got {self.sigma}")


def gaussian_window(size: int, sigma: float, dtype: torch.dtype = torch.float32, device=None) -> Tensor:
    """(size,) normalised 1D gaussian; the SSIM window is its outer product with itself."""
    x = torch.arange(size, dtype=torch.float64) - size // 2
    w = torch.exp(-(x**2) / (2 * sigma**2))
    return (w / w.sum()).to(dtype=dtype, device=device)


def ssim(img1: Tensor, img2: Tensor, window: int = 11, sigma: float = 1.5) -> Tensor:
    """Mean SSIM of two (H, W, 3) images, 3D-GS definition (per channel, zero-padded gaussian filtering)."""
    w1 = gaussian_window(window, sigma, img1.dtype, img1.device)
    kernel = (w1[:, None] * w1[None, :]).expand(3, 1, window, window)

    def filt(t: Tensor) -> Tensor:
        return F.conv2d(t, kernel, padding=window // 2, groups=3)

    x, y = img1.permute(2, 0, 1)[None], img2.permute(2, 0, 1)[None]
    mu_x, mu_y = filt(x), filt(y)
    sxx = filt(x * x) - mu_x**2
    syy = filt(y * y) - mu_y**2
    sxy = filt(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sxy + SSIM_C2)
    den = (mu_x**2 + mu_y**2 + SSIM_C1) * (sxx + syy + SSIM_C2)
    return (num / den).mean()


class _FusedLoss(torch.autograd.Function):
    @staticmethod
    def forward(ctx, render: Tensor, target: Tensor, window: Tensor, lambda_dssim: float):
        from gspr.mgs.raster import native

        loss, grad, _, _ = native.load().photometric_loss(render.detach(), target.detach(), window, lambda_dssim)
        ctx.save_for_backward(grad)
        return loss.to(render.dtype)

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        (grad,) = ctx.saved_tensors
        return grad * grad_out, None, None, None


def photometric_loss(render: Tensor, target: Tensor, config: LossConfig = LossConfig(), backend: str = "torch") -> Tensor:
    """(1 - lambda) mean|render - target| + lambda (1 - SSIM(render, target)); gradient flows to ``render`` only.

    ``target`` is treated as a constant: GSPR's dynamic-object detach writes ``render.detach()`` into it.
    """
    if render.ndim != 3 or render.shape[2] != 3:
        raise ValueError(f"render must be (H, W, 3), got {tuple(render.shape)}")
    if target.shape != render.shape:
        raise ValueError(f"target must have the render's shape {tuple(render.shape)}, got {tuple(target.shape)}")
    if backend == "cpu":
        if render.device.type != "cpu":
            raise ValueError(f"the cpu loss backend needs CPU tensors, render is on {render.device}")
        window = gaussian_window(config.window, config.sigma)
        return _FusedLoss.apply(render, target, window, config.lambda_dssim)
    if backend != "torch":
        raise ValueError(f"backend must be 'cpu' or 'torch', got {backend!r}")
    target = target.detach()
    l1 = (render - target).abs().mean()
    return (1 - config.lambda_dssim) * l1 + config.lambda_dssim * (1 - ssim(render, target, config.window, config.sigma))
