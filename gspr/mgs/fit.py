"""3D-GS optimisation of one window's Gaussians against its camera images (the last step of GSPR's MGS).

This is the Inria 2023 training loop at GSPR's settings: one random view per iteration (drawn without replacement
until every view was used), Adam with the 3D-GS learning rates (positions scaled by the scene extent, exponential
decay), loss 0.8 L1 + 0.2 (1 - SSIM), dynamic-object pixels detached (``gt := render.detach()`` there), black
background, SH degree 3 of which only the DC term is active below 1000 iterations. At 400 iterations there is no
densification, pruning or opacity reset, so the number of Gaussians is fixed.
"""

from __future__ import annotations

import gc
import math
import random
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Callable, Iterator

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree
from torch import Tensor

from gspr.mgs.loss import LossConfig, photometric_loss
from gspr.mgs.raster import RasterConfig, RasterTimings, rasterize, resolve_backend, sh_to_rgb
from gspr.mgs.raster.sh import SH_C0
from gspr.mgs.scene import SH_COEFFS, GaussianScene

#: 3D-GS initial opacity (before the sigmoid it is stored as a logit)
INIT_OPACITY = 0.1
#: 3D-GS floor on the mean squared distance to the 3 nearest neighbours (distCUDA2 clamp)
INIT_MIN_DIST2 = 1e-7
#: neighbours averaged for the initial scale (3D-GS)
INIT_NEIGHBOURS = 3
#: 3D-GS widens the camera-centre radius by this factor to get the scene extent (getNerfppNorm)
EXTENT_MARGIN = 1.1


@dataclass
class TrainView:
    """One camera image prepared for fitting."""

    image: Tensor  # (H, W, 3) float32 in [0, 1]; static-masked pixels are already black
    dynamic_mask: Tensor | None  # (H, W) bool, True = dynamic-object pixel, detached from the loss
    K: Tensor  # (3, 3) OpenCV intrinsics at this image's resolution
    world_to_cam: Tensor  # (4, 4) OpenCV world -> camera

    def __post_init__(self) -> None:
        if self.image.ndim != 3 or self.image.shape[2] != 3 or not self.image.is_floating_point():
            raise ValueError(f"TrainView.image must be a float (H, W, 3) tensor, got {tuple(self.image.shape)}")
        h, w = self.image.shape[:2]
        if self.dynamic_mask is not None and (
            self.dynamic_mask.shape != (h, w) or self.dynamic_mask.dtype != torch.bool
        ):
            raise ValueError(f"TrainView.dynamic_mask must be a bool ({h}, {w}) tensor or None")
        if self.K.shape != (3, 3):
            raise ValueError(f"TrainView.K must be (3, 3), got {tuple(self.K.shape)}")
        if self.world_to_cam.shape != (4, 4):
            raise ValueError(f"TrainView.world_to_cam must be (4, 4), got {tuple(self.world_to_cam.shape)}")

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    def resized(self, max_width: int | None) -> "TrainView":
        """This view at most ``max_width`` pixels wide (aspect kept): area-averaged image, a mask pixel is dynamic
        if any source pixel under it is, and K rescaled for pixel centres at integer coordinates."""
        if max_width is None or self.width <= max_width:
            return self
        scale = max_width / self.width
        height = max(1, round(self.height * scale))
        image = F.interpolate(self.image.permute(2, 0, 1)[None], size=(height, max_width), mode="area")[0]
        mask = None
        if self.dynamic_mask is not None:
            mask = F.adaptive_max_pool2d(self.dynamic_mask[None, None].float(), (height, max_width))[0, 0] > 0
        sx, sy = max_width / self.width, height / self.height
        K = self.K.clone().to(torch.float64)
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return TrainView(image.permute(1, 2, 0).contiguous(), mask, K.to(self.K.dtype), self.world_to_cam)


@dataclass(frozen=True)
class FitConfig:
    """Every constant of the fit; defaults are the Inria 3D-GS 2023 values GSPR trains with."""

    iterations: int = 400  # GSPR reads point_cloud/iteration_400
    lr_means: float = 1.6e-4  # position_lr_init, multiplied by the scene extent
    lr_means_final: float = 1.6e-6  # position_lr_final, multiplied by the scene extent
    #: steps of the exponential position-lr decay. 3D-GS decays over position_lr_max_steps = 30000 and GSPR keeps
    #: that while stopping at 400, so the rate only falls to ~94 % of lr_means; set it to ``iterations`` to decay
    #: fully within the run.
    lr_means_max_steps: int = 30_000
    scene_extent: float | None = None  # None: 3D-GS's 1.1 x the radius of the camera centres
    lr_sh_dc: float = 0.0025  # feature_lr
    lr_sh_rest: float = 0.0025 / 20  # feature_lr / 20
    lr_opacity: float = 0.05  # opacity_lr (2023 default)
    lr_scales: float = 0.005  # scaling_lr
    lr_quats: float = 0.001  # rotation_lr
    adam_eps: float = 1e-15  # 3D-GS's Adam epsilon
    lambda_dssim: float = 0.2
    ssim_window: int = 11
    ssim_sigma: float = 1.5
    sh_degree: int = 3  # max degree; it rises by one every sh_degree_interval iterations from 0
    sh_degree_interval: int = 1000
    seed: int = 0
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: width the caller (the window -> views glue) downsamples camera images to; None keeps full resolution
    max_width: int | None = None
    #: intra-op threads (torch and the compiled kernel) during the fit; None keeps torch's current setting
    threads: int | None = None
    raster: RasterConfig = field(default_factory=RasterConfig)

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise ValueError(f"FitConfig.iterations must be >= 1, got {self.iterations}")
        if not 0 <= self.sh_degree <= 3:
            raise ValueError(f"FitConfig.sh_degree must be in [0, 3], got {self.sh_degree}")
        if self.max_width is not None and self.max_width < 8:
            raise ValueError(f"FitConfig.max_width must be >= 8 or None, got {self.max_width}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"FitConfig.threads must be >= 1 or None, got {self.threads}")
        if self.scene_extent is not None and self.scene_extent <= 0:
            raise ValueError(f"FitConfig.scene_extent must be > 0 or None, got {self.scene_extent}")
        LossConfig(self.lambda_dssim, self.ssim_window, self.ssim_sigma)  # validates

    @property
    def loss(self) -> LossConfig:
        return LossConfig(self.lambda_dssim, self.ssim_window, self.ssim_sigma)

    def active_sh_degree(self, iteration: int) -> int:
        """SH degree used at 1-based ``iteration`` (3D-GS raises it at multiples of the interval)."""
        return min(self.sh_degree, iteration // self.sh_degree_interval)


#: "paper": GSPR as published (full-resolution 1600 x 900 images, 400 iterations). "fast-cpu": what the service
#: runs on CPU; docs/rasteriser.md gives the benchmark behind its resolution and iteration count.
PRESETS: dict[str, FitConfig] = {
    "paper": FitConfig(),
    "fast-cpu": FitConfig(iterations=400, max_width=160, threads=1),
}


@dataclass
class FitResult:
    scene: GaussianScene
    losses: list[float]  # loss of every iteration
    seconds: float  # wall clock of the whole fit
    cpu_seconds: float  # process CPU time of the whole fit (all threads; on a shared machine less noisy than wall)
    timings_ms: dict[str, float]  # mean milliseconds per iteration of each stage
    iteration_ms: list[float]  # wall clock of every iteration
    raster: RasterTimings  # compiled-kernel stage totals (cpu backend)


def init_scene(points: np.ndarray, colors: np.ndarray) -> GaussianScene:
    """3D-GS initialisation from a coloured point cloud: isotropic scales of sqrt(mean squared distance to the 3
    nearest neighbours), identity rotations, opacity 0.1, DC colour (rgb - 0.5) / C0, higher SH zero."""
    points = np.asarray(points)
    colors = np.asarray(colors)
    if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all():
        raise ValueError(f"points must be a finite (N, 3) array, got shape {points.shape}")
    if colors.shape != points.shape:
        raise ValueError(f"colors must be (N, 3) like points {points.shape}, got {colors.shape}")
    if colors.size and (colors.min() < 0 or colors.max() > 1):
        raise ValueError("colors must lie in [0, 1]")
    n = len(points)
    if n <= INIT_NEIGHBOURS:
        raise ValueError(f"points needs more than {INIT_NEIGHBOURS} rows to initialise scales, got {n}")
    dist, _ = cKDTree(points).query(points, k=INIT_NEIGHBOURS + 1)
    dist2 = np.maximum((dist[:, 1:] ** 2).mean(axis=1), INIT_MIN_DIST2)
    log_scales = np.repeat(np.log(np.sqrt(dist2))[:, None], 3, axis=1)
    quats = np.zeros((n, 4), dtype=np.float32)
    quats[:, 0] = 1.0
    sh = np.zeros((n, SH_COEFFS, 3), dtype=np.float32)
    sh[:, 0] = (colors - 0.5) / SH_C0
    logit = math.log(INIT_OPACITY / (1 - INIT_OPACITY))
    return GaussianScene(
        means=points.astype(np.float32),
        log_scales=log_scales.astype(np.float32),
        quats=quats,
        sh=sh,
        opacity_logits=np.full(n, logit, dtype=np.float32),
    )


def scene_extent(views: list[TrainView]) -> float:
    """3D-GS's spatial lr scale: 1.1 x the largest distance of a camera centre from their mean (1 if they all
    coincide, where 3D-GS would freeze the positions)."""
    centres = torch.stack([torch.linalg.inv(v.world_to_cam.double())[:3, 3] for v in views])
    radius = float((centres - centres.mean(0)).norm(dim=1).max()) * EXTENT_MARGIN
    return radius if radius > 1e-9 else 1.0


def means_lr(config: FitConfig, extent: float, iteration: int) -> float:
    """3D-GS get_expon_lr_func (no delay): log-linear from lr_means to lr_means_final over max_steps."""
    t = min(max(iteration / config.lr_means_max_steps, 0.0), 1.0)
    lr = math.exp(math.log(config.lr_means) * (1 - t) + math.log(config.lr_means_final) * t)
    return lr * extent


class _ViewSampler:
    """3D-GS's viewpoint stack: pop a random remaining view, refill when empty."""

    def __init__(self, n: int, seed: int) -> None:
        self._n = n
        self._rng = random.Random(seed)
        self._stack: list[int] = []

    def next(self) -> int:
        if not self._stack:
            self._stack = list(range(self._n))
        return self._stack.pop(self._rng.randint(0, len(self._stack) - 1))


def view_loss(render: Tensor, view: TrainView, config: LossConfig, backend: str) -> Tensor:
    """Photometric loss of one view with GSPR's loss detach: dynamic-object pixels of the target are replaced by
    the detached render, so their error is zero and what the image shows there cannot steer the fit. As in
    3D-GS/yzslab, a masked pixel within the SSIM window of an unmasked one still passes that window's gradient."""
    target = view.image
    if view.dynamic_mask is not None:
        target = torch.where(view.dynamic_mask[..., None], render.detach(), target)
    return photometric_loss(render, target, config, backend)


def _check_views(views: list[TrainView]) -> None:
    if not views:
        raise ValueError("views must hold at least one TrainView")
    for i, v in enumerate(views):
        if not isinstance(v, TrainView):
            raise TypeError(f"views[{i}] must be a TrainView, got {type(v).__name__}")


@contextmanager
def _fit_runtime(threads: int | None) -> Iterator[None]:
    """Intra-op threads for the fit, and Python's cyclic GC paused: the loop creates no reference cycles, and the
    collector's full-heap passes (triggered by autograd's many small objects) cost about a tenth of the runtime."""
    previous = torch.get_num_threads()
    gc_was_enabled = gc.isenabled()
    if threads is not None:
        torch.set_num_threads(threads)
    gc.disable()
    try:
        yield
    finally:
        torch.set_num_threads(previous)
        if gc_was_enabled:
            gc.enable()


def fit(
    scene: GaussianScene,
    views: list[TrainView],
    config: FitConfig = FitConfig(),
    progress: Callable[[int, float], None] | None = None,
) -> FitResult:
    """Optimise ``scene`` (not modified) against ``views``; returns the fitted copy and the loss history."""
    _check_views(views)
    if len(scene) == 0:
        raise ValueError("scene has no Gaussians")
    with _fit_runtime(config.threads):
        return _fit(scene, views, config, progress)


def _fit(
    scene: GaussianScene, views: list[TrainView], config: FitConfig, progress: Callable[[int, float], None] | None
) -> FitResult:
    t_start, cpu_start = time.perf_counter(), time.process_time()
    backend = resolve_backend(config.raster.backend)
    raster_config = replace(config.raster, backend=backend)
    device = torch.device("cuda" if backend == "gsplat" else "cpu")
    loss_backend = "cpu" if backend == "cpu" else "torch"
    loss_config = config.loss

    def param(a: np.ndarray) -> Tensor:
        return torch.tensor(a, dtype=torch.float32, device=device).requires_grad_(True)

    means = param(scene.means)
    log_scales = param(scene.log_scales)
    quats = param(scene.quats)
    sh_dc = param(scene.sh[:, :1])
    sh_rest = param(scene.sh[:, 1:])
    opacity_logits = param(scene.opacity_logits)

    extent = config.scene_extent if config.scene_extent is not None else scene_extent(views)
    groups = [
        {"params": [means], "lr": means_lr(config, extent, 0), "name": "means"},
        {"params": [sh_dc], "lr": config.lr_sh_dc, "name": "sh_dc"},
        {"params": [opacity_logits], "lr": config.lr_opacity, "name": "opacity"},
        {"params": [log_scales], "lr": config.lr_scales, "name": "scales"},
        {"params": [quats], "lr": config.lr_quats, "name": "quats"},
    ]
    # Below the first SH raise f_rest gets exactly zero gradients, so Adam (zero moments) leaves it unchanged:
    # only optimise it when the run reaches a degree that uses it.
    optimise_rest = config.active_sh_degree(config.iterations) > 0
    if optimise_rest:
        groups.append({"params": [sh_rest], "lr": config.lr_sh_rest, "name": "sh_rest"})
    # the fused (single-kernel) Adam is the same update rule, several times faster than the per-op one on CPU
    optimizer = torch.optim.Adam(groups, lr=0.0, eps=config.adam_eps, fused=True)

    dev_views = [
        TrainView(
            v.image.to(device=device, dtype=torch.float32),
            None if v.dynamic_mask is None else v.dynamic_mask.to(device),
            v.K.to(device=device, dtype=torch.float32),
            v.world_to_cam.to(device=device, dtype=torch.float32),
        )
        for v in views
    ]
    centres = [torch.linalg.inv(v.world_to_cam)[:3, 3] for v in dev_views]
    background = torch.tensor(config.background, dtype=torch.float32, device=device)
    sampler = _ViewSampler(len(views), config.seed)
    raster_timings = RasterTimings()
    stages = dict.fromkeys(("prepare", "render", "loss", "backward", "optimizer"), 0.0)
    losses: list[float] = []
    iteration_ms: list[float] = []

    for iteration in range(1, config.iterations + 1):
        t0 = time.perf_counter()
        optimizer.param_groups[0]["lr"] = means_lr(config, extent, iteration)
        degree = config.active_sh_degree(iteration)
        index = sampler.next()
        view = dev_views[index]
        if degree == 0:
            colors = sh_to_rgb(sh_dc, None, 0)
        else:
            dirs = F.normalize(means - centres[index], dim=-1)
            colors = sh_to_rgb(torch.cat([sh_dc, sh_rest], dim=1), dirs, degree)
        scales = torch.exp(log_scales)
        opacities = torch.sigmoid(opacity_logits)
        t1 = time.perf_counter()
        out = rasterize(
            means, quats, scales, opacities, colors, view.world_to_cam, view.K, view.width, view.height,
            background, raster_config, raster_timings,
        )
        t2 = time.perf_counter()
        loss = view_loss(out.image, view, loss_config, loss_backend)
        t3 = time.perf_counter()
        loss.backward()
        if optimise_rest and sh_rest.grad is None:
            # 3D-GS feeds f_rest zero gradients while the degree is 0, so its Adam step count still advances
            sh_rest.grad = torch.zeros_like(sh_rest)
        t4 = time.perf_counter()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        t5 = time.perf_counter()
        for key, dt in zip(stages, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
            stages[key] += dt
        iteration_ms.append(1000.0 * (t5 - t0))
        value = float(loss.detach())
        losses.append(value)
        if progress is not None:
            progress(iteration, value)

    with torch.no_grad():
        sh_all = torch.cat([sh_dc, sh_rest], dim=1)
        fitted = GaussianScene(
            means=means.cpu().numpy().copy(),
            log_scales=log_scales.cpu().numpy().copy(),
            quats=quats.cpu().numpy().copy(),
            sh=sh_all.cpu().numpy().copy(),
            opacity_logits=opacity_logits.cpu().numpy().copy(),
        )
    timings_ms = {k: 1000.0 * v / config.iterations for k, v in stages.items()}
    return FitResult(
        fitted, losses, time.perf_counter() - t_start, time.process_time() - cpu_start, timings_ms, iteration_ms,
        raster_timings,
    )
