"""gspr.eval.stability's drive separation, on drives laid out on a line (the descriptor is the window's position,
scaled): the farthest consecutive pair and the nearest pair across drives, and what an embedding shrunk as a whole
does to them."""

from __future__ import annotations

import numpy as np
import pytest

from gspr.data.window import Frame
from gspr.eval.stability import drive_separation


def _drive(x0: float):
    def load(i: int) -> Frame:
        pose = np.eye(4)
        pose[0, 3] = x0 + 4.0 * i  # a keyframe every 4 m
        return Frame(float(i), np.zeros((1, 4), np.float32), np.eye(4), pose)
    return load


@pytest.mark.parametrize("scale", [1.0, 1e-3])
def test_drive_separation_is_the_nearest_other_drive_pair_past_the_farthest_consecutive_one(scale):
    r = drive_separation(lambda w: scale * w.pose[:2, 3], _drive(0.0), _drive(1000.0))
    # drive A's windows 10-15 sit at x = 40..60, drive B's 10-13 at 1040..1052
    assert r.consecutive == pytest.approx(16.0 * scale**2)
    assert r.across == pytest.approx(980.0**2 * scale**2)
    assert r.margin == pytest.approx((980.0**2 - 16.0) * scale**2)
