"""Descriptor benchmark: seconds per window (voxelise + forward, batch 1) and per training tuple (9 clouds
forward + backward + Adam step), with peak memory, for each preset, on CPU with 2 torch threads.

Each measurement runs in its own subprocess so that ``ru_maxrss`` is that measurement's peak. ``fused`` is the
shipped graph-conv kernel, ``reference`` the straightforward formulation (same values), measured side by side.

    PYTHONPATH=. python bench/descriptor.py --json out/bench_descriptor.json [--presets gspr-l gspr fast-cpu]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

THREADS = 2
PRESETS = ("gspr-l", "gspr", "fast-cpu")
VARIANTS = ("fused", "reference")


def _worker(preset_name: str, mode: str, variant: str, repeats: int) -> dict:
    import numpy as np
    import torch

    torch.set_num_threads(THREADS)
    from gspr.gdg.config import preset
    from gspr.gdg.loss import tuple_loss
    from gspr.gdg.model import GDGModel
    from gspr.gdg.synthetic import SyntheticWorld
    from gspr.gdg.voxelize import voxelize

    config = dataclasses.replace(preset(preset_name), fused_conv=(variant == "fused"), knn_workers=THREADS)
    torch.manual_seed(0)
    model = GDGModel(config)
    world = SyntheticWorld(seed=0)
    scenes = [world.scene_at(60.0 + 20 * i, 150.0, 0.3 * i, seed=i) for i in range(9)]
    out: dict = {"gaussians_per_scene": int(np.mean([len(s) for s in scenes]))}
    if mode == "describe":
        model.eval()
        vox, fwd = [], []
        for r in range(repeats + 1):  # the first pass warms up
            scene = scenes[r % len(scenes)]
            t0 = time.perf_counter()
            rows = voxelize(scene, config.voxel).rows[: config.points]
            t1 = time.perf_counter()
            with torch.inference_mode():
                model(torch.from_numpy(rows[None]))
            t2 = time.perf_counter()
            if r:
                vox.append(t1 - t0)
                fwd.append(t2 - t1)
        out.update(voxelize_s=statistics.median(vox), forward_s=statistics.median(fwd),
                   window_s=statistics.median([a + b for a, b in zip(vox, fwd)]))
    else:
        rows = torch.from_numpy(np.stack([voxelize(s, config.voxel).rows[: config.points] for s in scenes]))
        model.train()
        opt = torch.optim.Adam(model.parameters(), lr=1e-5)
        steps = []
        for r in range(repeats + 1):
            t0 = time.perf_counter()
            opt.zero_grad()
            loss = tuple_loss(model(rows, torch.Generator().manual_seed(r)), 2)
            loss.backward()
            opt.step()
            if r:
                steps.append(time.perf_counter() - t0)
        out.update(tuple_s=statistics.median(steps))
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out["parameters"] = model.parameter_count()
    return out


def _run(preset_name: str, mode: str, variant: str, repeats: int) -> dict:
    cmd = [sys.executable, __file__, "--worker", preset_name, mode, variant, "--repeats", str(repeats)]
    env = dict(os.environ, OMP_NUM_THREADS=str(THREADS))
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if done.returncode:
        raise RuntimeError(f"{preset_name} {mode} {variant} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, help="write the report here")
    parser.add_argument("--presets", nargs="+", default=list(PRESETS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions per measurement (median)")
    parser.add_argument("--train-repeats", type=int, default=3)
    parser.add_argument("--worker", nargs=3, metavar=("PRESET", "MODE", "VARIANT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(_worker(*args.worker, repeats=args.repeats)))
        return

    report: dict = {
        "command": " ".join(["python", "bench/descriptor.py", *sys.argv[1:]]),
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(), "torch_threads": THREADS,
                    "load_average_1m": os.getloadavg()[0]},
        "presets": {},
    }
    for name in args.presets:
        entry: dict = {}
        for variant in args.variants:
            describe = _run(name, "describe", variant, args.repeats)
            training = _run(name, "train", variant, args.train_repeats)
            entry[variant] = {
                "voxelize_s": describe["voxelize_s"], "forward_s": describe["forward_s"], "window_s": describe["window_s"],
                "describe_peak_rss_mb": describe["peak_rss_mb"], "train_tuple_s": training["tuple_s"],
                "train_peak_rss_mb": training["peak_rss_mb"], "tuples_per_hour": 3600.0 / training["tuple_s"],
            }
            entry["parameters"] = describe["parameters"]
            entry["gaussians_per_scene"] = describe["gaussians_per_scene"]
            print(f"{name:9s} {variant:9s} window {describe['window_s']:.3f} s (voxelise {describe['voxelize_s']:.3f}, "
                  f"forward {describe['forward_s']:.3f}) peak {describe['peak_rss_mb']:.0f} MB | train tuple "
                  f"{training['tuple_s']:.2f} s peak {training['peak_rss_mb']:.0f} MB", flush=True)
        if "fused" in entry and "reference" in entry:
            entry["speedup"] = {
                "forward": entry["reference"]["forward_s"] / entry["fused"]["forward_s"],
                "train_tuple": entry["reference"]["train_tuple_s"] / entry["fused"]["train_tuple_s"],
            }
        report["presets"][name] = entry
    report["machine"]["load_average_1m_end"] = os.getloadavg()[0]
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
