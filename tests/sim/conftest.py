"""Small simulator worlds shared by the sim tests (tiny town, low resolution) so the suite stays fast."""

from __future__ import annotations

from dataclasses import replace

import pytest

from gspr.sim.config import TOWN_PRESETS, SimConfig
from gspr.sim.world import SimWorld


def sim_config(seed: int = 2, traversals: int = 3, frames: int = 6, width: int = 96, height: int = 54,
               town: str = "tiny", **lidar) -> SimConfig:
    base = SimConfig()
    return SimConfig(seed=seed, traversals=traversals, frames=frames, town=TOWN_PRESETS[town],
                     rig=replace(base.rig, width=width, height=height), lidar=replace(base.lidar, **lidar))


@pytest.fixture(scope="package")
def tiny_world() -> SimWorld:
    """Three traversals (day, night, rain reversed) of the tiny town at 96 x 54."""
    return SimWorld(sim_config())


@pytest.fixture(scope="package")
def day(tiny_world):
    return tiny_world.traversal(0)


@pytest.fixture(scope="package")
def day_frames(day):
    """All six rendered frames of the day traversal (rendered once for the package)."""
    return [day.frame(i) for i in range(len(day))]
