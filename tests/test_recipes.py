"""The recipes run: ``recipes/sim_models.py all --dry-run`` lists every step of both simulated-training models in
order and names only commands and options the ``gspr`` CLI has; ``recipes/real_lidar.py --help`` starts."""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODELS = ("fast-cpu", "lidar-only")


def dry_run(root: Path) -> list[str]:
    r = subprocess.run([sys.executable, str(ROOT / "recipes" / "sim_models.py"), "all", "--dry-run", "--root",
                        str(root)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout.splitlines()


def test_sim_models_dry_run_lists_every_step_of_both_models_in_order(tmp_path):
    lines = dry_run(tmp_path)
    headers = [line[3:].split(":")[0] for line in lines if line.startswith("== ")]
    assert headers == ["sim", "prepare fast-cpu", "prepare lidar-only",
                       *(f"{step} {m}" for m in MODELS for step in ("train", "select", "eval"))]
    text = "\n".join(lines)
    for seed in (1, 2, 3, 4, 5, 6, 7, 100, 101, 12, 13, 14, 15):
        assert f" --seed {seed} " in text
    # v3 to 8 epochs at one thread, then to 12 at two; B 12 epochs at one thread; nothing written to gspr/models/
    assert "gspr train cache/train-fast-cpu runs/light/jitter-6towns --network fast-cpu --epochs 8" in text
    assert "--epochs 12 --tuples-per-epoch 300 --lr 3e-5 --positive best --augment-light" in text
    assert "gspr train cache/train-lidar-only runs/light/lidar-only-6towns --network fast-cpu --epochs 12" in text
    for n in range(6, 13):
        assert f"--model runs/light/jitter-6towns/model-ep{n}.pt" in text
        assert f"--lidar-model runs/light/lidar-only-6towns/model-ep{n}.pt" in text
    assert "gspr/models/" not in text
    assert all(not (tmp_path / d).exists() for d in ("data", "cache", "runs"))  # a dry run writes nothing


def test_sim_models_dry_run_skips_a_complete_town(tmp_path):
    town = tmp_path / "data" / "eval-s100"
    town.mkdir(parents=True)
    config = {"seed": 100, "traversals": 3, "frames": 50, "traversal": {"conditions": ["day_clear", "night", "rain"]}}
    (town / "dataset.json").write_text(json.dumps({"meta": {"config": config}, "traversals": [
        {"name": f"traversal_0{i}", "frames": 50} for i in range(3)]}))
    lines = dry_run(tmp_path)
    assert [line for line in lines if "--out data/eval-s100 " in line][0].startswith("   done (")
    assert [line for line in lines if "--out data/eval-s101 " in line][0].startswith(" $ gspr sim")


def test_sim_models_commands_exist_in_the_cli(tmp_path):
    import typer

    from gspr.cli import app

    top = typer.main.get_command(app)
    commands = [shlex.split(line.split("$ ", 1)[1], comments=True) for line in dry_run(tmp_path)
                if line.startswith(" $ gspr ")]
    assert len(commands) > 40
    for tokens in commands:
        command, rest = top, tokens[1:]
        while hasattr(command, "commands"):  # a group: the next word names its command
            assert rest and rest[0] in command.commands, f"no command {rest[:1]} in: {shlex.join(tokens)}"
            command, rest = command.commands[rest[0]], rest[1:]
        options = {o for p in command.params for o in (*p.opts, *p.secondary_opts)}
        unknown = [t for t in rest if t.startswith("--") and t.split("=")[0] not in options]
        assert not unknown, f"options {unknown} not in: {shlex.join(tokens)}"


def test_real_lidar_recipe_help():
    r = subprocess.run([sys.executable, str(ROOT / "recipes" / "real_lidar.py"), "--help"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "cells" in r.stdout


def _real_lidar_recipe():
    import importlib.util

    spec = importlib.util.spec_from_file_location("real_lidar_recipe", ROOT / "recipes" / "real_lidar.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_rendered_pseudo_revisit_hides_what_a_nearer_surface_occludes():
    """The re-rendered validation's virtual LiDAR returns the nearest map point per beam and azimuth step: a far
    wall is seen only outside the shadow of a nearer one, and no (beam, step) returns twice."""
    import numpy as np

    recipe = _real_lidar_recipe()
    g = np.linspace(-4.0, 4.0, 161)
    yy, zz = np.meshgrid(g, g / 2)
    far = np.stack([np.full(yy.size, 20.0), yy.ravel() * 3, zz.ravel()], axis=1)
    near_mask = (np.abs(yy.ravel()) < 1.0) & (np.abs(zz.ravel()) < 1.0)
    near = np.stack([np.full(near_mask.sum(), 10.0), yy.ravel()[near_mask] / 2, zz.ravel()[near_mask] / 2], axis=1)
    world = np.concatenate([far, near])
    world = np.concatenate([world, np.ones((len(world), 1))], axis=1)
    pose = np.eye(4)
    pose[:3, 3] = [100.0, -50.0, 2.0]  # the sensor anywhere in the world
    world[:, :3] += pose[:3, 3]
    out = recipe.rendered_frame(world, pose)
    assert out.dtype == np.float32 and out.shape[1] == 4
    seen_far = out[np.isclose(out[:, 0], 20.0)]
    seen_near = out[np.isclose(out[:, 0], 10.0)]
    assert len(seen_near) > 20 and len(seen_far) > 100
    # behind the near wall (|y| < 0.5, |z| < 0.5 at 10 m, so |y|, |z| < 1 at 20 m): nothing of the far wall
    shadow = (np.abs(seen_far[:, 1]) < 0.9) & (np.abs(seen_far[:, 2]) < 0.9)
    assert not shadow.any()
    el = np.degrees(np.arcsin(out[:, 2] / np.linalg.norm(out[:, :3], axis=1)))
    step = ((np.arctan2(out[:, 1], out[:, 0]) + np.pi) / (2 * np.pi) * recipe.RENDER_AZIMUTH_STEPS).astype(int)
    ring = np.abs(el[:, None] - np.asarray(recipe.RENDER_BEAMS_DEG)[None, :]).argmin(axis=1)
    assert len(set(zip(ring.tolist(), step.tolist()))) == len(out)


def test_rendered_revisit_moves_the_sensor_along_across_and_round():
    """Round 6's training revisits: the rendered window's vehicle stands ``along_m`` ahead and ``lateral_m`` to
    the left of the driven one, turned by ``yaw_deg``, and its returns are map points seen from there."""
    import numpy as np

    from gspr.data.window import Frame, SensorWindow

    recipe = _real_lidar_recipe()
    ego = np.eye(4)
    ego[:3, 3] = [30.0, 40.0, 0.0]
    lidar_to_ego = np.eye(4)
    lidar_to_ego[2, 3] = 1.8
    window = SensorWindow([Frame(0.0, np.zeros((1, 4), np.float32), lidar_to_ego, ego)])
    g = np.linspace(-6.0, 6.0, 121)
    yy, zz = np.meshgrid(g, g / 3)
    wall = np.stack([np.full(yy.size, 42.0), 35.0 + yy.ravel(), 1.8 + zz.ravel(), np.ones(yy.size)], axis=1)
    out = recipe.rendered(window, wall, lateral_m=-5.0, yaw_deg=90.0, along_m=2.0)
    frame = out.frames[0]
    np.testing.assert_allclose(out.pose[:2, 3], [32.0, 35.0])
    np.testing.assert_allclose(out.pose[:2, 0], [0.0, 1.0], atol=1e-12)  # x forward now points along +y
    sensor = frame.ego_pose @ frame.lidar_to_ego
    world = frame.lidar[:, :3].astype(np.float64) @ sensor[:3, :3].T + sensor[:3, 3]
    assert len(world) > 50
    # every return is a wall point; facing +y, the vehicle has the wall 10 m to its right (sensor -y)
    assert np.abs(world[:, 0] - 42.0).max() < 1e-4
    assert (frame.lidar[:, 1] < -9.0).all() and np.abs(frame.lidar[:, 0]).max() < 6.5
    variants = recipe.tune_variants("scene-0005", 7)
    assert variants == recipe.tune_variants("scene-0005", 7) and len(variants) == recipe.TUNE_VARIANTS
    assert all(3.0 <= abs(lat) <= 9.0 and abs(al) <= 2.0 and 0 <= yaw < 360 for lat, al, yaw in variants)


def test_ray_pick_returns_the_front_point_nearest_the_beam():
    """The fidelity probe's "ray" rule: of the map points in one (beam, step), those within RAY_FRONT of the
    nearest range are the front surface, and the one nearest the beam's centre line is returned; a point behind
    the front is never returned, however well it sits on the beam; "nearest" keeps the smallest range."""
    import numpy as np
    import pytest

    recipe = _real_lidar_recipe()
    beam = recipe.RENDER_BEAMS_DEG[20]
    half_step = 180.0 / recipe.RENDER_AZIMUTH_STEPS  # degrees from a step's edge to its centre

    def point(r, elevation, azimuth):
        e, a = np.radians(elevation), np.radians(azimuth)
        return [r * np.cos(e) * np.cos(a), r * np.cos(e) * np.sin(a), r * np.sin(e), 1.0]

    # all in the step whose centre is at azimuth 180 - half_step (arctan2 + pi puts 180 deg at the last step)
    on_axis = 180.0 - half_step
    off = point(10.0, beam + 0.5, on_axis + 0.3 * half_step)  # nearest, off the centre line
    front = point(10.5, beam + 0.05, on_axis)  # 5 % farther: front surface, on the centre line
    behind = point(13.0, beam, on_axis)  # 30 % farther: occluded
    world = np.array([off, front, behind])
    ray = recipe.rendered_frame(world, np.eye(4), pick="ray")
    nearest = recipe.rendered_frame(world, np.eye(4), pick="nearest")
    assert len(ray) == len(nearest) == 1
    np.testing.assert_allclose(np.linalg.norm(ray[0, :3]), 10.5, rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(nearest[0, :3]), 10.0, rtol=1e-5)
    with pytest.raises(ValueError, match="pick"):
        recipe.rendered_frame(world, np.eye(4), pick="farthest")


def test_map_views_score_a_place_by_its_nearest_descriptor():
    """``first_hits`` with map views: a place's distance is the smallest over its own descriptor and its views', so a query
    that only a view resembles finds that place first; without views its first hit is ranked after the
    distractor."""
    import numpy as np

    recipe = _real_lidar_recipe()
    db_xy = np.array([[0.0, 0.0], [100.0, 0.0]])  # the true place, a distractor far away
    db_desc = np.array([[1.0, 0.0], [0.0, 0.4]])
    views = np.array([[[0.0, 0.0], [5.0, 5.0]]])  # one view per place: the true place's matches the query
    q_desc, q_xy = np.array([[0.0, 0.05]]), np.array([[3.0, 0.0]])
    assert recipe.first_hits(q_desc, q_xy, db_desc, db_xy, 9.0) == [1]
    assert recipe.first_hits(q_desc, q_xy, db_desc, db_xy, 9.0, views) == [0]
    assert recipe.first_hits(q_desc, np.array([[50.0, 0.0]]), db_desc, db_xy, 9.0, views) == []  # not findable


def test_surfel_map_returns_lie_on_the_surfaces_their_beams_meet_first():
    """The ray-cast renderer: over a road plane and a wall 10 m ahead, the returns lie on one of the two (all but
    the few that meet a surfel tilted where wall and road meet, or at the wall's edges), and beams that reach the
    wall do not return the road behind it."""
    import numpy as np

    recipe = _real_lidar_recipe()
    g = np.arange(-30.0, 30.0, 0.1)
    xx, yy = np.meshgrid(g, g)
    road = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    wy, wz = np.meshgrid(np.arange(-5.0, 5.0, 0.1), np.arange(0.05, 4.0, 0.1))
    wall = np.stack([np.full(wy.size, 10.0), wy.ravel(), wz.ravel()], axis=1)
    world = np.concatenate([road, wall])
    world = np.concatenate([world, np.ones((len(world), 1))], axis=1)
    pose = np.eye(4)
    pose[2, 3] = 1.8
    out = recipe.SurfelMap(world).frame(pose)
    assert out.dtype == np.float32 and out.shape[1] == 4 and len(out) > 10000
    p = out[:, :3] + pose[:3, 3]
    on_road, on_wall = np.abs(p[:, 2]) < 0.05, (np.abs(p[:, 0] - 10.0) < 0.05) & (np.abs(p[:, 1]) < 5.1)
    assert (on_road | on_wall).mean() > 0.98, (on_road | on_wall).mean()
    assert on_wall.sum() > 100
    assert not (on_road & (p[:, 0] > 10.5) & (np.abs(p[:, 1] / p[:, 0]) < 0.4)).any()  # hidden by the wall
    r = np.linalg.norm(out[:, :3], axis=1)
    assert (r >= recipe.RENDER_RANGE_M[0]).all() and (r < recipe.RENDER_RANGE_M[1]).all()


def test_a_window_renders_from_its_flattened_pose_as_the_map_is_built():
    """Maps flatten their scans' poses (nuScenes' poses tilt but never climb); a rendering from a window whose
    pose tilts by 3 deg stands level too, so the map's road comes back at the road's height below the sensor."""
    import numpy as np

    from gspr.data.window import Frame, SensorWindow

    recipe = _real_lidar_recipe()
    c, s = np.cos(np.radians(3.0)), np.sin(np.radians(3.0))
    ego = np.array([[c, 0, -s, 5.0], [0, 1, 0, 0], [s, 0, c, 0], [0, 0, 0, 1.0]])
    flat = recipe.flattened(ego)
    np.testing.assert_allclose(flat[:3, 3], ego[:3, 3])
    np.testing.assert_allclose(flat[:3, :3], np.eye(3), atol=1e-12)
    lidar_to_ego = np.eye(4)
    lidar_to_ego[2, 3] = 1.8
    g = np.arange(-20.0, 30.0, 0.1)
    xx, yy = np.meshgrid(g, g)
    world = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size), np.ones(xx.size)], axis=1)
    window = SensorWindow([Frame(0.0, np.zeros((1, 4), np.float32), lidar_to_ego, ego)])
    frame = recipe.rendered(window, world, 0.0, 0.0).frames[0]
    assert len(frame.lidar) > 1000
    assert np.abs(frame.lidar[:, 2] + 1.8).max() < 1e-4
    np.testing.assert_allclose(frame.ego_pose, flat, atol=1e-12)


def test_round11_validation_town_revisits_from_the_other_carriageway():
    """The validation boulevard town of round 11 (recipes/real_lidar.py street_config): both reversed traversals
    pass the forward one's places 6-8.5 m over (the lane by the median each way), turned about 180 degrees, as
    scene 0004 revisits scene 0002; its planned poses are checked, nothing is rendered."""
    import numpy as np

    from gspr.sim.world import SimWorld

    r = _real_lidar_recipe()
    cfg = r.street_config(r.STREET_VAL_SEED, validation=True)
    cfg.validate()
    plans = SimWorld(cfg).plans
    assert [p.lidar for p in plans] == ["nuscenes"] * 3
    forward = plans[0].gt_poses
    for plan in plans[1:]:
        q = plan.gt_poses
        d = np.linalg.norm(q[:, None, :2, 3] - forward[None, :, :2, 3], axis=2)
        near = d.min(axis=1) <= 9.0
        assert near.sum() >= 30, near.sum()
        j = d.argmin(axis=1)[near]
        heading = np.arctan2(q[near, 1, 0], q[near, 0, 0]) - np.arctan2(forward[j, 1, 0], forward[j, 0, 0])
        turned = np.degrees(np.abs(np.angle(np.exp(1j * heading))))
        assert np.median(turned) > 170 and 6.0 < np.median(d.min(axis=1)[near]) < 8.5


def test_street_centre_guess_is_the_midpoint_of_the_walls_either_side():
    """The street-centre probe's wall midpoint (recipes/real_lidar.py street_centre_y): walls 10 m to the left and
    4 m to the right put the centre 3 m left, and moving the cloud sideways moves the guess with it; the ground
    and a side with too little structure are ignored."""
    import numpy as np

    r = _real_lidar_recipe()
    rng = np.random.default_rng(0)
    x, z = rng.uniform(-15, 15, 400), rng.uniform(0.6, 3.5, 400)
    walls = np.concatenate([np.stack([x, np.full(400, 10.0), z], 1), np.stack([x, np.full(400, -4.0), z], 1)])
    ground = np.stack([rng.uniform(-15, 15, 2000), rng.uniform(-30, 30, 2000), np.zeros(2000)], 1)
    cloud = np.concatenate([walls, ground]).astype(np.float32)
    assert abs(r.street_centre_y(cloud, (20.0, 50)) - 3.0) < 1e-3
    assert abs(r.street_centre_y(cloud + np.float32([0.0, -2.5, 0.0]), (20.0, 50)) - 0.5) < 1e-3
    assert r.street_centre_y(cloud, None) == 0.0
    assert r.street_centre_y(np.concatenate([walls[:400], ground]), (20.0, 50)) == 0.0  # no right wall
