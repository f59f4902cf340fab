"""Loader throughput on the real recordings: windows per second from disk to a validated SensorWindow.

    python bench/loaders.py --json out/loaders.json [--scene scene-0001] [--repeats 3]

The LiDAR-sequence loader reads shared/data/real_nuscenes_lidar (3-frame windows: scans, poses, boxes through the
restricted unpickler) and every window is validated as an upload would be (including the canonical-frame road
check); the figure is the median over ``repeats`` passes of the scene.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from _machine import command, load_average, machine, write_report

from gspr.data.loaders.calibration import read_extrinsic
from gspr.data.loaders.lidar_sequence import LidarSequence

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="scene-0001")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    extrinsic = read_extrinsic(SHARED / "nuscenes_mini_frame" / "frame.json")
    root = SHARED / "real_nuscenes_lidar" / args.scene
    before = load_average()
    passes = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        n = sum(1 for w in LidarSequence(root, extrinsic).windows(3) if w.validate())
        passes.append(time.perf_counter() - t)
    seconds = statistics.median(passes)
    report = {"command": command(), "machine": machine(), "load_before": before, "load_after": load_average(),
              "lidar_sequence": {"scene": args.scene, "windows": n, "seconds": seconds, "windows_per_s": n / seconds}}
    print(f"LiDAR sequence ({args.scene}): {n} windows of 3 frames in {seconds:.2f} s: {n / seconds:.1f} windows/s")
    write_report(args.json, report)


if __name__ == "__main__":
    main()
