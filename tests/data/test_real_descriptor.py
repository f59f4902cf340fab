"""The shipped lidar-only descriptor on real nuScenes LiDAR (../shared/data/real_nuscenes_lidar, training scenes only).

Windows are built as a vehicle uploads them, without the recording's annotated boxes (the protocol of the
real-sensors issue's reference check). Stability: 1 cm of point jitter must move a descriptor by at most a tenth of
the median distance to the keyframe 4 m on; the descriptor must be a function of the window, not of its float bits (a
reference value, computed once, holds to 1e-4 on any CPU); and consecutive keyframes of one drive must be
closer than keyframes of different drives.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gspr.data.collection import unannotated
from gspr.data.loaders.calibration import read_extrinsic
from gspr.data.loaders.lidar_sequence import LidarSequence
from gspr.data.window import Frame
from gspr.data.windowing import make_window
from gspr.eval.stability import drive_separation, jitter_stability
from gspr.pipeline import Pipeline
from tests.conftest import NUSCENES_FRAME, SHARED_DATA

REAL = SHARED_DATA / "real_nuscenes_lidar"
REFERENCE = Path(__file__).with_name("real_descriptor_reference.json")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def pipe() -> Pipeline:
    return Pipeline.load("lidar-only")


class _Unannotated(LidarSequence):
    """The sequence's frames without their annotated boxes."""

    def load_frame(self, i: int) -> Frame:
        return unannotated(super().load_frame(i))


@pytest.fixture(scope="module")
def seq() -> LidarSequence:
    return _Unannotated(REAL / "scene-0001", read_extrinsic(NUSCENES_FRAME / "frame.json"))


@pytest.fixture(scope="module")
def jitter_ratio(pipe, seq) -> float:
    """Median squared descriptor distance under 1 cm of jitter over that to the next keyframe, six windows."""
    return jitter_stability(lambda w: pipe.describe(w).descriptor, seq.load_frame).ratio


def test_jitter_moves_the_descriptor_a_tenth_of_a_keyframe_step(jitter_ratio):
    """The real-sensors issue's target. 0.75 with the paper's draws seeded from the scene's bytes, 0.22 with the
    spatial sampling, 0.038 with the shipped cell sampling and frames stood on the road (0.035 before them;
    docs/descriptor.md, "Stability on real LiDAR")."""
    assert jitter_ratio <= 0.1, jitter_ratio


def test_the_descriptor_is_the_reference_on_any_cpu(pipe, seq):
    """The reference was computed once (see ``reference``); a CPU with other SIMD gives the same to 1e-4."""
    ref = json.loads(REFERENCE.read_text())
    assert ref["model_id"] == pipe.model_id, "the shipped model changed: recompute the reference"
    d = pipe.describe(make_window(seq.load_frame, ref["centre"], 3)).descriptor
    np.testing.assert_allclose(d, np.array(ref["descriptor"], dtype=np.float32), atol=1e-4)


def test_consecutive_keyframes_are_closer_than_other_drives(pipe, seq):
    other = _Unannotated(REAL / "scene-1072", read_extrinsic(NUSCENES_FRAME / "frame.json"))
    r = drive_separation(lambda w: pipe.describe(w).descriptor, seq.load_frame, other.load_frame)
    consecutive, across = r.consecutive, r.across
    assert consecutive < across, (consecutive, across)
    # as shipped: consecutive keyframes at most 0.049 apart, the other drive at least 0.247 (margin 0.20)
    assert across - consecutive > 0.05


def reference(centre: int = 10) -> dict:
    """The values REFERENCE holds: ``python -c 'from tests.data.test_real_descriptor import reference; ...'``."""
    pipe = Pipeline.load("lidar-only")
    seq = _Unannotated(REAL / "scene-0001", read_extrinsic(NUSCENES_FRAME / "frame.json"))
    d = pipe.describe(make_window(seq.load_frame, centre, 3)).descriptor
    return {"model_id": pipe.model_id, "centre": centre,
            "descriptor": [round(float(v), 7) for v in d]}
