"""What moves a lidar-only descriptor under 1 cm of LiDAR jitter, on real windows (scene 0001 of the real
nuScenes LiDAR recording in ../shared/data/real_nuscenes_lidar).

    python bench/stability.py --json out/stability.json [--model PATH] [--variants ...] [--boxes]

Each variant describes six windows, the same windows with 1 cm of Gaussian jitter on every point, and the next
keyframes (4 m on), and reports the median squared distances and their ratio (the issue's target: <= 0.1).
Variants name the settings on top of the model: ``hash`` the paper's draws seeded from the scene's bytes,
``spatial`` voxels and pooling kept by spatial priority (gspr.gdg.sampling), ``cellE`` the cell sampling
and pooling on one fixed grid of edge E metres (each draw its own rows of the whole voxel sample), ``dome`` the prior's dome switched
back on (the lidar-only preset leaves it off), ``drawsN`` N pooling draws, ``centred``/``ego`` the model's
``centre_xy`` on or off. Windows carry no annotated boxes (as a vehicle uploads them) unless ``--boxes``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from _machine import command, load_average, machine, write_report

from gspr.data.collection import unannotated
from gspr.data.loaders.calibration import read_extrinsic
from gspr.data.loaders.lidar_sequence import LidarSequence
from gspr.data.window import Frame
from gspr.eval.stability import jitter_stability
from gspr.gdg.config import VoxelConfig, cell_settings
from gspr.pipeline import Pipeline

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def pipeline(variant: str, model: Path | None) -> Pipeline:
    pipe = Pipeline.load("lidar-only", model)
    parts = variant.split("-")
    m = pipe.model
    draws = next((int(p[5:]) for p in parts if p.startswith("draws")), m.config.pool_draws)
    centre = m.config.centre_xy if not ({"centred", "ego"} & set(parts)) else "centred" in parts
    cell = next((float(p[4:]) for p in parts if p.startswith("cell")), None)
    base = dataclasses.replace(m.config, pool_draws=draws, centre_xy=centre)
    if cell is not None:
        config = cell_settings(base, cell)
    else:  # GSPR's adaptive grid and its voxel sample (the VoxelConfig defaults)
        sampling, grid = "spatial" if "spatial" in parts else "hash", VoxelConfig()
        config = dataclasses.replace(base, pool_order=sampling, voxel=dataclasses.replace(
            m.config.voxel, sampling=sampling, adaptive=grid.adaptive, initial_size=grid.initial_size,
            sample_size=grid.sample_size))
    pipe._model = m.with_settings(pool_order=config.pool_order, pool_draws=draws, centre_xy=centre,
                                  voxel=config.voxel)
    if "dome" in parts:
        pipe.config = dataclasses.replace(pipe.config, prior=dataclasses.replace(pipe.config.prior, dome=True))
    return pipe


def measure(pipe: Pipeline, seq: LidarSequence, boxes: bool) -> dict:
    def load(i: int) -> Frame:
        f = seq.load_frame(i)
        return f if boxes else unannotated(f)

    r = jitter_stability(lambda w: pipe.describe(w).descriptor, load)
    return {"jitter": r.jitter, "next": r.next, "jitter_median": r.jitter_median, "next_median": r.next_median,
            "ratio": r.ratio}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=None, help="lidar-only model (default: the shipped one)")
    ap.add_argument("--variants", default="hash-dome-draws4-ego,hash-draws4-ego,spatial-draws4-ego,spatial-draws8-ego,"
                                          "spatial-draws8-centred,"
                                          "cell1.0-draws8-centred,cell1.0-draws24-ego,cell0.9-draws24-centred,"
                                          "cell1.0-draws24-centred")
    ap.add_argument("--boxes", action="store_true", help="keep the recording's annotated boxes (box erasing)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    seq = LidarSequence(SHARED / "real_nuscenes_lidar" / "scene-0001",
                        read_extrinsic(SHARED / "nuscenes_mini_frame" / "frame.json"))
    report = {"command": command(), "machine": machine(), "load_before": load_average(), "model": str(args.model),
              "boxes": args.boxes, "variants": {}}
    for variant in args.variants.split(","):
        r = measure(pipeline(variant, args.model), seq, args.boxes)
        report["variants"][variant] = r
        print(f"{variant:>20}: jitter {r['jitter_median']:.4f}  next keyframe {r['next_median']:.4f}  "
              f"ratio {r['ratio']:.3f}", flush=True)
    report["load_after"] = load_average()
    write_report(args.json, report)


if __name__ == "__main__":
    main()
