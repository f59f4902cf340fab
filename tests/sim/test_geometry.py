"""The sensors see the world where it is: LiDAR returns on walls, LiDAR and camera labels agreeing."""

from dataclasses import replace

import numpy as np

from gspr.data.codec import encode_frame
from gspr.data.semantics import Label
from gspr.sim.world import SimWorld

from .conftest import sim_config


def _world_points(sf) -> np.ndarray:
    T = sf.gt_pose @ sf.frame.lidar_to_ego
    return sf.frame.lidar[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]


def _wall_distance(q: np.ndarray, building) -> np.ndarray:
    """Distance of points to the nearest wall of a building (inf where a point is above every wall it faces)."""
    best = np.full(len(q), np.inf)
    for part in building.parts:
        c = part.corners()
        for k in range(4):
            p0, p1 = c[k], c[(k + 1) % 4]
            t = (p1 - p0) / np.linalg.norm(p1 - p0)
            along = (q[:, :2] - p0) @ t
            off = np.abs((q[:, 0] - p0[0]) * t[1] - (q[:, 1] - p0[1]) * t[0])
            on = (along > -0.05) & (along < np.linalg.norm(p1 - p0) + 0.05) & (q[:, 2] < part.height - 0.05)
            best = np.where(on, np.minimum(best, off), best)
    return best


def _wall_residuals(world: SimWorld, frames=(0, 3, 5)) -> np.ndarray:
    sim = world.traversal(0)
    buildings = {b.instance: b for b in world.town.buildings}
    out = []
    for i in frames:
        sf = sim.frame(i)
        q = _world_points(sf)
        for iid in np.unique(sf.lidar.instance):
            if iid in buildings:
                sel = sf.lidar.instance == iid
                d = _wall_distance(q[sel], buildings[iid])
                out.append(d[np.isfinite(d)])
    return np.concatenate(out)


def test_lidar_returns_on_a_wall_lie_on_that_wall():
    world = SimWorld(sim_config(traversals=1, range_noise_std=0.0))
    d = _wall_residuals(world)
    print(f"{len(d)} noise-free wall returns: max distance to the wall {d.max() * 1000:.2f} mm")
    assert len(d) > 500
    assert d.max() < 0.02


def test_lidar_range_noise_has_the_configured_spread():
    world = SimWorld(sim_config(traversals=1, range_noise_std=0.01))
    d = _wall_residuals(world, frames=(0,))
    # distance to the plane along the normal is range noise times |cos(incidence)|, so at most sigma
    rms = float(np.sqrt(np.mean(d**2)))
    print(f"wall residual rms with 1 cm range noise: {rms * 1000:.1f} mm over {len(d)} returns")
    assert 0.004 < rms < 0.011


def test_lidar_points_project_onto_pixels_of_the_same_class(day_frames):
    agree = total = 0
    for sf in day_frames[::2]:
        pe = sf.frame.lidar_in_ego()
        for cam in sf.frame.cameras:
            T = np.linalg.inv(cam.cam_to_ego)
            pc = pe @ T[:3, :3].T + T[:3, 3]
            front = pc[:, 2] > 0.5
            uv = pc[front] @ cam.K.T
            u = np.round(uv[:, 0] / uv[:, 2]).astype(int)
            v = np.round(uv[:, 1] / uv[:, 2]).astype(int)
            inside = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
            total += int(inside.sum())
            agree += int(np.sum(cam.labels[v[inside], u[inside]] == sf.lidar.label[front][inside]))
    fraction = agree / total
    print(f"LiDAR points whose pixel has the label of the surface they hit: {fraction:.4f} of {total}")
    assert total > 10_000
    assert fraction > 0.95


def test_every_class_of_the_street_appears(day_frames):
    seen = set()
    for sf in day_frames[::3]:
        for cam in sf.frame.cameras:
            seen |= set(np.unique(cam.labels).tolist())
        seen |= set(np.unique(sf.lidar.label).tolist())
    wanted = {Label.SKY, Label.ROAD, Label.SIDEWALK, Label.BUILDING, Label.VEGETATION, Label.TERRAIN, Label.POLE,
              Label.VEHICLE}
    assert wanted <= seen, f"missing {[Label(x).name for x in wanted - seen]}"


def test_lidar_reach_depends_on_the_surface(day_frames):
    asphalt, wall, intensity = [], [], []
    for sf in day_frames:
        r = np.linalg.norm(sf.frame.lidar[:, :3], axis=1)
        dark = sf.frame.lidar[:, 3] < 20  # painted lines return far more light than asphalt
        asphalt.append(r[(sf.lidar.label == Label.ROAD) & dark])
        wall.append(r[sf.lidar.label == Label.BUILDING])
        intensity.append(sf.frame.lidar[:, 3])
    asphalt, wall, intensity = map(np.concatenate, (asphalt, wall, intensity))
    print(f"farthest asphalt return {asphalt.max():.1f} m, farthest wall return {wall.max():.1f} m, "
          f"median intensity {np.median(intensity):.0f}")
    assert asphalt.max() < 25.0, "dark asphalt at a grazing angle fades out near 20 m"
    assert wall.max() > 40.0
    assert np.all(np.concatenate([asphalt, wall]) >= 1.0) and np.all(np.concatenate([asphalt, wall]) <= 70.0)
    assert np.all(intensity == np.round(intensity)) and intensity.min() >= 0 and intensity.max() <= 255
    assert 5 <= np.median(intensity) <= 40, "like real sweeps, most returns are dim (nuScenes' median is 12)"


def test_culling_rays_against_agents_changes_nothing(tiny_world):
    plain = replace(tiny_world.cfg, render=replace(tiny_world.cfg.render, cull_agents=False))
    unculled = SimWorld(plain).traversal(0)
    culled = tiny_world.traversal(0)
    checked = 0
    for i in range(len(culled)):
        a = culled.frame(i)
        if not a.agents:
            continue
        assert encode_frame(a.frame) == encode_frame(unculled.frame(i).frame), f"frame {i} differs"
        checked += 1
    assert checked >= 2
