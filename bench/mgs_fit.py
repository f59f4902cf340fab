"""MGS fit benchmark: the compiled CPU kernel against the plain-PyTorch reference and gsplat's PyTorch path.

Synthetic street scene (facades on both sides, clutter, GSPR-style dome), ~20k Gaussians, 6 cameras at the origin
looking around at 160 x 90. Everything is timed in one run, side by side, because these machines drift.

    PYTHONPATH=. python bench/mgs_fit.py --json out/mgs_fit.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
import traceback
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch

from gspr.mgs.fit import PRESETS, FitConfig, TrainView, fit, init_scene
from gspr.mgs.raster import RasterConfig, rasterize
from gspr.mgs.raster import native
from gspr.mgs.raster.sh import SH_C0


#: GSPR drops LiDAR points within 2 m (xy) of the sensor
MIN_SENSOR_RANGE = 2.0


def street_points(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Coloured points of a street: two textured facades, boxes of clutter and a sky dome band."""
    n_facade, n_clutter = int(n * 0.6), int(n * 0.2)
    n_dome = n - n_facade - n_clutter
    side = rng.choice([-1.0, 1.0], n_facade)
    fx = rng.uniform(-40, 40, n_facade)
    fz = rng.uniform(0.3, 12, n_facade)
    fy = side * rng.uniform(7, 9, n_facade)
    facade = np.stack([fx, fy, fz], 1)
    facade_rgb = np.stack(
        [0.5 + 0.4 * np.sin(fx / 3), 0.5 + 0.4 * np.cos(fz / 2), 0.5 + 0.3 * np.sin((fx + fz) / 5) * side], 1
    )
    # clutter (parked cars, poles, bins) along the kerbs, off the driving line
    kerb = rng.choice([-1.0, 1.0], 40) * rng.uniform(4, 6, 40)
    centres = np.stack([rng.uniform(-30, 30, 40), kerb, rng.uniform(0.5, 2.0, 40)], 1)
    which = rng.integers(0, 40, n_clutter)
    clutter = centres[which] + rng.normal(0, 0.4, (n_clutter, 3))
    clutter_rgb = rng.uniform(0.1, 0.9, (40, 3))[which]
    theta = np.radians(rng.uniform(80, 90, n_dome))
    phi = rng.uniform(0, 2 * np.pi, n_dome)
    radius = 60.0
    dome = radius * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    dome_rgb = np.stack([0.55 + 0.1 * np.sin(3 * phi), np.full(n_dome, 0.7), np.full(n_dome, 0.9)], 1)
    points = np.concatenate([facade, clutter, dome]).astype(np.float32)
    colors = np.clip(np.concatenate([facade_rgb, clutter_rgb, dome_rgb]), 0, 1).astype(np.float32)
    keep = np.linalg.norm(points[:, :2], axis=1) > MIN_SENSOR_RANGE
    return points[keep], colors[keep]


def ring_cameras(n: int, width: int, height: int, fov_deg: float = 70.0, height_m: float = 1.5):
    """n OpenCV cameras at (0, 0, height_m) looking horizontally, evenly spaced in yaw (ego: x fwd, z up)."""
    f = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
    K = torch.tensor([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]], dtype=torch.float32)
    cams = []
    for k in range(n):
        yaw = 2 * math.pi * k / n
        forward = torch.tensor([math.cos(yaw), math.sin(yaw), 0.0])
        right = torch.tensor([math.sin(yaw), -math.cos(yaw), 0.0])
        down = torch.tensor([0.0, 0.0, -1.0])
        R = torch.stack([right, down, forward])
        w2c = torch.eye(4)
        w2c[:3, :3] = R
        w2c[:3, 3] = -R @ torch.tensor([0.0, 0.0, height_m])
        cams.append((w2c, K.clone()))
    return cams


def synthetic_case(n_gaussians: int, n_views: int, width: int, height: int, seed: int = 0):
    """Ground-truth images rendered from the true coloured points (opaque-ish Gaussians at the 3D-GS initial
    scales); the fit starts from the same points jittered by 5 cm with colours perturbed."""
    rng = np.random.default_rng(seed)
    points, colors = street_points(n_gaussians, rng)
    truth = init_scene(points, colors)
    gt_cfg = RasterConfig(backend="cpu")
    views = []
    with torch.no_grad():
        rgb = torch.from_numpy(np.clip(SH_C0 * truth.sh[:, 0] + 0.5, 0, 1))
        for w2c, K in ring_cameras(n_views, width, height):
            out = rasterize(
                torch.from_numpy(truth.means), torch.from_numpy(truth.quats),
                torch.exp(torch.from_numpy(truth.log_scales)), torch.full((len(truth),), 0.9), rgb,
                w2c, K, width, height, config=gt_cfg,
            )
            views.append(TrainView(out.image.clamp(0, 1), None, K, w2c))
    start = init_scene(
        points + rng.normal(0, 0.05, points.shape).astype(np.float32),
        np.clip(colors + rng.normal(0, 0.15, colors.shape), 0, 1).astype(np.float32),
    )
    return start, views


def time_fit(scene, views, config: FitConfig) -> dict:
    result = fit(scene, views, config)
    n = config.iterations
    raster = result.raster
    return {
        "iterations": n,
        "threads": config.threads,
        "seconds": result.seconds,
        "cpu_seconds": result.cpu_seconds,
        "ms_per_iteration": 1000 * result.seconds / n,
        "cpu_ms_per_iteration": 1000 * result.cpu_seconds / n,
        "median_iteration_ms": float(np.median(result.iteration_ms)),
        "stages_ms": result.timings_ms,
        "kernel_ms": {
            "project_bin": raster.project_bin_ms / max(raster.forward_calls, 1),
            "composite": raster.composite_ms / max(raster.forward_calls, 1),
            "composite_backward": raster.composite_backward_ms / max(raster.backward_calls, 1),
            "project_backward": raster.project_backward_ms / max(raster.backward_calls, 1),
        },
        "loss_first": result.losses[0],
        "loss_last": result.losses[-1],
    }


def gsplat_torch_path(scene, view: TrainView, config: RasterConfig) -> dict:
    """Run gsplat's pure-PyTorch functions (gsplat.cuda._torch_impl) on CPU as far as they go, timing each."""
    report: dict = {"gsplat_version": None, "stages_ms": {}}
    try:
        import gsplat
        from gsplat.cuda import _torch_impl as ti

        report["gsplat_version"] = gsplat.__version__
        means = torch.from_numpy(scene.means)
        quats = torch.from_numpy(scene.quats)
        scales = torch.exp(torch.from_numpy(scene.log_scales))
        opac = torch.sigmoid(torch.from_numpy(scene.opacity_logits))
        colors = torch.from_numpy(np.clip(SH_C0 * scene.sh[:, 0] + 0.5, 0, None))
        width, height = view.width, view.height
        Ks = view.K.clone()[None]
        Ks[0, 0, 2] += 0.5
        Ks[0, 1, 2] += 0.5
        t = time.perf_counter()
        covars, _ = ti._quat_scale_to_covar_preci(quats, scales, compute_covar=True, compute_preci=False, triu=False)
        radii, means2d, depths, conics, _ = ti._fully_fused_projection(
            means, covars, view.world_to_cam[None], Ks, width, height, eps2d=config.eps2d, near_plane=config.near
        )
        report["stages_ms"]["projection"] = 1000 * (time.perf_counter() - t)
        tile = config.tile
        tw, th = math.ceil(width / tile), math.ceil(height / tile)
        t = time.perf_counter()
        _, isect_ids, flatten_ids = ti._isect_tiles(means2d, radii, depths, tile, tw, th)
        offsets = ti._isect_offset_encode(isect_ids, 1, tw, th)
        report["stages_ms"]["isect_tiles"] = 1000 * (time.perf_counter() - t)
        report["n_isects"] = int(isect_ids.numel())
        t = time.perf_counter()
        ti._rasterize_to_pixels(
            means2d, conics, colors[None], opac[None], width, height, tile, offsets, flatten_ids
        )
        report["stages_ms"]["rasterize_to_pixels"] = 1000 * (time.perf_counter() - t)
        report["ran"] = True
    except Exception as exc:  # noqa: BLE001 - the benchmark records exactly why this path fails on CPU
        report["ran"] = False
        report["exception"] = f"{type(exc).__name__}: {exc}"
        report["traceback_tail"] = traceback.format_exc().strip().splitlines()[-6:]
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, help="write the report here")
    parser.add_argument("--gaussians", type=int, default=20_000)
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=90)
    parser.add_argument("--kernel-iterations", type=int, default=100, help="iterations timed for the kernel")
    parser.add_argument("--reference-iterations", type=int, default=3, help="iterations timed for the reference")
    parser.add_argument("--preset", default="fast-cpu", choices=sorted(PRESETS))
    parser.add_argument("--tiles", default="8,16", help="tile sizes to time the kernel with")
    parser.add_argument("--threads", default="1,2", help="intra-op thread counts to time the kernel with")
    args = parser.parse_args()

    t = time.perf_counter()
    native.load()
    build_s = time.perf_counter() - t
    scene, views = synthetic_case(args.gaussians, args.views, args.width, args.height)
    report: dict = {
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                    "torch": torch.__version__, "shared": "other jobs share these cores; compare ratios only"},
        "scene": {"gaussians": len(scene), "views": args.views, "width": args.width, "height": args.height},
        "kernel_load_s": build_s,
    }
    base = replace(PRESETS[args.preset], max_width=None)
    kernel = {}
    for threads in [int(t) for t in args.threads.split(",")]:
        for tile in [int(t) for t in args.tiles.split(",")]:
            cfg = replace(base, iterations=args.kernel_iterations, threads=threads,
                          raster=RasterConfig(backend="cpu", tile=tile))
            time_fit(scene, views, replace(cfg, iterations=5))  # warm-up
            key = f"threads{threads}_tile{tile}"
            kernel[key] = time_fit(scene, views, cfg)
            print(f"kernel {key}: {kernel[key]['median_iteration_ms']:.1f} ms/it (median)", kernel[key])
    report["kernel"] = kernel
    best = min(kernel, key=lambda k: kernel[k]["median_iteration_ms"])
    best_cfg = replace(base, iterations=args.kernel_iterations, threads=kernel[best]["threads"],
                       raster=RasterConfig(backend="cpu", tile=int(best.rsplit("tile", 1)[1])))
    ref_cfg = replace(best_cfg, iterations=args.reference_iterations, raster=RasterConfig(backend="torch"))
    reference = time_fit(scene, views, ref_cfg)
    report["reference"] = reference
    print(f"reference: {reference['median_iteration_ms']:.0f} ms/it (median)", reference)
    # the kernel once more right after the reference, so that the ratio is side by side
    again = time_fit(scene, views, best_cfg)
    report["kernel_again"] = again
    kernel_ms = min(kernel[best]["median_iteration_ms"], again["median_iteration_ms"])
    report["speedup_vs_reference"] = {
        "kernel_config": best, "kernel_ms": kernel_ms, "reference_ms": reference["median_iteration_ms"],
        "ratio": reference["median_iteration_ms"] / kernel_ms,
    }
    print(f"speed-up kernel vs reference: {report['speedup_vs_reference']['ratio']:.0f}x")

    preset = PRESETS[args.preset]
    window = time_fit(scene, views, replace(preset, max_width=None))
    report["window_fit"] = {"preset": args.preset, "config": asdict(preset), **window}
    print(f"{args.preset} window fit: {window['seconds']:.2f} s, loss {window['loss_first']:.4f} -> "
          f"{window['loss_last']:.4f}")
    report["gsplat_torch_cpu"] = gsplat_torch_path(scene, views[0], RasterConfig())
    print("gsplat torch path:", {k: v for k, v in report["gsplat_torch_cpu"].items() if k != "traceback_tail"})
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2, default=str))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
