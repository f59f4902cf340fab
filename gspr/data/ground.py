"""Where the road lies in a window's ego frame: the check that an upload uses the canonical ego frame.

A client that leaves ``lidar_to_ego`` at the identity for a roof LiDAR puts the road at z = -1.7 m; the
descriptor was trained with the road at z = 0 and would answer, wrongly, without complaint. The road is found
as the densest height among returns 3-20 m away (on a street the ground dominates there).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RoadCheck:
    ring_m: tuple[float, float] = (3.0, 20.0)  # horizontal range of the returns considered
    z_range_m: tuple[float, float] = (-4.0, 4.0)  # heights searched for the road
    bin_m: float = 0.05
    #: the peak counts as the road only when it holds this fraction of the ring's returns
    min_fraction: float = 0.10
    min_points: int = 200
    #: a road farther than this from z = 0 is refused
    max_offset_m: float = 0.75


def road_height(xyz_ego: np.ndarray, check: RoadCheck = RoadCheck()) -> float | None:
    """The road's height in the ego frame, or None when no clear ground shows (too few or scattered returns)."""
    rho = np.hypot(xyz_ego[:, 0], xyz_ego[:, 1])
    z = xyz_ego[(rho >= check.ring_m[0]) & (rho <= check.ring_m[1]), 2]
    z = z[(z >= check.z_range_m[0]) & (z < check.z_range_m[1])]
    if z.size < check.min_points:
        return None
    counts, edges = np.histogram(z, bins=np.arange(check.z_range_m[0], check.z_range_m[1] + check.bin_m, check.bin_m))
    peak = int(np.argmax(counts))
    # the peak and its two neighbours: a road with a little camber or slope spreads over a few bins
    if counts[max(peak - 1, 0):peak + 2].sum() < check.min_fraction * z.size:
        return None
    near = np.abs(z - 0.5 * (edges[peak] + edges[peak + 1])) <= 2 * check.bin_m
    return float(np.median(z[near]))


def side_road_gaps(window, road: list[np.ndarray], reach_m: float = 25.0, match_m: float = 0.3) -> list[float]:
    """Per side frame of ``window`` (a ``SensorWindow``), the median |dz| between its road and the current
    frame's where both scanned it (within ``match_m`` in x, y), in the current frame's ego frame: how well the
    window's poses agree on the road; NaN for a side frame that shares no road with the current one (nothing to
    compare). ``road[i]`` is frame i's (N_i,) bool mask of road returns (labels); only returns within ``reach_m``
    of their own sensor count."""
    from scipy.spatial import cKDTree

    def placed(i: int) -> np.ndarray:
        pts = window.frames[i].lidar_in_ego()
        keep = road[i] & (np.hypot(pts[:, 0], pts[:, 1]) < reach_m)
        T = window.frame_to_current(i)
        return pts[keep, :3] @ T[:3, :3].T + T[:3, 3]

    here = placed(window.current)
    tree = cKDTree(here[:, :2])
    gaps = []
    for i in range(len(window.frames)):
        if i != window.current:
            side = placed(i)
            d, j = tree.query(side[:, :2], distance_upper_bound=match_m)
            ok = np.isfinite(d)
            gaps.append(float(np.median(np.abs(side[ok, 2] - here[j[ok], 2]))) if ok.any() else float("nan"))
    return gaps
