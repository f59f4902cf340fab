"""Timing of the MGS prior, the LiDAR segmenter and the view builder on the real nuScenes keyframe.

The 3-frame window is the keyframe three times, the neighbours' poses carried 5 m back and ahead (their sweeps
land 5 m apart in the current frame), so it has 3 x 34,688 real returns; its images are the keyframe's.

    python bench/mgs_prior.py --frame ../shared/data/nuscenes_mini_frame --json prior.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench._machine import command, load_average, machine
from gspr.data.loaders.nuscenes_frame import load_frame_window
from gspr.data.window import Frame, SensorWindow
from gspr.mgs.masks import ClientLabels, LidarGeometricSegmenter
from gspr.mgs.prior import PriorConfig, build_prior
from gspr.mgs.views import build_views


def moved(frame: Frame, dx: float) -> Frame:
    """The same recording with its pose carried ``dx`` metres along ego x (a neighbour's pose, this sweep)."""
    shift = np.eye(4)
    shift[0, 3] = dx
    return replace(frame, ego_pose=frame.ego_pose @ shift)


def timed(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frame", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "data" / "nuscenes_mini_frame")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", type=Path, default=None, help="write the report here")
    args = parser.parse_args()

    one = load_frame_window(args.frame)
    f = one.frames[0]
    three = SensorWindow([moved(f, -5.0), f, moved(f, 5.0)], current=1)
    report: dict[str, object] = {"command": command(), "machine": machine(), "load_average_before": load_average(),
                                 "repeats": args.repeats, "points_per_frame": int(f.lidar.shape[0])}
    for name, window in (("1-frame", one), ("3-frame", three)):
        for mode, config in (("default", PriorConfig()), ("code-parity", PriorConfig.code_parity())):
            seconds, prior = timed(lambda window=window, config=config: build_prior(window, config), args.repeats)
            report[f"prior {name} {mode} s"] = round(seconds, 4)
            report[f"prior {name} {mode} stats"] = prior.stats
    seconds, labels = timed(lambda: LidarGeometricSegmenter().segment_frame(one, 0), max(1, args.repeats // 2))
    report["geometric segmenter s/frame (6 cameras)"] = round(seconds, 4)
    labelled = SensorWindow([replace(f, cameras=[replace(c, labels=lab) for c, lab in zip(f.cameras, labels)])], 0)
    for width in (160, 400):
        seconds, _ = timed(lambda width=width: build_views(labelled, ClientLabels(), width), args.repeats)
        report[f"build_views width {width} s/frame (6 cameras, labels given)"] = round(seconds, 4)
    report["load_average_after"] = load_average()
    text = json.dumps(report, indent=1)
    print(text)
    if args.json is not None:
        args.json.write_text(text)


if __name__ == "__main__":
    main()
