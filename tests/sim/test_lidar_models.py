"""The LiDAR units a traversal can be driven with: beam tables, mountings, intensities, ring drop-outs, the mix."""

import json
from dataclasses import replace

import numpy as np
import pytest

from gspr.data.semantics import Label
from gspr.sim.config import LIDAR_MODELS, LidarConfig, SimConfig, SimConfigError
from gspr.sim.rig import build_lidar
from gspr.sim.world import SimWorld

from .conftest import sim_config


def _ring_elevations(model) -> np.ndarray:
    el = np.degrees(np.arcsin(model.dirs_lidar[:, 2]))
    return np.array([np.median(el[model.ring == r]) for r in range(model.ring.max() + 1)])


def test_hdl32e_table_is_32_rings_133_apart():
    m = build_lidar(LIDAR_MODELS["nuscenes"])
    el = _ring_elevations(m)
    assert len(el) == 32 and len(m.dirs_lidar) == 32 * 1084
    assert el[0] == pytest.approx(-30.67, abs=1e-6) and el[-1] == pytest.approx(10.67, abs=1e-6)
    assert np.allclose(np.diff(el), 1.3335, atol=1e-3)


def test_hdl64e_table_has_a_dense_upper_and_a_coarse_lower_block():
    cfg = LIDAR_MODELS["kitti"]
    m = build_lidar(cfg)
    el = _ring_elevations(m)
    assert len(el) == 64 and len(m.dirs_lidar) == 64 * 2083
    assert el[-1] == pytest.approx(2.0, abs=1e-3) and el[0] == pytest.approx(-24.8, abs=1e-3)
    gaps = np.diff(el)
    assert np.allclose(gaps[32:], 1 / 3, atol=0.01), "upper block: 1/3 deg"
    assert np.allclose(gaps[:31], 0.515, atol=0.01), "lower block: about 1/2 deg"
    assert 0.4 < gaps[31] < 0.6, "the blocks meet between -8.33 and -8.83 deg"
    # KITTI's Velodyne looks forward, 1.73 m above the road: the ego origin is on the road below it
    assert np.allclose(m.lidar_to_ego, np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1.73], [0, 0, 0, 1]]))


def test_128_beam_table_spans_45_degrees_evenly():
    m = build_lidar(LIDAR_MODELS["os128"])
    el = _ring_elevations(m)
    assert len(el) == 128 and len(m.dirs_lidar) == 128 * 1024
    assert el[0] == pytest.approx(-22.5) and el[-1] == pytest.approx(22.5)
    assert np.allclose(np.diff(el), 45 / 127, atol=1e-6)


def test_nuscenes_mounting_matches_its_calibration_including_the_tilt(nuscenes_frame_dir):
    real = np.array(json.loads((nuscenes_frame_dir / "frame.json").read_text())["lidar"]["lidar2ego"])
    ours = build_lidar(LIDAR_MODELS["nuscenes"]).lidar_to_ego
    assert np.allclose(ours[:3, 3], real[:3, 3], atol=0.01)
    angle = np.degrees(np.arccos(np.clip((np.trace(real[:3, :3].T @ ours[:3, :3]) - 1) / 2, -1, 1)))
    assert angle < 0.1, f"orientation off by {angle:.3f} deg"
    # the untilted original model is off by the tilt (about 1.4 deg)
    plain = build_lidar(LidarConfig()).lidar_to_ego
    assert np.degrees(np.arccos(np.clip((np.trace(real[:3, :3].T @ plain[:3, :3]) - 1) / 2, -1, 1))) > 1.0


@pytest.mark.parametrize("change, field", [
    (dict(elevations_deg=(1.0, 0.0)), "lidar.elevations_deg"),
    (dict(beams=3, elevations_deg=(-1.0, 0.0)), "lidar.elevations_deg"),
    (dict(dead_rings=(32,)), "lidar.dead_rings"),
    (dict(ring_dropout=1.0), "lidar.ring_dropout"),
    (dict(position=(0.0, 0.0, 5.0)), "lidar.position"),
])
def test_bad_lidar_settings_name_their_field(change, field):
    with pytest.raises(SimConfigError) as err:
        replace(SimConfig(), lidar=replace(LidarConfig(), **change)).validate()
    assert err.value.field == field


def test_unknown_model_in_the_mix_is_refused():
    cfg = replace(SimConfig(), traversal=replace(SimConfig().traversal, lidar_models=("hdl32e", "velodyne-999")))
    with pytest.raises(SimConfigError, match="traversal.lidar_models"):
        cfg.validate()


def test_default_config_drives_every_traversal_with_the_original_unit():
    cfg = SimConfig()
    assert all(cfg.lidar_of(k) == LidarConfig() for k in range(6))
    assert LIDAR_MODELS["hdl32e"] == LidarConfig()


@pytest.fixture(scope="module")
def mixed_world() -> SimWorld:
    base = sim_config(seed=2, traversals=3, frames=2)
    return SimWorld(replace(base, traversal=replace(base.traversal, lidar_models=("nuscenes", "kitti", "os128"),
                                                    conditions=("day_clear",))))


@pytest.fixture(scope="module")
def mixed_frames(mixed_world):
    out = []
    for k in range(3):
        with mixed_world.traversal(k) as sim:
            out.append(sim.frame(1))
    return out


def test_rig_per_traversal_cycles_the_models(mixed_world, mixed_frames):
    assert [p.lidar for p in mixed_world.plans] == ["nuscenes", "kitti", "os128"]
    assert [p.meta()["lidar"] for p in mixed_world.plans] == ["nuscenes", "kitti", "os128"]
    assert all(p.meta()["lane"] == 0 for p in mixed_world.plans), "one lane each way: lane 0"
    for name, sf in zip(("nuscenes", "kitti", "os128"), mixed_frames):
        assert np.allclose(sf.frame.lidar_to_ego, build_lidar(LIDAR_MODELS[name]).lidar_to_ego)
    n32, n64, n128 = (len(sf.frame.lidar) for sf in mixed_frames)
    assert n64 > 2.5 * n32 and n128 > 2.5 * n32, (n32, n64, n128)


def test_road_lies_at_z0_in_ego_for_every_rig(mixed_frames):
    for sf in mixed_frames:
        ego = sf.frame.lidar_in_ego()
        road = ego[sf.lidar.label == Label.ROAD]
        assert len(road) > 500
        assert np.abs(road[:, 2]).max() < 0.1, "road points within range noise of z = 0"
        assert abs(np.median(road[:, 2])) < 0.01


def test_returns_lie_on_their_beams_elevation(mixed_world, mixed_frames):
    for k, sf in enumerate(mixed_frames):
        with mixed_world.traversal(k) as sim:
            model, cfg = sim.lidar, sim.lidar_cfg
        ring = model.ring[sf.lidar.ray]
        p = sf.lidar.points[:, :3].astype(np.float64) - sf.lidar.origin  # from where the sensor was at each firing
        el = np.degrees(np.arcsin(p[:, 2] / np.linalg.norm(p, axis=1)))
        table = np.asarray(cfg.elevations())
        assert np.abs(el - table[ring]).max() < 1e-3
        counts = np.bincount(ring, minlength=cfg.beams)
        assert (counts > 0).mean() > 0.9, "almost every ring returns something"


def test_intensities_follow_each_units_scale(mixed_frames):
    nus, kitti, os128 = (sf.frame.lidar[:, 3] for sf in mixed_frames)
    assert nus.min() >= 0 and nus.max() <= 255 and np.all(nus == np.round(nus))
    assert kitti.min() >= 0 and kitti.max() <= 0.99 and np.allclose(kitti * 100, np.round(kitti * 100), atol=1e-3)
    assert 0.15 < np.median(kitti) < 0.45, "KITTI reflectance sits around 0.3"
    assert np.median(nus) > 2 and np.median(os128) > 2


def test_dead_and_dropped_rings_return_nothing():
    base = sim_config(seed=2, traversals=1, frames=3)
    dead = replace(LIDAR_MODELS["nuscenes"], dead_rings=(5, 20), ring_dropout=0.3)
    world = SimWorld(replace(base, lidar=dead))
    with world.traversal(0) as sim:
        counts = [np.bincount(sim.lidar.ring[sim.frame(i).lidar.ray], minlength=32) for i in range(3)]
    counts = np.array(counts)
    assert np.all(counts[:, [5, 20]] == 0)
    silent = (counts == 0).sum(axis=1) - 2
    assert silent.sum() >= 6, f"about 30 % of the other rings miss a sweep, got {silent}"
    assert len({tuple(np.nonzero(c == 0)[0]) for c in counts}) > 1, "different rings miss in different sweeps"


def test_the_ego_roof_hides_the_lowest_rings_over_front_and_back():
    from gspr.sim.world import _outside_roof

    m = build_lidar(LIDAR_MODELS["nuscenes"])
    clear = _outside_roof(m, LIDAR_MODELS["nuscenes"].ego_roof)
    d = m.dirs_lidar @ m.lidar_to_ego[:3, :3].T
    az = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    front_back = (np.abs(az) < 40) | (np.abs(az) > 140)
    side = (np.abs(np.abs(az) - 90) < 20)
    low = m.ring == 0
    assert not clear[low & front_back].any(), "ring 0 sees the roof ahead and behind"
    assert clear[low & side].mean() > 0.2, "and past it at the sides"
    returned = np.array([clear[m.ring == r].mean() for r in range(32)])
    # the real scene-0061 sweep: ring 0 returns 18 %, ring 4 53 %, ring 8 and up about every firing
    assert 0.1 < returned[0] < 0.3 and 0.35 < returned[4] < 0.7 and returned[8:].min() == 1.0
    assert _outside_roof(m, None) is None


def test_cli_drives_the_sensor_mix_on_real_streets(tmp_path):
    from typer.testing import CliRunner

    from gspr.data.dataset import Dataset
    from gspr.sim.cli import app

    runner = CliRunner()
    args = ["--town", "tiny", "--traversals", "3", "--frames", "1", "--width", "32", "--height", "18", "--quiet",
            "--lidar", "mix", "--streets"]
    out = tmp_path / "mix"
    for target in (out, tmp_path / "again"):
        r = runner.invoke(app, ["--out", str(target), *args])
        assert r.exit_code == 0, r.output
    files = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert files and all((out / f).read_bytes() == (tmp_path / "again" / f).read_bytes() for f in files), \
        "the same command gives the same files with the mix and the street options too"
    ds = Dataset(out)
    assert [ds.traversals[f"traversal_0{k}"].meta["lidar"] for k in range(3)] == ["nuscenes", "kitti", "os128"]
    assert ds.meta["config"]["town"]["roads"]["kerb_height"] == 0.15
    r = runner.invoke(app, ["--out", str(tmp_path / "bad"), "--town", "tiny", "--lidar", "hdl32e,velodyne-999"])
    assert r.exit_code == 2 and "--lidar" in r.stderr and "velodyne-999" in r.stderr


def test_a_spinning_sweep_is_skewed_by_the_ego_motion(mixed_world, mixed_frames):
    """At 10 Hz a KITTI sweep takes 0.1 s: the firings behind the car come 0.05 s before or after the forward one,
    so their origins lie about speed x 0.05 s behind or ahead of the sensor, along the direction of travel."""
    k = 1  # the kitti traversal
    sf, plan = mixed_frames[k], mixed_world.plans[k]
    speed = np.linalg.norm(plan.gt_poses[1, :2, 3] - plan.gt_poses[0, :2, 3]) / (plan.timestamps[1] - plan.timestamps[0])
    o = sf.lidar.origin.astype(np.float64)  # KITTI's LiDAR axes are the ego's: x forward
    assert np.abs(o[:, 0]).max() == pytest.approx(speed * 0.05, rel=0.15)
    az = np.arctan2(*(sf.lidar.points[:, 1::-1] - o[:, 1::-1]).T)  # azimuth of each firing
    ahead = np.abs(az) < 0.3
    assert np.abs(o[ahead, 0]).max() < 0.3 * speed * 0.05, "the forward firings are the frame's moment"
    behind_left, behind_right = (np.abs(az) > 2.8) & (az > 0), (np.abs(az) > 2.8) & (az < 0)
    # clockwise spin: the left rear fires first (before the frame's moment, sensor further back)
    assert o[behind_left, 0].mean() < -0.8 * speed * 0.05 and o[behind_right, 0].mean() > 0.8 * speed * 0.05


def test_instantaneous_units_have_no_skew():
    base = sim_config(seed=2, traversals=1, frames=2)
    world = SimWorld(base)
    with world.traversal(0) as sim:
        assert sim.frame(1).lidar.origin is None


def test_culling_a_skewed_sweep_against_agents_changes_nothing():
    from gspr.data.codec import encode_frame

    base = sim_config(seed=2, traversals=1, frames=4)
    cfg = replace(base, lidar=LIDAR_MODELS["kitti"])
    culled = SimWorld(cfg).traversal(0)
    plain = SimWorld(replace(cfg, render=replace(cfg.render, cull_agents=False))).traversal(0)
    checked = 0
    for i in range(len(culled)):
        a = culled.frame(i)
        moving = {s.agent.instance for s in a.agents if s.agent.moving}
        if moving & set(a.lidar.instance.tolist()):  # the sweep hits a moving agent
            assert encode_frame(a.frame) == encode_frame(plain.frame(i).frame), f"frame {i} differs"
            checked += 1
    assert checked >= 2


def test_a_spinning_sweep_with_no_agents_around_renders():
    """A town with no traffic and a spinning unit: the grown boxes of no agents are an empty set, not an error."""
    base = sim_config(seed=2, traversals=1, frames=2)
    empty = replace(base.traffic, moving_cars_per_km=0.0, parked_occupancy=0.0, pedestrians_per_km=0.0)
    cfg = replace(base, lidar=LIDAR_MODELS["nuscenes"], traffic=empty)
    with SimWorld(cfg).traversal(0) as sim:
        sf = sim.frame(1)
    assert not sf.agents and len(sf.frame.lidar) > 10_000 and sf.lidar.origin is not None
