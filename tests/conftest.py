"""Shared fixtures: where the team's real sensor data lives, and the real nuScenes window."""

from __future__ import annotations

import os
from pathlib import Path

# Idle OpenMP threads must sleep, not spin: on a shared two-core machine spinning made torch steps 2-8x slower.
# Read when the OpenMP runtime starts, so it is set before any test module imports torch.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("GSPR_SHARED_DATA", REPO.parent / "shared" / "data"))
NUSCENES_FRAME = SHARED_DATA / "nuscenes_mini_frame"


@pytest.fixture(scope="session")
def nuscenes_frame_dir() -> Path:
    if not (NUSCENES_FRAME / "frame.json").is_file():
        pytest.fail(f"real nuScenes frame not found at {NUSCENES_FRAME} (set GSPR_SHARED_DATA)")
    return NUSCENES_FRAME


@pytest.fixture(scope="session")
def nuscenes_window(nuscenes_frame_dir):
    from gspr.data.loaders.nuscenes_frame import load_frame_window

    return load_frame_window(nuscenes_frame_dir)


def pytest_collection_modifyitems(config, items):
    """``long`` tests (minutes on two cores) run only when selected, e.g. ``-m long``."""
    if "long" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="long: run with -m long")
    for item in items:
        if "long" in item.keywords:
            item.add_marker(skip)
