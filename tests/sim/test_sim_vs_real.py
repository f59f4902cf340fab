"""The simulated nuScenes and KITTI units against the real scans in shared/data (the figures of bench/sim_vs_real.py
on a smaller town): points per scan, returns of the lowest rings, intensities, the road at z = 0."""

from dataclasses import replace

import numpy as np
import pytest

from gspr.data.semantics import SEMANTIC_KITTI, Label
from gspr.sim.config import LIDAR_MODELS, SENSOR_MIX, TOWN_PRESETS, SimConfig, with_real_streets
from gspr.sim.world import SimWorld

from ..conftest import SHARED_DATA

#: no-return firings of a real nuScenes sweep are stored within this range (m) of the sensor.
PLACEHOLDER = 1.0


def _ring(xyz: np.ndarray, table: np.ndarray) -> np.ndarray:
    el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    return np.searchsorted((table[1:] + table[:-1]) / 2, el)


@pytest.fixture(scope="module")
def real():
    root = SHARED_DATA / "real_nuscenes_lidar" / "scene-0001"
    if not root.is_dir():
        pytest.fail(f"real nuScenes drives not found at {root} (set GSPR_SHARED_DATA)")
    nus = []
    for f in sorted((root / "velodyne").glob("*.bin"))[::4]:
        p = np.fromfile(f, np.float32).reshape(-1, 4)
        nus.append(p[np.linalg.norm(p[:, :3], axis=1) >= PLACEHOLDER])
    kroot = SHARED_DATA / "real_kitti_seq07_start"
    kitti = [np.fromfile(f, np.float32).reshape(-1, 4) for f in sorted((kroot / "velodyne").glob("*.bin"))]
    road = SEMANTIC_KITTI.to_gspr(np.fromfile(kroot / "labels" / "000000.label", np.uint32)) == Label.ROAD
    return {"nuscenes": nus, "kitti": kitti, "kitti_road0": road}


@pytest.fixture(scope="module")
def simulated():
    base = SimConfig()
    cfg = SimConfig(seed=2, traversals=3, frames=2, town=with_real_streets(TOWN_PRESETS["tiny"]),
                    rig=replace(base.rig, width=32, height=18),
                    traversal=replace(base.traversal, lidar_models=SENSOR_MIX, conditions=("day_clear",)))
    world = SimWorld(cfg)
    out = {}
    for k in range(2):  # nuscenes, kitti
        with world.traversal(k) as sim:
            out[sim.lidar_cfg.name] = [sim.frame(i) for i in range(2)]
    return out


def test_points_per_scan_are_near_the_real_units(real, simulated):
    for name, tol in (("nuscenes", 0.2), ("kitti", 0.25)):
        r = np.mean([len(p) for p in real[name]])
        s = np.mean([len(f.frame.lidar) for f in simulated[name]])
        assert abs(s / r - 1) < tol, f"{name}: {s:.0f} simulated vs {r:.0f} real points per scan"


def test_lowest_hdl32e_rings_return_as_often_as_on_the_real_car(real, simulated):
    cfg = LIDAR_MODELS["nuscenes"]
    table = np.asarray(cfg.elevations())
    share = lambda scans: np.mean([np.bincount(_ring(p[:, :3], table), minlength=32)[:6] for p in scans], axis=0) / 1084
    r = share([p[:, :3] for p in real["nuscenes"]])
    s = share([f.frame.lidar[:, :3] for f in simulated["nuscenes"]])
    assert np.abs(r - s).max() < 0.1, (np.round(r, 2), np.round(s, 2))
    assert r[0] < 0.3 and s[0] < 0.3, "the roof hides most of ring 0"


def test_intensities_sit_on_the_real_scales(real, simulated):
    r = np.median(np.concatenate([p[:, 3] for p in real["nuscenes"]]))
    s = np.median(np.concatenate([f.frame.lidar[:, 3] for f in simulated["nuscenes"]]))
    assert abs(s / r - 1) < 0.3, (s, r)
    rk = np.median(np.concatenate([p[:, 3] for p in real["kitti"]]))
    sk = np.median(np.concatenate([f.frame.lidar[:, 3] for f in simulated["kitti"]]))
    assert abs(sk - rk) < 0.08 and np.concatenate([f.frame.lidar[:, 3] for f in simulated["kitti"]]).max() <= 0.99


def test_the_road_lies_at_z0_in_ego_and_falls_away_as_in_the_real_sets(real, simulated):
    """Real roads: at z = 0 under the car (KITTI: 1.73 m below its Velodyne), falling away toward the kerbs and
    along the street (the lowest 5 % of the real nuScenes returns within 15 m lie 0.02-0.30 m below the car).
    The simulated crowned, sloping streets do the same."""
    kitti_z = real["kitti"][0][real["kitti_road0"], 2] + 1.73
    assert abs(np.median(kitti_z)) < 0.1
    for name in ("nuscenes", "kitti"):
        for sf in simulated[name]:
            ego = sf.frame.lidar_in_ego()
            track = (np.abs(ego[:, 1]) < 1.2) & (ego[:, 0] > -4) & (ego[:, 0] < 7) & (sf.lidar.label == Label.ROAD)
            assert abs(np.median(ego[track, 2])) < 0.02, "the car rests on the road"
            near = np.hypot(ego[:, 0], ego[:, 1]) < 15
            assert -0.3 < np.percentile(ego[near, 2], 5) < -0.02, "the road falls away from the car"
