"""Descriptor stability: how far point jitter moves a window's descriptor, against the distance to the next keyframe.

The real-sensors protocol: for each centre, the window as recorded, the same window with Gaussian jitter on every
LiDAR point, and the window one keyframe on (4 m on nuScenes keyframes); the median squared distance of the
jittered descriptor over the median to the next one. A descriptor whose ratio is near 1 cannot tell sensor noise
from a place 4 m away. The jitter comes from one generator seeded once, drawn frame by frame in window order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from gspr.data.window import Frame
from gspr.data.windowing import make_window


@dataclass(frozen=True)
class StabilityConfig:
    centres: tuple[int, ...] = tuple(range(2, 26, 4))  # window centres (the reference check's six)
    jitter_m: float = 0.01  # std of the Gaussian point jitter, metres
    window_size: int = 3
    seed: int = 0


@dataclass(frozen=True)
class StabilityResult:
    jitter: list[float] = field(default_factory=list)  # squared distance, jittered window, per centre
    next: list[float] = field(default_factory=list)  # squared distance to the next keyframe's window

    @property
    def jitter_median(self) -> float:
        return float(np.median(self.jitter))

    @property
    def next_median(self) -> float:
        return float(np.median(self.next))

    @property
    def ratio(self) -> float:
        return self.jitter_median / self.next_median


def jitter_stability(describe: Callable[..., np.ndarray], load_frame: Callable[[int], Frame],
                     config: StabilityConfig = StabilityConfig()) -> StabilityResult:
    """``describe(window)`` -> descriptor; ``load_frame(i)`` the recording's frame i."""
    rng = np.random.default_rng(config.seed)

    def jittered(i: int) -> Frame:
        f = load_frame(i)
        pts = f.lidar.copy()
        pts[:, :3] += rng.normal(0, config.jitter_m, (len(pts), 3)).astype(np.float32)
        return Frame(f.timestamp, pts, f.lidar_to_ego, f.ego_pose, f.cameras, f.boxes)

    result = StabilityResult()
    size = config.window_size
    for c in config.centres:
        base = describe(make_window(load_frame, c, size))
        result.jitter.append(float(np.sum((base - describe(make_window(jittered, c, size))) ** 2)))
        result.next.append(float(np.sum((base - describe(make_window(load_frame, c + 1, size))) ** 2)))
    return result


@dataclass(frozen=True)
class SeparationResult:
    consecutive: float  # the largest squared distance between consecutive windows of drive A
    across: float  # the smallest squared distance between a window of drive A and one of drive B

    @property
    def margin(self) -> float:
        return self.across - self.consecutive


def drive_separation(describe: Callable[..., np.ndarray], load_a: Callable[[int], Frame],
                     load_b: Callable[[int], Frame], centres_a: tuple[int, ...] = tuple(range(10, 16)),
                     centres_b: tuple[int, ...] = tuple(range(10, 14)), window_size: int = 3) -> SeparationResult:
    """Whether drives stay apart in descriptor space: consecutive keyframes of one drive must be closer than any
    keyframe of another. A collapsed embedding can pass :func:`jitter_stability` (every distance shrinks alike)
    but not this."""
    mine = [describe(make_window(load_a, c, window_size)) for c in centres_a]
    theirs = [describe(make_window(load_b, c, window_size)) for c in centres_b]
    return SeparationResult(consecutive=max(float(np.sum((a - b) ** 2)) for a, b in zip(mine, mine[1:])),
                            across=min(float(np.sum((a - b) ** 2)) for a in mine for b in theirs))
