"""3D-GS fitting: initialisation, the fused loss against its torch definition, loss detach under the dynamic mask,
and a synthetic fit that must recover a perturbed scene."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from gspr.mgs.fit import (
    PRESETS, FitConfig, TrainView, fit, init_scene, means_lr, scene_extent, view_loss,
)
from gspr.mgs.loss import LossConfig, photometric_loss, ssim
from gspr.mgs.raster import RasterConfig, rasterize
from gspr.mgs.raster.sh import SH_C0
from gspr.mgs.scene import GaussianScene

WIDTH, HEIGHT = 64, 48
#: a 200-iteration fit from 5 cm / 0.2-colour perturbations must end (mean of its last 20 losses) below this
#: fraction of its first loss
LOSS_FACTOR = 0.5


def orbit_views(n: int, radius: float = 4.0) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """n OpenCV cameras on a horizontal circle around the origin, looking at it."""
    f = 50.0
    K = torch.tensor([[f, 0, (WIDTH - 1) / 2], [0, f, (HEIGHT - 1) / 2], [0, 0, 1]])
    cams = []
    for k in range(n):
        a = 2 * math.pi * k / n
        eye = torch.tensor([radius * math.cos(a), radius * math.sin(a), 0.5])
        z = -eye / eye.norm()
        x = torch.linalg.cross(z, torch.tensor([0.0, 0.0, 1.0]))
        x = x / x.norm()
        y = torch.linalg.cross(z, x)
        R = torch.stack([x, y, z])
        w2c = torch.eye(4)
        w2c[:3, :3] = R
        w2c[:3, 3] = -R @ eye
        cams.append((w2c, K))
    return cams


def render_scene(scene: GaussianScene, w2c, K, backend="cpu") -> torch.Tensor:
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
    colors = torch.clamp_min(SH_C0 * t(scene.sh[:, 0]) + 0.5, 0)
    out = rasterize(t(scene.means), t(scene.quats), torch.exp(t(scene.log_scales)),
                    torch.sigmoid(t(scene.opacity_logits)), colors, w2c, K, WIDTH, HEIGHT,
                    config=RasterConfig(backend=backend))
    return out.image


def synthetic_case(seed: int = 0, n: int = 150, n_views: int = 4):
    rng = np.random.default_rng(seed)
    points = rng.normal(0, 0.6, (n, 3)).astype(np.float32)
    colors = rng.uniform(0.05, 0.95, (n, 3)).astype(np.float32)
    truth = init_scene(points, colors)
    truth.opacity_logits[:] = 2.0  # opaque enough to make a real image
    views = [TrainView(render_scene(truth, w2c, K).clamp(0, 1), None, K, w2c) for w2c, K in orbit_views(n_views)]
    start = init_scene(
        points + rng.normal(0, 0.05, points.shape).astype(np.float32),
        np.clip(colors + rng.normal(0, 0.2, colors.shape), 0, 1).astype(np.float32),
    )
    start.opacity_logits[:] = 2.0
    return truth, start, views


def test_init_scene_follows_3dgs():
    grid = np.stack(np.meshgrid(*[np.arange(5.0)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.5
    colors = np.random.default_rng(0).uniform(0, 1, grid.shape)
    scene = init_scene(grid, colors)
    # 3 nearest neighbours of every grid point are at the 0.5 spacing
    np.testing.assert_allclose(np.exp(scene.log_scales), 0.5, rtol=1e-6)
    assert np.all(scene.quats == [1, 0, 0, 0])
    np.testing.assert_allclose(1 / (1 + np.exp(-scene.opacity_logits)), 0.1, rtol=1e-6)
    np.testing.assert_allclose(SH_C0 * scene.sh[:, 0] + 0.5, colors, atol=1e-6)
    assert np.all(scene.sh[:, 1:] == 0)
    dup = init_scene(np.zeros((6, 3)), np.zeros((6, 3)))  # coincident points hit the 1e-7 floor
    np.testing.assert_allclose(dup.log_scales, math.log(math.sqrt(1e-7)), rtol=1e-6)
    with pytest.raises(ValueError, match="colors"):
        init_scene(grid, colors * 2)
    with pytest.raises(ValueError, match="points"):
        init_scene(grid[:, :2], colors)


def test_fused_loss_matches_torch_definition():
    g = torch.Generator().manual_seed(0)
    render = torch.rand(37, 53, 3, generator=g)
    target = (render + 0.2 * torch.randn(37, 53, 3, generator=g)).clamp(0, 1)
    cfg = LossConfig()
    grads = {}
    for backend in ("torch", "cpu"):
        x = render.clone().requires_grad_(True)
        loss = photometric_loss(x, target, cfg, backend)
        (2.0 * loss).backward()
        grads[backend] = (loss.detach(), x.grad)
    torch.testing.assert_close(grads["cpu"][0], grads["torch"][0], atol=1e-6, rtol=0)
    scale = grads["torch"][1].abs().max()
    torch.testing.assert_close(grads["cpu"][1], grads["torch"][1], atol=1e-4 * float(scale), rtol=0)
    assert float(ssim(render, render)) == pytest.approx(1.0, abs=1e-6)


def test_fused_loss_gradient_finite_where_ssim_numerator_vanishes():
    """A render and target from a real fit (simulated town, seed 11, traversal_00 window 12, iteration 65) where
    2 cov(x, y) + C2 is exactly zero at some pixels. The fused kernel once divided by it: 0 * inf = NaN
    gradients that turned the whole scene into NaN after one Adam step."""
    case = np.load(Path(__file__).parent / "data" / "ssim_nan_case.npz")
    target = torch.from_numpy(case["target"])
    grads = {}
    for backend in ("torch", "cpu"):
        x = torch.from_numpy(case["render"]).requires_grad_(True)
        photometric_loss(x, target, LossConfig(), backend).backward()
        grads[backend] = x.grad
    assert torch.isfinite(grads["cpu"]).all()
    scale = float(grads["torch"].abs().max())
    torch.testing.assert_close(grads["cpu"], grads["torch"], atol=1e-4 * scale, rtol=0)


def test_dynamic_mask_detaches_masked_pixels():
    g = torch.Generator().manual_seed(1)
    w2c, K = orbit_views(1)[0]
    render = torch.rand(HEIGHT, WIDTH, 3, generator=g, requires_grad=True)
    image = torch.rand(HEIGHT, WIDTH, 3, generator=g)
    mask = torch.zeros(HEIGHT, WIDTH, dtype=torch.bool)
    mask[10:30, 5:40] = True
    other = image.clone()
    other[mask] = 1 - other[mask]  # different content under the mask only
    for backend in ("torch", "cpu"):
        results = []
        for img in (image, other):
            render.grad = None
            loss = view_loss(render, TrainView(img, mask, K, w2c), LossConfig(), backend)
            loss.backward()
            results.append((loss.detach(), render.grad.clone()))
        torch.testing.assert_close(results[0][0], results[1][0], atol=0, rtol=0)
        torch.testing.assert_close(results[0][1], results[1][1], atol=0, rtol=0)
        # pure L1: a masked pixel has exactly zero gradient
        render.grad = None
        view_loss(render, TrainView(image, mask, K, w2c), LossConfig(lambda_dssim=0.0), backend).backward()
        assert torch.all(render.grad[mask] == 0) and torch.all(render.grad[~mask] != 0)


def test_fit_recovers_perturbed_scene():
    _, start, views = synthetic_case()
    cfg = FitConfig(iterations=200, threads=1, raster=RasterConfig(backend="cpu"))
    seen = []
    result = fit(start, views, cfg, progress=lambda i, loss: seen.append(i))
    assert seen == list(range(1, 201))
    assert len(result.losses) == 200 and result.seconds > 0
    final = float(np.mean(result.losses[-20:]))
    assert final < LOSS_FACTOR * result.losses[0], (result.losses[0], final)
    # the renders approach the ground truth in every view, and f_rest stayed exactly zero (DC only below 1000
    # iterations)
    for v in views:
        before = (render_scene(start, v.world_to_cam, v.K) - v.image).abs().mean()
        after = (render_scene(result.scene, v.world_to_cam, v.K) - v.image).abs().mean()
        assert after < LOSS_FACTOR * before
    assert np.all(result.scene.sh[:, 1:] == 0)
    assert set(result.timings_ms) == {"prepare", "render", "loss", "backward", "optimizer"}
    assert result.raster.forward_calls == 200 and result.raster.backward_calls == 200
    # the input scene is not modified
    assert np.array_equal(start.means, synthetic_case()[1].means)


def test_fit_is_reproducible_and_backends_agree():
    _, start, views = synthetic_case(n=40, n_views=3)
    cfg = FitConfig(iterations=4, threads=1, raster=RasterConfig(backend="cpu"))
    a, b = fit(start, views, cfg), fit(start, views, cfg)
    assert a.losses == b.losses
    ref = fit(start, views, replace(cfg, raster=RasterConfig(backend="torch")))
    np.testing.assert_allclose(a.losses, ref.losses, rtol=1e-4)
    np.testing.assert_allclose(a.scene.means, ref.scene.means, atol=1e-5)


def test_gaussian_seen_only_under_the_mask_gets_no_update():
    """A Gaussian whose footprint lies deep inside the dynamic mask (beyond the SSIM window) in every view is left
    exactly unchanged by the fit, while the others move."""
    _, start, views = synthetic_case(n=60, n_views=3)
    hidden = GaussianScene(
        means=np.array([[0.0, 0.0, 0.0]], np.float32), log_scales=np.full((1, 3), math.log(0.05), np.float32),
        quats=np.array([[1, 0, 0, 0]], np.float32), sh=np.zeros((1, 16, 3), np.float32),
        opacity_logits=np.array([2.0], np.float32),
    )
    scene = GaussianScene.from_rows(np.concatenate([start.rows(), hidden.rows()]))
    masked_views = []
    for v in views:
        mask = torch.zeros(HEIGHT, WIDTH, dtype=torch.bool)
        mask[2:46, 10:54] = True  # >= 21 px around the image centre, where the origin projects
        masked_views.append(TrainView(v.image, mask, v.K, v.world_to_cam))
    # The hidden Gaussian's footprint (3 px radius) plus two SSIM window radii (2 x 5 px) stays inside the mask, so
    # every SSIM window that sees its pixels is fully masked: render == target there, zero gradient exactly.
    result = fit(scene, masked_views, FitConfig(iterations=30, threads=1, raster=RasterConfig(backend="cpu")))
    assert np.array_equal(result.scene.rows()[-1], scene.rows()[-1])
    assert not np.array_equal(result.scene.rows()[:-1], scene.rows()[:-1])


def test_learning_rate_schedule_and_extent():
    cfg = FitConfig()
    assert means_lr(cfg, 2.0, 0) == pytest.approx(2 * 1.6e-4)
    assert means_lr(cfg, 2.0, 30_000) == pytest.approx(2 * 1.6e-6)
    assert means_lr(cfg, 1.0, 400) == pytest.approx(1.6e-4 * 0.01 ** (400 / 30_000))
    full = replace(cfg, lr_means_max_steps=400)
    assert means_lr(full, 1.0, 400) == pytest.approx(1.6e-6)
    views = [TrainView(torch.zeros(4, 4, 3), None, torch.eye(3), w2c) for w2c, _ in orbit_views(4, radius=3.0)]
    assert scene_extent(views) == pytest.approx(1.1 * 3.0, rel=1e-5)


def test_presets_and_resize():
    assert PRESETS["paper"].iterations == 400 and PRESETS["paper"].max_width is None
    fast = PRESETS["fast-cpu"]
    assert fast.max_width is not None and fast.iterations <= 400
    K = torch.tensor([[800.0, 0, 799.5], [0, 800.0, 449.5], [0, 0, 1]])
    view = TrainView(torch.rand(900, 1600, 3), torch.zeros(900, 1600, dtype=torch.bool), K, torch.eye(4))
    small = view.resized(160)
    assert small.image.shape == (90, 160, 3) and small.dynamic_mask.shape == (90, 160)
    # the image centre stays the principal point: pixel-centre convention (u + 0.5) * s - 0.5
    assert small.K[0, 2].item() == pytest.approx(79.5) and small.K[0, 0].item() == pytest.approx(80.0)
    assert view.resized(None) is view and view.resized(2000) is view
    with pytest.raises(ValueError, match="dynamic_mask"):
        TrainView(torch.rand(4, 4, 3), torch.zeros(4, 5, dtype=torch.bool), K, torch.eye(4))
