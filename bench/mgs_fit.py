"""MGS fit benchmark: the compiled CPU kernel against the plain-PyTorch reference and gsplat's PyTorch path.

Synthetic street scene (facades on both sides, clutter, GSPR-style dome), ~20k Gaussians, 6 cameras at the origin
looking around at 160 x 90. Everything is timed in one run, side by side, because these machines drift.
``--nuscenes-frame DIR`` adds a fit on the real nuScenes keyframe (a rough stand-in for the MGS prior: LiDAR above
the ground filter, coloured by nearest-pixel projection, 0.1 m voxels, no dome or masks) for real image content.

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
from gspr.mgs.raster import RasterConfig, native, rasterize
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


def nuscenes_frame_case(directory: Path, max_width: int):
    """Views and an initial scene from one real nuScenes keyframe (see the module docstring for what is left out)."""
    import cv2

    meta = json.loads((directory / "frame.json").read_text())
    lidar = np.fromfile(directory / meta["lidar"]["file"], dtype=np.float32).reshape(-1, 5)[:, :3]
    lidar = lidar[np.linalg.norm(lidar[:, :2], axis=1) > MIN_SENSOR_RANGE]
    lidar2ego = np.asarray(meta["lidar"]["lidar2ego"], dtype=np.float64)
    points = lidar @ lidar2ego[:3, :3].T + lidar2ego[:3, 3]
    points = points[points[:, 2] > GROUND_Z]
    colors = np.zeros_like(points)
    views = []
    for name, cam in meta["cameras"].items():
        image = cv2.cvtColor(cv2.imread(str(directory / f"{name}.jpg")), cv2.COLOR_BGR2RGB)
        K = np.asarray(cam["cam2img"], dtype=np.float64)[:3, :3]
        w2c = np.linalg.inv(np.asarray(cam["cam2ego"], dtype=np.float64))
        pc = points @ w2c[:3, :3].T + w2c[:3, 3]
        uv = pc @ K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = np.rint(uv[:, 0] / uv[:, 2]), np.rint(uv[:, 1] / uv[:, 2])
        seen = (pc[:, 2] > 0.1) & (u >= 0) & (u < image.shape[1]) & (v >= 0) & (v < image.shape[0])
        colors[seen] = image[v[seen].astype(int), u[seen].astype(int)] / 255.0
        view = TrainView(torch.from_numpy(image.astype(np.float32) / 255.0), None,
                         torch.from_numpy(K.astype(np.float32)), torch.from_numpy(w2c.astype(np.float32)))
        views.append(view.resized(max_width))
    cells = np.floor(points / VOXEL_M).astype(np.int64)
    _, first = np.unique(cells, axis=0, return_index=True)
    keep = np.sort(first)
    return init_scene(points[keep].astype(np.float32), colors[keep].astype(np.float32)), views


#: stand-in prior constants, GSPR's: keep LiDAR returns above 0.3 m, voxel-downsample at 0.1 m
GROUND_Z = 0.3
VOXEL_M = 0.1


def summarise(results: list, config: FitConfig) -> dict:
    """Timing summary over one or more fits run with the same config."""
    n = sum(len(r.losses) for r in results)
    iteration_ms = [t for r in results for t in r.iteration_ms]
    raster = [r.raster for r in results]
    fwd = max(sum(t.forward_calls for t in raster), 1)
    bwd = max(sum(t.backward_calls for t in raster), 1)
    return {
        "iterations": n,
        "threads": config.threads,
        "tile": config.raster.tile,
        "seconds": sum(r.seconds for r in results),
        "cpu_seconds": sum(r.cpu_seconds for r in results),
        "ms_per_iteration": 1000 * sum(r.seconds for r in results) / n,
        "cpu_ms_per_iteration": 1000 * sum(r.cpu_seconds for r in results) / n,
        "median_iteration_ms": float(np.median(iteration_ms)),
        "stages_ms": {k: sum(r.timings_ms[k] * len(r.losses) for r in results) / n for k in results[0].timings_ms},
        "kernel_ms": {
            "project_bin": sum(t.project_bin_ms for t in raster) / fwd,
            "composite": sum(t.composite_ms for t in raster) / fwd,
            "composite_backward": sum(t.composite_backward_ms for t in raster) / bwd,
            "project_backward": sum(t.project_backward_ms for t in raster) / bwd,
        },
        "loss_first": results[0].losses[0],
        "loss_last": results[-1].losses[-1],
    }


def time_fit(scene, views, config: FitConfig) -> dict:
    return summarise([fit(scene, views, config)], config)


def interleaved(scene, views, configs: dict[str, FitConfig], rounds: int) -> dict[str, dict]:
    """Run the configs in turn, ``rounds`` times, so that every one sees the same drift of this shared machine."""
    for config in configs.values():  # warm-up (kernel load, allocator, caches)
        fit(scene, views, replace(config, iterations=2))
    runs: dict[str, list] = {name: [] for name in configs}
    for _ in range(rounds):
        for name, config in configs.items():
            runs[name].append(fit(scene, views, config))
    return {name: summarise(runs[name], configs[name]) for name in configs}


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
        report["call_chain"] = [
            f"{frame.filename.split('site-packages/')[-1]}:{frame.lineno} {frame.name}"
            for frame in traceback.extract_tb(exc.__traceback__)
        ]
    report["nerfacc"] = (
        "not installed: _rasterize_to_pixels needs gsplat's CUDA rasterize_to_indices_in_range before it reaches "
        "nerfacc's accumulate, so nerfacc (0.5.3 is a py3-none-any wheel that JIT-builds CUDA) cannot make this "
        "path run on CPU"
    )
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, help="write the report here")
    parser.add_argument("--gaussians", type=int, default=20_000)
    parser.add_argument("--views", type=int, default=6)
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=90)
    parser.add_argument("--kernel-iterations", type=int, default=120, help="iterations timed per kernel variant")
    parser.add_argument("--reference-iterations", type=int, default=3, help="iterations timed for the reference")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds the timed iterations are split in")
    parser.add_argument("--preset", default="fast-cpu", choices=sorted(PRESETS))
    parser.add_argument("--tiles", default="8,16", help="tile sizes to time the kernel with")
    parser.add_argument("--threads", default="1,2", help="intra-op thread counts to time the kernel with")
    parser.add_argument("--widths", default="160,320", help="image widths (16:9) of the preset's per-window fit")
    parser.add_argument("--nuscenes-frame", type=Path, help="also fit the real nuScenes keyframe in this folder")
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
    rounds = args.rounds
    per_round = max(args.kernel_iterations // rounds, 1)
    variants = {
        f"threads{threads}_tile{tile}": replace(base, iterations=per_round, threads=threads,
                                                raster=RasterConfig(backend="cpu", tile=tile))
        for threads in [int(t) for t in args.threads.split(",")]
        for tile in [int(t) for t in args.tiles.split(",")]
    }
    kernel = interleaved(scene, views, variants, rounds)
    for key, summary in kernel.items():
        print(f"kernel {key}: {summary['median_iteration_ms']:.1f} ms/it wall (median), "
              f"{summary['cpu_ms_per_iteration']:.1f} ms/it CPU", summary)
    report["kernel"] = kernel
    best = min(kernel, key=lambda k: kernel[k]["median_iteration_ms"])
    # the reference and the best kernel variant, interleaved for a side-by-side ratio
    pair = {
        "kernel": variants[best],
        "reference": replace(variants[best], iterations=max(args.reference_iterations // rounds, 1),
                             raster=RasterConfig(backend="torch")),
    }
    side = interleaved(scene, views, pair, rounds)
    report["reference"] = side["reference"]
    report["kernel_beside_reference"] = side["kernel"]
    report["speedup_vs_reference"] = {
        "kernel_config": best,
        "kernel_ms": side["kernel"]["median_iteration_ms"],
        "reference_ms": side["reference"]["median_iteration_ms"],
        "ratio_wall": side["reference"]["median_iteration_ms"] / side["kernel"]["median_iteration_ms"],
        "ratio_cpu": side["reference"]["cpu_ms_per_iteration"] / side["kernel"]["cpu_ms_per_iteration"],
    }
    print(f"reference: {side['reference']['median_iteration_ms']:.0f} ms/it wall, "
          f"{side['reference']['cpu_ms_per_iteration']:.0f} ms/it CPU; speed-up of {best}: "
          f"{report['speedup_vs_reference']['ratio_wall']:.0f}x wall, "
          f"{report['speedup_vs_reference']['ratio_cpu']:.0f}x CPU")

    preset = PRESETS[args.preset]
    report["window_fit"] = {"preset": args.preset, "config": asdict(preset), "by_width": {}}
    for width in [int(w) for w in args.widths.split(",")]:
        height = round(width * args.height / args.width)
        w_scene, w_views = (scene, views) if width == args.width else synthetic_case(
            args.gaussians, args.views, width, height)
        window = time_fit(w_scene, w_views, replace(preset, max_width=None))
        report["window_fit"]["by_width"][str(width)] = window
        print(f"{args.preset} window fit at {width}x{height}: {window['seconds']:.2f} s wall, "
              f"{window['cpu_seconds']:.2f} s CPU, loss {window['loss_first']:.4f} -> {window['loss_last']:.4f}")
    if args.nuscenes_frame:
        real_scene, real_views = nuscenes_frame_case(args.nuscenes_frame, preset.max_width or 1600)
        real = time_fit(real_scene, real_views, replace(preset, max_width=None))
        real["gaussians"] = len(real_scene)
        real["resolution"] = [real_views[0].width, real_views[0].height]
        report["nuscenes_frame_fit"] = real
        print(f"nuScenes frame ({len(real_scene)} Gaussians, {real['resolution']}): {real['seconds']:.2f} s wall, "
              f"{real['cpu_seconds']:.2f} s CPU, loss {real['loss_first']:.4f} -> {real['loss_last']:.4f}")
    report["gsplat_torch_cpu"] = gsplat_torch_path(scene, views[0], RasterConfig())
    print("gsplat torch path:", {k: v for k, v in report["gsplat_torch_cpu"].items() if k != "call_chain"})
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2, default=str))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
