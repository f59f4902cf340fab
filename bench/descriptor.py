"""Descriptor benchmark: seconds per window (voxelise + forward, batch 1) and per training tuple (9 clouds
forward + backward + Adam step), with peak memory, for each preset, on CPU with 2 torch threads.

Timings of ``fused`` (the shipped graph-conv kernel) and ``reference`` (the straightforward formulation, same
values) run interleaved in one process per preset, so the machine's drift hits both alike; each peak-memory
figure comes from its own subprocess so that ``ru_maxrss`` is that measurement's alone.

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

from bench._machine import cpu_model, write_report

THREADS = 2
PRESETS = ("gspr-l", "gspr", "fast-cpu")
VARIANTS = ("fused", "reference")


def _setup(preset_name: str):
    import numpy as np
    import torch

    torch.set_num_threads(THREADS)
    from gspr.gdg.config import preset
    from gspr.gdg.model import GDGModel
    from gspr.gdg.synthetic import SyntheticWorld

    world = SyntheticWorld(seed=0)
    scenes = [world.scene_at(60.0 + 20 * i, 150.0, 0.3 * i, seed=i) for i in range(9)]
    models = {}
    for variant in VARIANTS:
        config = dataclasses.replace(preset(preset_name), fused_conv=(variant == "fused"), knn_workers=THREADS)
        torch.manual_seed(0)  # identical weights for both variants
        models[variant] = GDGModel(config)
    return np, torch, scenes, models


def _describe_once(torch, model, scene) -> tuple[float, float]:
    from gspr.gdg.voxelize import voxelize

    t0 = time.perf_counter()
    rows = voxelize(scene, model.config.voxel).rows[: model.config.points]
    t1 = time.perf_counter()
    model.eval()
    with torch.inference_mode():
        model(torch.from_numpy(rows[None]))
    return t1 - t0, time.perf_counter() - t1


def _train_once(torch, model, rows, seed: int) -> float:
    from gspr.gdg.loss import tuple_loss

    opt = torch.optim.Adam(model.parameters(), lr=1e-5)
    model.train()
    t0 = time.perf_counter()
    opt.zero_grad()
    tuple_loss(model(rows, torch.Generator().manual_seed(seed)), 2).backward()
    opt.step()
    return time.perf_counter() - t0


def _timing_worker(preset_name: str, variants: list[str], repeats: int, train_repeats: int) -> dict:
    """Both variants in one process, interleaved repeat by repeat (alternating which goes first), so that the
    machine's drift hits them alike; min and median over repeats."""
    np, torch, scenes, models = _setup(preset_name)
    from gspr.gdg.voxelize import voxelize

    res = {v: {"voxelize": [], "forward": [], "tuple": []} for v in variants}
    for r in range(repeats + 1):
        for v in variants if r % 2 else variants[::-1]:
            vox, fwd = _describe_once(torch, models[v], scenes[r % len(scenes)])
            if r:  # the first round warms up
                res[v]["voxelize"].append(vox)
                res[v]["forward"].append(fwd)
    rows = torch.from_numpy(np.stack([voxelize(s, models[variants[0]].config.voxel).rows for s in scenes]))
    rows = rows[:, : models[variants[0]].config.points].contiguous()
    for r in range(train_repeats + 1):
        for v in variants if r % 2 else variants[::-1]:
            t = _train_once(torch, models[v], rows, r)
            if r:
                res[v]["tuple"].append(t)
    out = {"gaussians_per_scene": int(np.mean([len(s) for s in scenes])),
           "parameters": models[variants[0]].parameter_count()}
    for v in variants:
        window = [a + b for a, b in zip(res[v]["voxelize"], res[v]["forward"])]
        out[v] = {
            "voxelize_s": statistics.median(res[v]["voxelize"]),
            "forward_s": statistics.median(res[v]["forward"]), "forward_min_s": min(res[v]["forward"]),
            "window_s": statistics.median(window), "window_min_s": min(window),
            "train_tuple_s": statistics.median(res[v]["tuple"]), "train_tuple_min_s": min(res[v]["tuple"]),
        }
    return out


def _memory_worker(preset_name: str, variant: str, mode: str) -> dict:
    """Peak resident memory of one warm-up plus one measured describe or training step, alone in a process."""
    np, torch, scenes, models = _setup(preset_name)
    model = models[variant]
    del models
    if mode == "describe":
        for scene in scenes[:2]:
            _describe_once(torch, model, scene)
    else:
        from gspr.gdg.voxelize import voxelize

        rows = torch.from_numpy(np.stack([voxelize(s, model.config.voxel).rows[: model.config.points] for s in scenes]))
        for r in range(2):
            _train_once(torch, model, rows, r)
    return {"peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def _run(wait_policy: str, *args: str) -> dict:
    cmd = [sys.executable, __file__, "--worker", *args]
    env = dict(os.environ, OMP_NUM_THREADS=str(THREADS), OMP_WAIT_POLICY=wait_policy)
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if done.returncode:
        raise RuntimeError(f"{args} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, help="write the report here")
    parser.add_argument("--presets", nargs="+", default=list(PRESETS))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions per measurement (median)")
    parser.add_argument("--train-repeats", type=int, default=3)
    parser.add_argument("--omp-wait-policy", default="PASSIVE", choices=("PASSIVE", "ACTIVE"),
                        help="PASSIVE stops idle OpenMP threads spinning, which on a shared machine otherwise "
                             "burns the cores the other thread needs (measured: 2-8x slower steps)")
    parser.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        kind, name, *rest = args.worker
        if kind == "time":
            result = _timing_worker(name, rest, args.repeats, args.train_repeats)
        else:
            result = _memory_worker(name, *rest)
        print(json.dumps(result))
        return

    report: dict = {
        "command": " ".join(["python", "bench/descriptor.py", *sys.argv[1:]]),
        "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "torch_threads": THREADS,
                    "omp_wait_policy": args.omp_wait_policy,
                    "load_average_1m": os.getloadavg()[0]},
        "presets": {},
    }
    for name in args.presets:
        entry = _run(args.omp_wait_policy, "time", name, *args.variants, "--repeats", str(args.repeats), "--train-repeats", str(args.train_repeats))
        for v in args.variants:
            for mode in ("describe", "train"):
                entry[v][f"{mode}_peak_rss_mb"] = _run(args.omp_wait_policy, "memory", name, v, mode)["peak_rss_mb"]
            entry[v]["tuples_per_hour"] = 3600.0 / entry[v]["train_tuple_min_s"]
            e = entry[v]
            print(f"{name:9s} {v:9s} window {e['window_s']:.3f} s (min {e['window_min_s']:.3f}; voxelise "
                  f"{e['voxelize_s']:.3f}, forward {e['forward_s']:.3f}) peak {e['describe_peak_rss_mb']:.0f} MB | "
                  f"train tuple {e['train_tuple_s']:.2f} s (min {e['train_tuple_min_s']:.2f}) peak "
                  f"{e['train_peak_rss_mb']:.0f} MB", flush=True)
        if "fused" in entry and "reference" in entry:
            entry["speedup"] = {
                "forward": entry["reference"]["forward_s"] / entry["fused"]["forward_s"],
                "train_tuple": entry["reference"]["train_tuple_s"] / entry["fused"]["train_tuple_s"],
            }
            print(f"{name:9s} fused vs reference: forward x{entry['speedup']['forward']:.2f}, "
                  f"train tuple x{entry['speedup']['train_tuple']:.2f}", flush=True)
        report["presets"][name] = entry
    report["machine"]["load_average_1m_end"] = os.getloadavg()[0]
    write_report(args.json, report)


if __name__ == "__main__":
    main()
