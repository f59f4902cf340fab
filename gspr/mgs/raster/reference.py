"""Plain-PyTorch reference rasteriser: a readable, faithful 3D-GS forward pass whose backward is autograd.

It is slow (a Python loop over tiles) and exists as the ground truth that the compiled CPU kernel and the gsplat
wrapper are tested against; it runs in float64 for finite-difference checks.

Conventions shared by every backend:
- ``world_to_cam`` maps world points to OpenCV camera coordinates (x right, y down, z forward).
- ``K`` is an OpenCV intrinsic matrix, so integer pixel coordinates are pixel centres: pixel (u, v) is
  ``image[v, u]`` and is sampled at (u, v).
- A Gaussian contributes to a tile only if its screen radius ``ceil(3 sqrt(lambda_max))`` reaches the tile; tiles
  are ``tile`` x ``tile`` pixels from the top-left corner.
- Gaussians are composited front to back in (depth, id) order, so depth ties are broken by Gaussian id.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from gspr.mgs.raster.config import RasterConfig, RenderOutput


@dataclass
class Projection:
    """The Gaussians that survive culling, projected to the image (rows in ascending id order)."""

    ids: Tensor  # (M,) int64 ids into the input arrays
    means2d: Tensor  # (M, 2) pixel coordinates of the projected centres
    conics: Tensor  # (M, 3) inverse 2D covariance as (a, b, c) for [[a, b], [b, c]]
    depths: Tensor  # (M,) camera z
    tile_rect: Tensor  # (M, 4) int64 tile range (x0, y0, x1, y1), half-open


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """(N, 4) unnormalised (w, x, y, z) quaternions -> (N, 3, 3) rotation matrices."""
    w, x, y, z = (quats / quats.norm(dim=-1, keepdim=True)).unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(-1, 3, 3)


def project(
    means: Tensor, quats: Tensor, scales: Tensor, world_to_cam: Tensor, K: Tensor, width: int, height: int,
    config: RasterConfig,
) -> Projection:
    """EWA splatting (Zwicker et al.; 3D-GS): Sigma_2d = J W Sigma W^T J^T + eps2d I, then cull and bin."""
    rot_w2c, t_w2c = world_to_cam[:3, :3], world_to_cam[:3, 3]
    p_cam = means @ rot_w2c.T + t_w2c
    in_front = torch.nonzero(p_cam[:, 2] > config.near).squeeze(1)
    p_cam = p_cam[in_front]
    x, y, z = p_cam.unbind(-1)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]

    rot = quat_to_rotmat(quats[in_front])
    m = rot * scales[in_front][:, None, :]
    cov_cam = rot_w2c @ (m @ m.transpose(1, 2)) @ rot_w2c.T

    # The image spans [-0.5, width - 0.5] in OpenCV pixel coordinates; the Jacobian is evaluated at x/z, y/z
    # clamped to that frustum widened by jacobian_margin of the half field of view.
    margin_x = config.jacobian_margin * 0.5 * width / fx
    margin_y = config.jacobian_margin * 0.5 * height / fy
    u = torch.clamp(x / z, min=-(cx + 0.5) / fx - margin_x, max=(width - 0.5 - cx) / fx + margin_x)
    v = torch.clamp(y / z, min=-(cy + 0.5) / fy - margin_y, max=(height - 0.5 - cy) / fy + margin_y)
    zeros = torch.zeros_like(z)
    jac = torch.stack([fx / z, zeros, -fx * u / z, zeros, fy / z, -fy * v / z], dim=-1).reshape(-1, 2, 3)
    cov2d = jac @ cov_cam @ jac.transpose(1, 2)
    a = cov2d[:, 0, 0] + config.eps2d
    b = cov2d[:, 0, 1]
    c = cov2d[:, 1, 1] + config.eps2d
    det = a * c - b * b
    means2d = torch.stack([fx * x / z + cx, fy * y / z + cy], dim=-1)

    with torch.no_grad():
        mid = 0.5 * (a + c)
        lambda_max = mid + torch.sqrt(torch.clamp(mid * mid - det, min=0.1))  # 0.1: the 3D-GS floor
        radius = torch.ceil(config.sigma_extent * torch.sqrt(lambda_max))
        tiles_x = (width + config.tile - 1) // config.tile
        tiles_y = (height + config.tile - 1) // config.tile
        x0 = torch.floor((means2d[:, 0] - radius) / config.tile).clamp(0, tiles_x)
        x1 = (torch.floor((means2d[:, 0] + radius) / config.tile) + 1).clamp(0, tiles_x)
        y0 = torch.floor((means2d[:, 1] - radius) / config.tile).clamp(0, tiles_y)
        y1 = (torch.floor((means2d[:, 1] + radius) / config.tile) + 1).clamp(0, tiles_y)
        rect = torch.stack([x0, y0, x1, y1], dim=-1).long()
        keep = torch.nonzero((det > 0) & (x1 > x0) & (y1 > y0)).squeeze(1)

    conics = torch.stack([c / det, -b / det, a / det], dim=-1)
    return Projection(in_front[keep], means2d[keep], conics[keep], z[keep].detach(), rect[keep])


def bin_tiles(proj: Projection, tiles_x: int) -> tuple[Tensor, Tensor]:
    """Tile/Gaussian intersections sorted by (tile, depth, id).

    Returns (tile_of, row_of): for each intersection its tile index (row-major) and its row in ``proj``.
    """
    by_depth = torch.sort(proj.depths, stable=True).indices  # rows ascend in id, so ties keep id order
    rect = proj.tile_rect[by_depth]
    spans_x, spans_y = rect[:, 2] - rect[:, 0], rect[:, 3] - rect[:, 1]
    counts = spans_x * spans_y
    row_of = torch.repeat_interleave(by_depth, counts)
    local = torch.arange(int(counts.sum()), device=counts.device) - torch.repeat_interleave(
        torch.cumsum(counts, 0) - counts, counts
    )
    span_x = torch.repeat_interleave(spans_x, counts)
    tile_x = torch.repeat_interleave(rect[:, 0], counts) + local % span_x
    tile_y = torch.repeat_interleave(rect[:, 1], counts) + local // span_x
    tile_of = tile_y * tiles_x + tile_x
    order = torch.sort(tile_of, stable=True).indices
    return tile_of[order], row_of[order]


def composite_tile(
    pixels: Tensor, means2d: Tensor, conics: Tensor, opacities: Tensor, colors: Tensor, config: RasterConfig
) -> tuple[Tensor, Tensor]:
    """Front-to-back alpha compositing of K depth-sorted Gaussians over P pixels.

    Returns (colour (P, 3) without background, final transmittance (P,)). Sequentially, a pixel skips a Gaussian
    whose power is positive or alpha < alpha_min and stops, without it, at the first Gaussian that would bring
    its transmittance below t_min; because transmittance never increases, the contributing Gaussians are
    exactly the prefix whose inclusive transmittance stays >= t_min, which cumprod computes in one go.
    """
    d = pixels[:, None, :] - means2d[None, :, :]  # (P, K, 2)
    a, b, c = conics.unbind(-1)
    power = -0.5 * (a * d[..., 0] ** 2 + c * d[..., 1] ** 2) - b * d[..., 0] * d[..., 1]
    alpha = torch.clamp(opacities * torch.exp(power), max=config.alpha_max)
    alpha = torch.where((power <= 0) & (alpha >= config.alpha_min), alpha, torch.zeros_like(alpha))
    with torch.no_grad():
        alive = torch.cumprod(1 - alpha, dim=1) >= config.t_min
    kept = torch.where(alive, 1 - alpha, torch.ones_like(alpha))
    trans_incl = torch.cumprod(kept, dim=1)
    trans_excl = torch.cat([torch.ones_like(trans_incl[:, :1]), trans_incl[:, :-1]], dim=1)
    weights = torch.where(alive, alpha * trans_excl, torch.zeros_like(alpha))
    return weights @ colors, trans_incl[:, -1]


def rasterize_torch(
    means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor, world_to_cam: Tensor,
    K: Tensor, width: int, height: int, background: Tensor, config: RasterConfig,
) -> RenderOutput:
    proj = project(means, quats, scales, world_to_cam, K, width, height, config)
    tile = config.tile
    tiles_x = (width + tile - 1) // tile
    tile_of, row_of = bin_tiles(proj, tiles_x)
    opac, cols = opacities[proj.ids], colors[proj.ids]

    dtype, device = means.dtype, means.device
    fg = torch.zeros(height, width, 3, dtype=dtype, device=device)
    trans = torch.ones(height, width, dtype=dtype, device=device)
    tiles, starts = torch.unique_consecutive(tile_of, return_counts=True)
    offsets = torch.cumsum(starts, 0) - starts
    for tile_id, start, count in zip(tiles.tolist(), offsets.tolist(), starts.tolist()):
        ty, tx = divmod(tile_id, tiles_x)
        us = torch.arange(tx * tile, min(tx * tile + tile, width), device=device)
        vs = torch.arange(ty * tile, min(ty * tile + tile, height), device=device)
        grid_v, grid_u = torch.meshgrid(vs, us, indexing="ij")
        pixels = torch.stack([grid_u.reshape(-1), grid_v.reshape(-1)], dim=-1).to(dtype)
        rows = row_of[start : start + count]
        tile_rgb, tile_trans = composite_tile(
            pixels, proj.means2d[rows], proj.conics[rows], opac[rows], cols[rows], config
        )
        fg = fg.index_put((grid_v.reshape(-1), grid_u.reshape(-1)), tile_rgb)
        trans = trans.index_put((grid_v.reshape(-1), grid_u.reshape(-1)), tile_trans)
    image = fg + trans[..., None] * background
    return RenderOutput(image=image, alpha=1 - trans)
