"""The gsplat CUDA backend against the reference (runs only where CUDA is usable).

gsplat fixes in CUDA what the reference keeps configurable (alpha clamp 0.999 vs 0.99; screen radius 3.33 sigma
per axis, opacity-aware, vs 3 sigma of the major axis), so the scenes keep opacities <= 0.9 (the clamp never acts)
and the comparison allows fringe differences: a pixel may differ by up to FRINGE_ATOL (alpha ~ 0.011 at 3 sigma)
and the mean difference must stay below MEAN_ATOL; gradients must point the same way (cosine >= GRAD_COSINE).
"""

from __future__ import annotations

import pytest
import torch

from gspr.mgs.raster import RasterConfig, rasterize, resolve_backend
from tests.mgs.test_raster import PARAMS, random_scene

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="gsplat needs CUDA")

FRINGE_ATOL = 2e-2
MEAN_ATOL = 1e-3
GRAD_COSINE = 0.99


def test_auto_picks_gsplat_with_cuda():
    assert resolve_backend("auto") == "gsplat"


@pytest.mark.parametrize("seed,kind", [(0, "plain"), (1, "near"), (3, "ties"), (5, "rotated")])
def test_gsplat_matches_reference(seed, kind):
    scene = random_scene(seed, 300, kind)
    scene["opacities"] = scene["opacities"].clamp(max=0.9)
    background = torch.tensor([0.2, 0.5, 0.1])
    results = {}
    for backend in ("torch", "gsplat"):
        leaves = {k: scene[k].clone().requires_grad_(True) for k in PARAMS}
        out = rasterize(**{**scene, **leaves}, background=background, config=RasterConfig(backend=backend))
        assert out.image.device.type == "cpu"  # outputs come back on the inputs' device
        weights = torch.sin(torch.arange(out.image.numel(), dtype=torch.float32)).reshape(out.image.shape)
        (out.image * weights).sum().backward()
        results[backend] = (out.image.detach(), out.alpha.detach(), {k: v.grad for k, v in leaves.items()})
    ref, gs = results["torch"], results["gsplat"]
    err = (gs[0] - ref[0]).abs()
    assert err.max() <= FRINGE_ATOL and err.mean() <= MEAN_ATOL
    assert (gs[1] - ref[1]).abs().max() <= FRINGE_ATOL
    for k in ("means", "opacities", "colors"):
        cos = torch.nn.functional.cosine_similarity(gs[2][k].flatten(), ref[2][k].flatten(), dim=0)
        assert cos >= GRAD_COSINE, (k, float(cos))
