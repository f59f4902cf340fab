"""Traversal planning: revisits across traversals, realistic motion, lane and direction changes, GNSS noise."""

import numpy as np
import pytest

from gspr.data.window import is_rigid
from gspr.sim.town import generate_town
from gspr.sim.traversal import plan_traversals, revisit_fraction

from .conftest import sim_config


@pytest.fixture(scope="module")
def plans_by_seed():
    """Three 60-frame traversals of the default (5 x 5 junction) town for several seeds."""
    out = {}
    for seed in range(5):
        cfg = sim_config(seed=seed, traversals=3, frames=60, town="default")
        out[seed] = plan_traversals(generate_town(cfg.town, seed), cfg)
    return out


def test_later_traversals_revisit_the_first(plans_by_seed):
    fractions = np.array([[revisit_fraction(p, k) for k in (1, 2)] for p in plans_by_seed.values()])
    print("share of frames of traversals 2 and 3 with a traversal-1 frame within 9 m, per seed:")
    for seed, (f2, f3) in zip(plans_by_seed, fractions):
        print(f"  seed {seed}: traversal 2 {f2:.2f}, traversal 3 {f3:.2f}")
    assert fractions.min() >= 0.6
    assert fractions.mean() >= 0.75


def test_key_frames_are_half_a_second_and_a_few_metres_apart(plans_by_seed):
    for plans in plans_by_seed.values():
        for p in plans:
            assert np.allclose(np.diff(p.timestamps), 0.5)
            step = np.linalg.norm(np.diff(p.gt_poses[:, :2, 3], axis=0), axis=1)
            assert step.min() > 1.0 and step.max() < 6.0, "2.5..11 m/s at 2 Hz"
            assert 5.0 <= p.speed <= 10.0


def test_revisits_come_from_other_lanes_and_directions(plans_by_seed):
    for plans in plans_by_seed.values():
        ref, fwd, rev = plans
        assert not fwd.reversed and rev.reversed
        for p, want_opposite in ((fwd, False), (rev, True)):
            d = np.linalg.norm(p.gt_poses[:, None, :2, 3] - ref.gt_poses[None, :, :2, 3], axis=2)
            j = d.argmin(axis=1)
            close = d[np.arange(len(j)), j] < 9.0
            yaw = np.arctan2(p.gt_poses[:, 1, 0], p.gt_poses[:, 0, 0])
            yaw_ref = np.arctan2(ref.gt_poses[j, 1, 0], ref.gt_poses[j, 0, 0])
            turn = np.abs(np.angle(np.exp(1j * (yaw - yaw_ref))))[close]
            if want_opposite:
                assert np.median(turn) > np.radians(150), "the reversed traversal drives the other way"
            else:
                assert np.median(turn) < np.radians(30)


def test_recorded_poses_carry_gnss_like_error(plans_by_seed):
    errors, yaw_err = [], []
    for plans in plans_by_seed.values():
        for p in plans:
            assert all(is_rigid(T) for T in p.poses)
            errors.append(np.linalg.norm(p.poses[:, :2, 3] - p.gt_poses[:, :2, 3], axis=1))
            dyaw = np.arctan2(p.poses[:, 1, 0], p.poses[:, 0, 0]) - np.arctan2(p.gt_poses[:, 1, 0], p.gt_poses[:, 0, 0])
            yaw_err.append(np.degrees(np.abs(np.angle(np.exp(1j * dyaw)))))
            assert np.all(p.gt_poses[:, 2, 3] == 0.0)
    e = np.concatenate(errors)
    print(f"GNSS-like position error: mean {e.mean():.2f} m, 95th percentile {np.percentile(e, 95):.2f} m")
    assert 0.3 < e.mean() < 2.0
    assert 0.1 < np.mean(np.concatenate(yaw_err)) < 1.5


def test_planning_is_deterministic():
    cfg = sim_config(seed=9, traversals=3, frames=30, town="small")
    a = plan_traversals(generate_town(cfg.town, 9), cfg)
    b = plan_traversals(generate_town(cfg.town, 9), cfg)
    for x, y in zip(a, b):
        assert np.array_equal(x.gt_poses, y.gt_poses) and np.array_equal(x.poses, y.poses) and x.route == y.route


def test_a_shared_stretch_as_long_as_the_covered_one_plans():
    """Seed 5 with six traversals once failed: the shared stretch equalled the covered interval and
    c1 - (c1 - c0) rounded below c0."""
    cfg = sim_config(seed=5, traversals=6, frames=50, town="default")
    plans = plan_traversals(generate_town(cfg.town, 5), cfg)
    assert len(plans) == 6 and revisit_fraction(plans, 5) > 0.5
