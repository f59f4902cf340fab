"""A tiny on-disk gspr dataset for service tests: one straight route driven several times.

Frame i sits at x = 10 i; its LiDAR points lie on a ring of radius 2.5 + 5 (i mod 8) m, so a range histogram
(tests.service.jobs.work_functions) recognises the place. Every traversal drives the same places.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gspr.data.dataset import DatasetWriter
from gspr.data.window import Frame
from tests.factories import pose

SPACING_M = 10.0


def ring_lidar(i: int, n_points: int = 300, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed * 1000 + i)
    radius = 2.5 + 5.0 * (i % 8) + rng.uniform(-0.5, 0.5, n_points)
    angle = rng.uniform(0, 2 * np.pi, n_points)
    pts = np.stack([radius * np.cos(angle), radius * np.sin(angle), rng.normal(0, 1, n_points),
                    rng.uniform(0, 1, n_points)], axis=1)
    return pts.astype(np.float32)


def write_route_dataset(root: Path, n_frames: int = 8, traversals: tuple[str, ...] = ("day", "night")) -> Path:
    writer = DatasetWriter(root, "route")
    for k, name in enumerate(traversals):
        t = writer.traversal(name)
        for i in range(n_frames):
            gt = pose(SPACING_M * i, 0.0)
            t.add(Frame(1000.0 * k + i, ring_lidar(i, seed=k), np.eye(4), gt), gt)
        t.close()
    writer.close()
    return root
