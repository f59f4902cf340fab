"""Differentiable 3D Gaussian rasterisation with three interchangeable backends.

- ``torch``: the plain-PyTorch reference (reference.py), slow and readable; the ground truth of the tests.
- ``cpu``: a compiled C++/OpenMP kernel with SIMD (csrc/), built lazily on first use (native.py).
- ``gsplat``: gsplat's CUDA rasteriser, chosen by ``auto`` when ``torch.cuda.is_available()``.
"""

from gspr.mgs.raster.api import rasterize, resolve_backend
from gspr.mgs.raster.config import RasterConfig, RasterTimings, RenderOutput
from gspr.mgs.raster.sh import sh_to_rgb

__all__ = ["RasterConfig", "RasterTimings", "RenderOutput", "rasterize", "resolve_backend", "sh_to_rgb"]
