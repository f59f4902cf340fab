"""The CUDA backend: gsplat's fused rasteriser (gsplat >= 1.5), with conventions matched to the reference.

- gsplat samples pixel (u, v) at (u + 0.5, v + 0.5), while our K is OpenCV (pixel centres at integers), so the
  principal point is shifted by half a pixel before the call.
- Colours are passed post-activation (``sh_degree=None``), one camera, ``packed=False``, classic (not antialiased)
  mode, the 3D-GS near plane and eps2d.
- What gsplat fixes in CUDA and the reference keeps configurable: alpha is clamped at 0.999 (reference 0.99), and
  its screen radius is 3.33 sigma per axis, tightened by opacity (reference 3 sigma of the major axis). Renders
  therefore agree to about 1e-2 at Gaussian fringes and wherever alpha exceeds 0.99, exactly elsewhere.
"""

from __future__ import annotations

import torch
from torch import Tensor

from gspr.mgs.raster.config import RasterConfig, RenderOutput


def rasterize_gsplat(
    means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor, world_to_cam: Tensor,
    K: Tensor, width: int, height: int, background: Tensor, config: RasterConfig,
) -> RenderOutput:
    if not torch.cuda.is_available():
        raise RuntimeError("the gsplat backend needs CUDA (torch.cuda.is_available() is False)")
    from gsplat import rasterization

    device = means.device if means.is_cuda else torch.device("cuda")
    dtype = torch.float32

    def cuda(t: Tensor) -> Tensor:
        return t.to(device=device, dtype=dtype)

    Ks = cuda(K).detach().clone()
    Ks[0, 2] += 0.5
    Ks[1, 2] += 0.5
    render, alphas, _ = rasterization(
        cuda(means), cuda(quats), cuda(scales), cuda(opacities), cuda(colors),
        viewmats=cuda(world_to_cam).detach()[None], Ks=Ks[None], width=width, height=height,
        near_plane=config.near, eps2d=config.eps2d, sh_degree=None, packed=False, tile_size=config.tile,
        backgrounds=cuda(background).detach()[None], render_mode="RGB", rasterize_mode="classic",
    )
    return RenderOutput(
        image=render[0].to(device=means.device, dtype=means.dtype),
        alpha=alphas[0, ..., 0].to(device=means.device, dtype=means.dtype),
    )
