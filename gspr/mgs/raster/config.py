"""Configuration and output types shared by every rasteriser backend."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from torch import Tensor

Backend = Literal["auto", "cpu", "torch", "gsplat"]
BACKENDS: tuple[str, ...] = ("auto", "cpu", "torch", "gsplat")


@dataclass(frozen=True)
class RasterConfig:
    """Rasterisation constants; the defaults are those of the Inria 3D-GS CUDA rasteriser (2023)."""

    #: tile edge in pixels. 16 (as 3D-GS and gsplat); with the compiled kernel one tile row is one SIMD vector.
    #: docs/rasteriser.md records the 8 vs 16 measurement behind this default.
    tile: int = 16
    near: float = 0.2  # Gaussians with camera z <= near are culled (3D-GS in_frustum)
    eps2d: float = 0.3  # low-pass dilation added to the 2D covariance diagonal, in pixels^2 (3D-GS)
    alpha_min: float = 1.0 / 255.0  # contributions with alpha below this are skipped (3D-GS)
    alpha_max: float = 0.99  # alpha is clamped to this (3D-GS; gsplat hard-codes 0.999)
    t_min: float = 1e-4  # a pixel stops compositing before its transmittance would fall below this (3D-GS)
    sigma_extent: float = 3.0  # screen radius = ceil(sigma_extent * sqrt(largest 2D eigenvalue)) (3D-GS)
    #: the EWA Jacobian is evaluated with x/z, y/z clamped to the image frustum widened by this fraction of the
    #: half field of view (3D-GS and gsplat: 1.3 tan(fov/2)); keeps off-screen Gaussians from exploding in 2D.
    jacobian_margin: float = 0.3
    backend: Backend = "auto"  # "auto" = gsplat when torch.cuda.is_available() else the compiled CPU kernel

    def __post_init__(self) -> None:
        if self.tile not in (8, 16):
            raise ValueError(f"RasterConfig.tile must be 8 or 16, got {self.tile}")
        if self.near <= 0:
            raise ValueError(f"RasterConfig.near must be > 0, got {self.near}")
        if self.eps2d < 0:
            raise ValueError(f"RasterConfig.eps2d must be >= 0, got {self.eps2d}")
        if not 0 < self.alpha_min < self.alpha_max < 1:
            raise ValueError(
                f"RasterConfig needs 0 < alpha_min < alpha_max < 1, got {self.alpha_min}, {self.alpha_max}"
            )
        if not 0 <= self.t_min < 1:
            raise ValueError(f"RasterConfig.t_min must be in [0, 1), got {self.t_min}")
        if self.sigma_extent <= 0:
            raise ValueError(f"RasterConfig.sigma_extent must be > 0, got {self.sigma_extent}")
        if self.backend not in BACKENDS:
            raise ValueError(f"RasterConfig.backend must be one of {BACKENDS}, got {self.backend!r}")


@dataclass
class RenderOutput:
    image: Tensor  # (H, W, 3) composited colour, background included
    alpha: Tensor  # (H, W) accumulated opacity, 1 - final transmittance


@dataclass
class RasterTimings:
    """Accumulated wall-clock milliseconds of the compiled kernel's stages (filled by the cpu backend only)."""

    forward_calls: int = 0
    backward_calls: int = 0
    project_bin_ms: float = 0.0  # projection, depth sort and tile binning
    composite_ms: float = 0.0  # forward compositing
    composite_backward_ms: float = 0.0
    project_backward_ms: float = 0.0  # per-Gaussian reduction and the projection's backward

    def add_forward(self, project_bin_ms: float, composite_ms: float) -> None:
        self.forward_calls += 1
        self.project_bin_ms += project_bin_ms
        self.composite_ms += composite_ms

    def add_backward(self, composite_ms: float, project_ms: float) -> None:
        self.backward_calls += 1
        self.composite_backward_ms += composite_ms
        self.project_backward_ms += project_ms
