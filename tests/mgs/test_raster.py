"""Rasteriser tests: the reference against analytic values and finite differences, the compiled CPU kernel
against the reference (values and gradients) on scenes built to hit the awkward cases."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from gspr.mgs.raster import RasterConfig, RasterTimings, rasterize, sh_to_rgb
from gspr.mgs.raster import native

# cpu vs torch in float32 differ by rounding (polynomial exp, summation order, FMA): pixels agree to IMAGE_ATOL,
# gradients to GRAD_RTOL of the largest component of the same tensor. A threshold test (alpha >= alpha_min,
# transmittance >= t_min) taken on a value within rounding of its threshold may go either way; such a flip moves
# a pixel by at most about alpha_min, so up to FLIP_FRACTION of the pixels may differ by up to FLIP_ATOL, and the
# gradients of the Gaussians composited at such a pixel (up to GRAD_FLIP_FRACTION of them) may differ more; the
# whole gradient must still agree to GRAD_L2_RTOL in relative L2 norm.
IMAGE_ATOL = 2e-5
FLIP_ATOL = 5e-3
FLIP_FRACTION = 0.005
GRAD_RTOL = 1e-4
GRAD_FLIP_FRACTION = 0.01
GRAD_L2_RTOL = 2e-2


def assert_render_close(actual: torch.Tensor, expected: torch.Tensor) -> None:
    err = (actual - expected).abs()
    if err.ndim == 3:
        err = err.amax(-1)
    assert err.max() <= FLIP_ATOL, f"max pixel error {err.max():.3g}"
    assert (err > IMAGE_ATOL).float().mean() <= FLIP_FRACTION, f"{int((err > IMAGE_ATOL).sum())} pixels differ"


def assert_grad_close(actual: torch.Tensor, expected: torch.Tensor, name: str) -> None:
    scale = expected.abs().max()
    assert scale > 0, f"{name}: the scene gives no gradient"
    rel_l2 = (actual - expected).norm() / expected.norm()
    assert rel_l2 <= GRAD_L2_RTOL, f"{name}: relative L2 error {rel_l2:.3g}"
    per_gaussian = (actual - expected).abs().reshape(len(actual), -1).amax(-1)
    off = (per_gaussian > GRAD_RTOL * scale).float().mean()
    assert off <= GRAD_FLIP_FRACTION, f"{name}: {off:.1%} of the Gaussians have gradients off"


@pytest.fixture(scope="module")
def kernels():
    return native.load()


def camera(width: int, height: int, focal: float, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    K = torch.tensor([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1]], dtype=dtype)
    return torch.eye(4, dtype=dtype), K


def look_at(eye, target, dtype=torch.float32) -> torch.Tensor:
    """OpenCV world_to_cam of a camera at ``eye`` looking at ``target`` with world -y roughly up in the image."""
    eye, target = torch.tensor(eye, dtype=dtype), torch.tensor(target, dtype=dtype)
    z = target - eye
    z = z / z.norm()
    x = torch.linalg.cross(torch.tensor([0.0, 0.0, 1.0], dtype=dtype), z)
    if x.norm() < 1e-6:
        x = torch.tensor([1.0, 0.0, 0.0], dtype=dtype)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    R = torch.stack([x, y, z])
    w2c = torch.eye(4, dtype=dtype)
    w2c[:3, :3] = R
    w2c[:3, 3] = -R @ eye
    return w2c


def random_scene(seed: int, n: int, kind: str, dtype=torch.float32) -> dict:
    g = torch.Generator().manual_seed(seed)

    def rand(*shape):
        return torch.rand(*shape, generator=g, dtype=dtype)

    def randn(*shape):
        return torch.randn(*shape, generator=g, dtype=dtype)

    width, height = 40, 28
    w2c, K = camera(width, height, focal=32.0, dtype=dtype)
    means = randn(n, 3) * torch.tensor([1.2, 0.8, 0.8], dtype=dtype) + torch.tensor([0.0, 0.0, 3.5], dtype=dtype)
    scales = rand(n, 3) * 0.25 + 0.02
    if kind == "near":  # a third of the Gaussians straddle or sit in front of the near plane
        means[: n // 3, 2] = rand(n // 3) * 0.5
    elif kind == "offscreen":  # many centres outside the image, some far outside with large extents
        means[:, :2] = randn(n, 2) * 4.0
        scales[: n // 5] *= 6.0
    elif kind == "ties":  # groups of exactly equal depths
        means[:, 2] = torch.round(means[:, 2] * 2) / 2
    elif kind == "overlap":  # a dense pile: many rows terminate early
        means = randn(n, 3) * 0.3 + torch.tensor([0.0, 0.0, 3.0], dtype=dtype)
        scales = rand(n, 3) * 0.3 + 0.1
    elif kind == "rotated":  # a general camera pose
        w2c = look_at([2.0, -1.0, -1.0], [0.0, 0.0, 3.5], dtype=dtype)
    opacities = rand(n) * 0.98 + 0.01
    if kind == "opaque":  # a quarter saturate alpha_max = 0.99 near their centres
        opacities[: n // 4] = 0.999
    return dict(
        means=means,
        quats=randn(n, 4),
        scales=scales,
        opacities=opacities,
        colors=rand(n, 3),
        world_to_cam=w2c,
        K=K,
        width=width,
        height=height,
    )


PARAMS = ("means", "quats", "scales", "opacities", "colors")


def render_with_grads(scene: dict, config: RasterConfig, background: torch.Tensor | None):
    leaves = {k: scene[k].detach().clone().requires_grad_(True) for k in PARAMS}
    out = rasterize(**{**scene, **leaves}, background=background, config=config)
    # an arbitrary fixed linear functional of both outputs, so that every output pixel's gradient matters
    gi = torch.sin(torch.arange(out.image.numel(), dtype=out.image.dtype)).reshape(out.image.shape)
    ga = torch.cos(torch.arange(out.alpha.numel(), dtype=out.alpha.dtype)).reshape(out.alpha.shape)
    ((out.image * gi).sum() + (out.alpha * ga).sum()).backward()
    return out.image.detach(), out.alpha.detach(), {k: v.grad for k, v in leaves.items()}


@pytest.mark.parametrize("tile", [8, 16])
@pytest.mark.parametrize(
    "seed,n,kind", [(0, 300, "plain"), (1, 300, "near"), (2, 400, "offscreen"), (3, 300, "ties"),
                    (4, 400, "overlap"), (5, 300, "rotated"), (6, 400, "opaque")]
)
def test_cpu_matches_reference(kernels, seed, n, kind, tile):
    scene = random_scene(seed, n, kind)
    background = torch.tensor([0.2, 0.5, 0.1])
    ref = render_with_grads(scene, RasterConfig(backend="torch", tile=tile), background)
    cpu = render_with_grads(scene, RasterConfig(backend="cpu", tile=tile), background)
    assert ref[1].max() > 0.5, "the scene must actually cover the image"
    assert_render_close(cpu[0], ref[0])
    assert_render_close(cpu[1], ref[1])
    for k in PARAMS:
        assert_grad_close(cpu[2][k], ref[2][k], k)


def test_cases_exercise_culling_and_termination(kernels):
    """The near and overlap scenes really contain culled Gaussians and pixels that stop early."""
    near = random_scene(1, 300, "near")
    _, _, grads = render_with_grads(near, RasterConfig(backend="cpu"), None)
    behind = near["means"][:, 2] <= RasterConfig().near
    assert behind.sum() > 10 and torch.all(grads["colors"][behind] == 0)
    pile = random_scene(4, 400, "overlap")
    out = rasterize(**pile, config=RasterConfig(backend="torch"))
    assert (1 - out.alpha).min() < 1e-3  # transmittance driven to the termination threshold somewhere


def test_single_gaussian_peak_and_profile():
    """An isotropic Gaussian lands on its projected pixel with the analytic EWA profile and eps2d dilation."""
    width, height, focal, z, s, opacity = 33, 25, 50.0, 4.0, 0.08, 0.8
    w2c, K = camera(width, height, focal, dtype=torch.float64)
    u0, v0 = 20, 9
    cx, cy = K[0, 2].item(), K[1, 2].item()
    x, y = (u0 - cx) * z / focal, (v0 - cy) * z / focal
    mean = torch.tensor([[x, y, z]], dtype=torch.float64)
    color = torch.tensor([[0.9, 0.4, 0.1]], dtype=torch.float64)
    bg = torch.tensor([0.0, 0.1, 0.2], dtype=torch.float64)
    # Sigma_cam = s^2 I, so Sigma_2d = s^2 J J^T + eps2d I with the perspective Jacobian at (x, y, z)
    jac = torch.tensor([[focal / z, 0, -focal * x / z**2], [0, focal / z, -focal * y / z**2]], dtype=torch.float64)
    cov2d = s * s * jac @ jac.T + RasterConfig().eps2d * torch.eye(2, dtype=torch.float64)
    conic = torch.linalg.inv(cov2d)
    for backend in ("torch", "cpu"):
        out = rasterize(
            mean, torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64), torch.full((1, 3), s, dtype=torch.float64),
            torch.tensor([opacity], dtype=torch.float64), color, w2c, K, width, height, bg,
            RasterConfig(backend=backend),
        )
        peak = torch.nonzero(out.alpha == out.alpha.max())
        assert peak.tolist() == [[v0, u0]], backend
        assert out.alpha[v0, u0].item() == pytest.approx(opacity, rel=1e-6)
        expected_peak = (opacity * color[0] + (1 - opacity) * bg).tolist()
        assert out.image[v0, u0].tolist() == pytest.approx(expected_peak, rel=1e-6)
        for du, dv in ((1, 0), (0, 2), (2, -1), (-3, 1)):
            d = torch.tensor([du, dv], dtype=torch.float64)
            expected = opacity * math.exp(-0.5 * float(d @ conic @ d))
            assert out.alpha[v0 + dv, u0 + du].item() == pytest.approx(expected, rel=1e-5), (backend, du, dv)


@pytest.mark.parametrize("backend", ["torch", "cpu"])
def test_depth_ties_composite_in_id_order(backend):
    width, height = 17, 15  # odd: the centre pixel sits exactly on the principal point
    w2c, K = camera(width, height, 20.0)
    means = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0]])
    quats = torch.tensor([[1.0, 0, 0, 0]] * 2)
    scales = torch.full((2, 3), 0.3)
    opac = torch.tensor([0.6, 0.6])
    red_first = torch.tensor([[1.0, 0, 0], [0, 0, 1.0]])
    cfg = RasterConfig(backend=backend)
    a = rasterize(means, quats, scales, opac, red_first, w2c, K, width, height, config=cfg).image
    b = rasterize(means, quats, scales, opac, red_first.flip(0), w2c, K, width, height, config=cfg).image
    centre = (height - 1) // 2, (width - 1) // 2
    assert a[centre][0].item() > a[centre][2].item()  # id 0 (red) is in front
    assert b[centre][2].item() > b[centre][0].item()
    # weights 0.6 and 0.4 * 0.6 at the peak pixel
    ratio = a[centre][0].item() / a[centre][2].item()
    assert ratio == pytest.approx(1 / 0.4, rel=1e-4)


def test_reference_gradcheck_float64():
    """Finite differences on a tiny float64 scene (gradcheck fast mode: random directions in input and output
    space) show that the reference's autograd graph is complete and correct."""
    scene = random_scene(7, 5, "plain", dtype=torch.float64)
    scene["width"], scene["height"] = 12, 10
    scene["K"] = torch.tensor([[9.0, 0, 5.5], [0, 9.0, 4.5], [0, 0, 1]], dtype=torch.float64)
    scene["means"][:, :2] *= 0.3
    cfg = RasterConfig(backend="torch", tile=8)
    fixed = {k: v for k, v in scene.items() if k not in PARAMS}
    bg = torch.tensor([0.3, 0.2, 0.1], dtype=torch.float64)

    def f(means, quats, scales, opacities, colors):
        out = rasterize(means, quats, scales, opacities, colors, **fixed, background=bg, config=cfg)
        return out.image, out.alpha

    inputs = tuple(scene[k].clone().requires_grad_(True) for k in PARAMS)
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True)


def test_cpu_records_stage_timings(kernels):
    scene = random_scene(0, 100, "plain")
    timings = RasterTimings()
    leaves = {k: scene[k].clone().requires_grad_(True) for k in PARAMS}
    rasterize(**{**scene, **leaves}, config=RasterConfig(backend="cpu"), timings=timings).image.sum().backward()
    assert timings.forward_calls == 1 and timings.backward_calls == 1
    assert timings.composite_ms > 0 and timings.project_bin_ms > 0


def test_bad_arguments_name_the_field():
    scene = random_scene(0, 10, "plain")
    with pytest.raises(ValueError, match="quats"):
        rasterize(**{**scene, "quats": scene["quats"][:, :3]})
    with pytest.raises(ValueError, match="width"):
        rasterize(**{**scene, "width": 0})
    with pytest.raises(ValueError, match="background"):
        rasterize(**scene, background=torch.zeros(4))
    with pytest.raises(ValueError, match="tile"):
        RasterConfig(tile=12)
    with pytest.raises(ValueError, match="backend"):
        RasterConfig(backend="opengl")


def test_import_does_not_compile():
    code = (
        "import sys, gspr.mgs.raster as r; from gspr.mgs.raster import native;"
        "assert native.load.cache_info().currsize == 0;"
        "assert not any(m.startswith('gspr_mgs_native') for m in sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_stale_build_lock_is_removed_and_a_fresh_one_kept(tmp_path):
    assert native.clear_stale_lock(tmp_path) is False  # no lock
    lock = tmp_path / "lock"
    lock.touch()
    assert native.clear_stale_lock(tmp_path) is False and lock.exists()  # a build may be running
    old = lock.stat().st_mtime - native.STALE_LOCK_S - 60
    os.utime(lock, (old, old))
    assert native.clear_stale_lock(tmp_path) is True and not lock.exists()


def test_a_killed_build_does_not_hang_the_next_load(kernels):
    """torch waits without limit for a lock a killed build left behind; load() must clear it (fresh process,
    the extension already built by the fixture)."""
    lock = native.build_directory() / "lock"
    lock.touch()
    old = lock.stat().st_mtime - native.STALE_LOCK_S - 60
    os.utime(lock, (old, old))
    try:
        code = "from gspr.mgs.raster import native; native.load()"
        subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
    finally:
        lock.unlink(missing_ok=True)


def test_each_checkout_builds_in_its_own_directory(monkeypatch, tmp_path):
    here = native.build_directory()
    monkeypatch.setattr(native, "CSRC", tmp_path / "csrc")
    (tmp_path / "csrc").mkdir()
    for name in native.SOURCES + native.HEADERS:
        (tmp_path / "csrc" / name).write_bytes((Path(native.__file__).parent / "csrc" / name).read_bytes())
    assert native.build_directory() != here  # same sources elsewhere: torch would rebuild, so another directory


def test_sh_to_rgb_degree0_and_view_dependence():
    g = torch.Generator().manual_seed(0)
    sh = torch.randn(50, 16, 3, generator=g) * 0.3
    dirs = torch.nn.functional.normalize(torch.randn(50, 3, generator=g), dim=-1)
    dc_only = sh_to_rgb(sh, None, 0)
    torch.testing.assert_close(dc_only, torch.clamp_min(0.28209479177387814 * sh[:, 0] + 0.5, 0))
    assert torch.equal(sh_to_rgb(sh, dirs, 0), dc_only)
    full = sh_to_rgb(sh, dirs, 3)
    assert not torch.allclose(full, dc_only)
    # degree-1 terms are linear in the direction: flipping it mirrors their contribution
    sh1 = sh.clone()
    sh1[:, 4:] = 0
    plus, minus = sh_to_rgb(sh1, dirs, 1), sh_to_rgb(sh1, -dirs, 1)
    unclamped = (plus > 0) & (minus > 0)
    torch.testing.assert_close((plus + minus)[unclamped] / 2, (0.28209479177387814 * sh[:, 0] + 0.5)[unclamped])
    with pytest.raises(ValueError, match="dirs"):
        sh_to_rgb(sh, None, 2)
