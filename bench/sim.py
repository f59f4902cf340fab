"""Simulator throughput: key frames per second for the six-camera rig plus one LiDAR model at a time.

    python bench/sim.py --json out/sim.json [--frames 12 --width 320 --height 180 --town default]
        [--lidar hdl32e,nuscenes,kitti,os128] [--streets] [--threads 1]

``--lidar`` names the units of ``gspr.sim.config.LIDAR_MODELS`` to time, one after another in one process (the
32-beam ``hdl32e`` / ``nuscenes``, the 64-beam ``kitti``, the 128-beam ``os128``); ``--streets`` builds the town
with the real-street options (15 cm kerbs, medians on 30 % of the roads, 3 % slopes).

Reports rendering alone (cast, shade, expose, LiDAR returns, boxes) and rendering plus writing (JPEG encoding,
msgpack, disk). Wall time on the shared 2-core machine depends on what else runs, so process CPU time per frame
and the load average are reported beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from gspr.data.dataset import DatasetWriter
from gspr.sim.config import LIDAR_MODELS, TOWN_PRESETS, SimConfig, with_real_streets
from gspr.sim.world import SimWorld


def run(args, model: str) -> dict:
    base = SimConfig()
    town = TOWN_PRESETS[args.town]
    if args.streets:
        town = with_real_streets(town)
    render = base.render if args.threads == 0 else replace(base.render, threads=args.threads,
                                                             workers=min(args.threads, base.render.workers))
    cfg = SimConfig(seed=args.seed, traversals=1, frames=args.frames + 1, town=town,
                    rig=replace(base.rig, width=args.width, height=args.height), lidar=LIDAR_MODELS[model],
                    render=render)
    load_before = os.getloadavg()
    t = time.perf_counter()
    world = SimWorld(cfg)
    world_s = time.perf_counter() - t
    t = time.perf_counter()
    sim = world.traversal(0)
    traversal_s = time.perf_counter() - t
    sim.frame(0)  # warm-up: first-touch allocations, BVH build on first cast

    wall, cpu, points = [], [], []
    for i in range(1, args.frames + 1):
        t, c = time.perf_counter(), time.process_time()
        f = sim.frame(i)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        points.append(len(f.frame.lidar))
    with tempfile.TemporaryDirectory() as tmp:
        writer = DatasetWriter(Path(tmp), "bench")
        tw = writer.traversal("t")
        t = time.perf_counter()
        for i in range(1, args.frames + 1):
            f = sim.frame(i)
            tw.add(f.frame, f.gt_pose)
        write_wall = time.perf_counter() - t
        tw.close()
        writer.close()
        bytes_per_frame = sum(p.stat().st_size for p in Path(tmp).rglob("*.msgpack")) / args.frames
    sim.close()

    lidar_rays = len(world.lidar.dirs_lidar)
    rays = len(world.cameras) * args.width * args.height + lidar_rays
    report = {
        "lidar_model": model,
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
        "config": {"cameras": len(world.cameras), "width": args.width, "height": args.height, "threads": args.threads,
                   "lidar_beams": cfg.lidar.beams, "lidar_rays": lidar_rays, "rays_per_frame": rays, "town": args.town,
                   "streets": args.streets, "static_triangles": len(sim.static.mesh), "frames": args.frames},
        "world_build_s": round(world_s, 3),
        "traversal_build_s": round(traversal_s, 3),
        "render_fps": round(args.frames / sum(wall), 3),
        "render_ms_median": round(1e3 * statistics.median(wall), 1),
        "render_cpu_ms_per_frame": round(1e3 * statistics.mean(cpu), 1),
        "render_and_write_fps": round(args.frames / write_wall, 3),
        "lidar_points_mean": round(statistics.mean(points), 1),
        "bytes_per_frame": round(bytes_per_frame),
    }
    c = report["config"]
    print(f"[{model}] {c['cameras']} x {args.width}x{args.height} cameras + {c['lidar_beams']}-beam LiDAR, {lidar_rays} "
          f"firings ({rays} rays/frame, {c['static_triangles']} static triangles, town {args.town}"
          f"{', real streets' if args.streets else ''})")
    print(f"  render: {report['render_fps']:.2f} frames/s (median {report['render_ms_median']:.0f} ms, "
          f"CPU {report['render_cpu_ms_per_frame']:.0f} ms/frame)   render+write: {report['render_and_write_fps']:.2f} frames/s")
    print(f"  world build {world_s:.2f} s, traversal scene {traversal_s:.2f} s, {report['lidar_points_mean']:.0f} LiDAR "
          f"points/frame, {bytes_per_frame / 1e3:.0f} kB/frame; load average {load_before[0]:.2f} -> {os.getloadavg()[0]:.2f}")
    return report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=12, help="timed frames (after one warm-up frame)")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=180)
    ap.add_argument("--town", default="default", choices=sorted(TOWN_PRESETS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lidar", default="hdl32e", help=f"comma-separated LiDAR models, of {sorted(LIDAR_MODELS)}")
    ap.add_argument("--streets", action="store_true", help="kerbs, medians and slopes (the real-street options)")
    ap.add_argument("--threads", type=int, default=0,
                    help="ray-casting and shading threads (0: the defaults, all cores); 1 gives a CPU time per frame "
                         "that other jobs on the machine disturb least")
    ap.add_argument("--json", type=Path, help="write the report here")
    args = ap.parse_args()
    models = [m.strip() for m in args.lidar.split(",") if m.strip()]
    unknown = [m for m in models if m not in LIDAR_MODELS]
    if unknown:
        ap.error(f"unknown LiDAR model(s) {unknown}; known: {sorted(LIDAR_MODELS)}")

    runs = [run(args, m) for m in models]
    report = {"command": "python " + " ".join(sys.argv),
              "machine": f"{platform.node()} ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)",
              "runs": runs}
    if len(runs) == 1:  # one model: its figures at the top level as before
        report.update(runs[0])
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
