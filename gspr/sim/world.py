"""The simulated world: a town, its traversals and their road users, rendered frame by frame.

``SimWorld(config)`` generates everything a seed determines; ``world.traversal(k)`` builds that traversal's
static scene once (town plus its parked cars); ``.frame(i)`` casts all camera and LiDAR rays of key frame i in one
batch against it and the frame's moving agents, shades the hits and returns a :class:`gspr.data.window.Frame`
with its ground-truth pose and the per-ray truth used by tests (what each LiDAR return and pixel hit).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from functools import cached_property, partial

import numpy as np

from gspr.data.codec import camera_with_encoded
from gspr.data.semantics import Label
from gspr.data.window import Boxes, Camera, Frame
from gspr.sim.config import ConditionConfig, LidarConfig, SimConfig
from gspr.sim.culling import box_corners, camera_mask, lidar_mask
from gspr.sim.lidar import LidarReturns, lidar_returns
from gspr.sim.materials import HitAttributes, SurfaceSample, SurfaceShader
from gspr.sim.mesh import Mesh
from gspr.sim.raycast import FrameScene, Hits, StaticScene
from gspr.sim.render import FrameLights, apply_fog, expose, sky_radiance, sun_direction, surface_radiance
from gspr.sim.rig import LidarModel, build_cameras, build_lidar, lidar_directions
from gspr.sim.seeding import rng_for
from gspr.sim.town import Town, generate_town
from gspr.sim.traffic import AGENT_INSTANCE_BASE, Agent, AgentState, Traffic, populate_traffic
from gspr.sim.traversal import TraversalPlan, plan_traversals

#: street lamps farther than this from the ego do not light a frame (m).
LAMP_RADIUS = 70.0


@dataclass
class SimFrame:
    frame: Frame  # what is written to the dataset (ego_pose is the recorded, noisy pose)
    gt_pose: np.ndarray  # (4, 4) true ego -> world
    lidar: LidarReturns  # per-return truth (label, instance, noise-free range)
    instances: list[np.ndarray]  # per camera (H, W) int32 instance hit by each pixel (-1: none / sky)
    agents: list[AgentState]  # agents placed in this frame (moving ones; parked ones are in the static scene)
    box_instances: np.ndarray  # (M,) instance id of each of frame.boxes


class SimWorld:
    def __init__(self, config: SimConfig):
        self.cfg = config.validate()
        self.town: Town = generate_town(config.town, config.seed)
        self.cameras = build_cameras(config.rig, config.render.vignetting)
        self.lidar = build_lidar(config.lidar)
        self._lidars: dict[LidarConfig, LidarModel] = {config.lidar: self.lidar}
        self.plans: list[TraversalPlan] = plan_traversals(self.town, config)
        self.shader = SurfaceShader(self.town.roads, self.town.facades, config.town.facade, self.town.texture_seed,
                                    terrain=self.town.terrain)

    def lidar_model(self, cfg: LidarConfig) -> LidarModel:
        """The ray table of a LiDAR unit, built once per world."""
        if cfg not in self._lidars:
            self._lidars[cfg] = build_lidar(cfg)
        return self._lidars[cfg]

    def traversal(self, k: int, condition: ConditionConfig | None = None) -> "TraversalSim":
        """Traversal k; ``condition`` replays it (same route, same road users) under other light or weather."""
        if not 0 <= k < len(self.plans):
            raise IndexError(f"traversal {k} out of range (0..{len(self.plans) - 1})")
        plan = self.plans[k] if condition is None else replace(self.plans[k], condition=condition)
        return TraversalSim(self, plan)


class TraversalSim:
    def __init__(self, world: SimWorld, plan: TraversalPlan):
        self.world, self.plan = world, plan
        cfg = world.cfg
        self.traffic: Traffic = populate_traffic(world.town, plan.duration, cfg.traffic,
                                                 rng_for(cfg.seed, "traffic", plan.index))
        self.static = StaticScene(Mesh.concat([world.town.mesh, self._lift(self.traffic.parked_mesh())]),
                                  cfg.render.threads)
        self.lidar_cfg = cfg.lidar_of(plan.index)
        self.lidar = world.lidar_model(self.lidar_cfg)
        self._beam_gain = None  # per ray: the power of its laser in this unit (constant over the traversal)
        if self.lidar_cfg.beam_gain_std > 0:
            gain = np.exp(rng_for(cfg.seed, "lidar-beams", plan.index).normal(0.0, self.lidar_cfg.beam_gain_std,
                                                                              self.lidar_cfg.beams))
            self._beam_gain = gain[self.lidar.ring]
        self._unblocked = _outside_roof(self.lidar, self.lidar_cfg.ego_roof)
        workers = cfg.render.workers
        self._pool = ThreadPoolExecutor(workers, thread_name_prefix="gspr-sim") if workers > 1 else None

    def close(self) -> None:
        """Stop the shading threads (a closed traversal can still render, serially)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self) -> "TraversalSim":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _lift(self, mesh: Mesh) -> Mesh:
        """Road users built on flat ground, set onto the town's surface (terrain, crowned roads) if it has one."""
        surface = self._surface
        return mesh if surface is None else surface.lift(mesh)

    @cached_property
    def _surface(self):
        return self.world.town.surface

    @cached_property
    def _parked_positions(self) -> np.ndarray:
        return np.array([a.position for a in self.traffic.parked]).reshape(-1, 2)

    def __len__(self) -> int:
        return len(self.plan.gt_poses)

    def frame(self, i: int) -> SimFrame:
        w, plan = self.world, self.plan
        cfg, cond = w.cfg, plan.condition
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} out of range (0..{len(self) - 1})")
        pose = plan.gt_poses[i]
        lidar_rng = rng_for(cfg.seed, "lidar", plan.index, i)
        states = self.traffic.states_near(pose, float(plan.relative_times[i]), cfg.traffic, self.traffic.moving)
        corners = box_corners(states)
        if self._surface is not None:
            corners[..., 2] += self._surface.height(corners[..., :2].reshape(-1, 2)).reshape(corners.shape[:2])
        scene = self.static.with_dynamic(self._lift(Mesh.concat([s.mesh() for s in states])), corners)

        # every camera pixel and LiDAR beam of the frame, cast in one batch
        R = pose[:3, :3]
        cams, lid = w.cameras, self.lidar
        bounds = np.cumsum([0] + [c.width * c.height for c in cams])
        n_cam = int(bounds[-1])
        l_dirs = lidar_directions(lid, float(lidar_rng.uniform(0.0, lid.azimuth_step)))
        l_to_world = pose @ lid.lidar_to_ego
        rays = np.empty((n_cam + len(l_dirs), 6), np.float32)
        dyn_mask = np.empty(len(rays), bool)
        for c, a, b in zip(cams, bounds[:-1], bounds[1:]):
            cam_to_world = pose @ c.cam_to_ego
            rays[a:b, :3] = cam_to_world[:3, 3]
            rays[a:b, 3:] = c.dirs_ego @ R.T.astype(np.float32)
            dyn_mask[a:b] = camera_mask(corners, c, cam_to_world)
        l_origins = None
        if self.lidar_cfg.rotation_hz > 0:  # each firing from where the sensor was when it fired
            l_origins, l_dirs = self._sweep_motion(i, l_dirs)
            rays[n_cam:, :3] = l_to_world[:3, 3] + l_origins @ l_to_world[:3, :3].T
            l_world = l_dirs @ l_to_world[:3, :3].T
            rays[n_cam:, 3:] = l_world
            # a ray from an origin within rho of the sweep's one hits a box only if the ray from that one reaches
            # the box grown by rho: test the grown boxes
            rho = float(np.linalg.norm(l_origins[:, :2], axis=1).max())
            grown = (corners[:, :, None, :] + np.array([[rho, rho, 0], [rho, -rho, 0], [-rho, rho, 0],
                                                        [-rho, -rho, 0]])).reshape(len(corners), 4 * corners.shape[1], 3)
            dyn_mask[n_cam:] = lidar_mask(grown, l_to_world[:3, 3], np.arctan2(l_world[:, 1], l_world[:, 0]),
                                          lid.azimuth_step)
        else:
            l_world = l_dirs @ l_to_world[:3, :3].T
            rays[n_cam:, :3] = l_to_world[:3, 3]
            rays[n_cam:, 3:] = l_world
            dyn_mask[n_cam:] = lidar_mask(corners, l_to_world[:3, 3], np.arctan2(l_world[:, 1], l_world[:, 0]),
                                          lid.azimuth_step)
        hits = scene.cast(rays, dyn_mask if cfg.render.cull_agents else None)

        # then each camera and the LiDAR are independent: shade them side by side
        lights = self._lights(pose, cond)
        jobs = [partial(self._camera, k, slice(int(a), int(b)), hits, rays, lights, scene,
                        rng_for(cfg.seed, "camera", plan.index, i, k)) for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:]))]
        jobs.append(partial(self._lidar, slice(n_cam, None), hits, rays, l_dirs, lidar_rng, self._beams_alive(i),
                            l_origins))
        results = list(self._pool.map(lambda job: job(), jobs)) if self._pool else [job() for job in jobs]
        cameras = [cam for cam, _ in results[:-1]]
        instances = [inst for _, inst in results[:-1]]
        returns = results[-1]

        boxes, box_ids = self._boxes(pose, states, returns, instances)
        frame = Frame(float(plan.timestamps[i]), returns.points, lid.lidar_to_ego.copy(), plan.poses[i].copy(),
                      cameras, boxes)
        return SimFrame(frame, pose.copy(), returns, instances, states, box_ids)

    def _camera(self, k: int, sl: slice, hits: Hits, rays: np.ndarray, lights: FrameLights, scene: FrameScene,
                rng: np.random.Generator) -> tuple[Camera, np.ndarray]:
        """Camera k's image and labels from its rays ``sl`` of the frame's batch."""
        cfg, cond = self.world.cfg, self.plan.condition
        c = self.world.cameras[k]
        hit = hits.hit[sl]
        idx = sl.start + np.nonzero(hit)[0]
        p, n, sample = self._shade(hits, idx, rays, cond)
        dirs = rays[sl, 3:]
        radiance = np.empty((len(hit), 3), np.float32)
        radiance[~hit] = sky_radiance(dirs[~hit], cond)
        radiance[hit] = surface_radiance(p, n, rays[idx, 3:], sample, lights, cond, cfg.render, scene)
        radiance = apply_fog(radiance, hits.t[sl], cond)
        labels = np.full(len(hit), Label.SKY, np.uint8)
        labels[hit] = sample.label
        img = expose(radiance.reshape(c.height, c.width, 3), c.vignette, cond, cfg.render, rng)
        cam = Camera(c.name, img, c.K.copy(), c.cam_to_ego.copy(), labels.reshape(c.height, c.width))
        if cfg.rig.image_encoding != "raw":
            cam = camera_with_encoded(cam, cfg.rig.image_encoding, cfg.rig.jpeg_quality)
        return cam, hits.instance[sl].reshape(c.height, c.width).copy()

    def _beams_alive(self, i: int) -> np.ndarray | None:
        """Per ray of frame i: whether its laser fires (dead rings never, the others miss whole sweeps at random)."""
        lc = self.lidar_cfg
        if not lc.dead_rings and lc.ring_dropout == 0:
            return self._unblocked
        alive = np.ones(lc.beams, bool)
        alive[list(lc.dead_rings)] = False
        if lc.ring_dropout > 0:
            alive &= rng_for(self.world.cfg.seed, "lidar-rings", self.plan.index, i).random(lc.beams) >= lc.ring_dropout
        alive = alive[self.lidar.ring]
        return alive if self._unblocked is None else alive & self._unblocked

    @cached_property
    def _firing_times(self) -> np.ndarray:
        """(rays,) s from the forward-facing moment to each firing (the per-frame phase, under one azimuth step,
        is left out: under 0.01 ms)."""
        fwd = self.lidar.lidar_to_ego[:3, :3].T @ np.array([1.0, 0.0, 0.0])
        d = self.lidar.dirs_lidar
        az = np.arctan2(d[:, 1], d[:, 0]) - np.arctan2(fwd[1], fwd[0])
        return -np.angle(np.exp(1j * az)) / (2 * np.pi * self.lidar_cfg.rotation_hz)

    def _sweep_motion(self, i: int, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the sensor was (origins) and where it pointed (directions) at each firing of frame i's sweep, in
        the LiDAR frame at the frame's time, which is when the sensor faces forward (firings before it come from
        behind that spot, later ones from ahead). The ego moves at its velocity and yaw rate of that moment; the
        spin is clockwise seen from above, as on Velodyne and Ouster units."""
        poses, t = self.plan.gt_poses, self.plan.timestamps
        a, b = max(i - 1, 0), min(i + 1, len(poses) - 1)
        inv = np.linalg.inv(poses[i])
        dt_ab = float(t[b] - t[a]) if b > a else 1.0
        v_ego = inv[:3, :3] @ (poses[b][:3, 3] - poses[a][:3, 3]) / dt_ab
        rel = inv @ poses[b] if b > a else np.eye(4)
        rel_a = inv @ poses[a]
        omega = (np.arctan2(rel[1, 0], rel[0, 0]) - np.arctan2(rel_a[1, 0], rel_a[0, 0])) / dt_ab
        M = self.lidar.lidar_to_ego
        dt = self._firing_times
        theta = omega * dt
        c, s = np.cos(theta), np.sin(theta)

        def turn(v: np.ndarray) -> np.ndarray:  # rotate ego-frame vectors (n, 3) by theta about z
            return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)

        lever = np.broadcast_to(M[:3, 3], dirs.shape)
        origin_ego = turn(lever) + dt[:, None] * v_ego - lever
        origins = origin_ego @ M[:3, :3]  # ego -> LiDAR axes (R^T v for row vectors)
        directions = turn(dirs @ M[:3, :3].T) @ M[:3, :3]
        return origins, directions

    def _lidar(self, sl: slice, hits: Hits, rays: np.ndarray, dirs_lidar: np.ndarray,
               rng: np.random.Generator, alive: np.ndarray | None = None,
               origins: np.ndarray | None = None) -> LidarReturns:
        """The sweep's returns from its beams ``sl`` of the frame's batch (``dirs_lidar`` in the LiDAR frame)."""
        cfg, cond = self.world.cfg, self.plan.condition
        hit = hits.hit[sl]
        local = np.nonzero(hit)[0]
        idx = sl.start + local
        _, n, sample = self._shade(hits, idx, rays, cond)
        cos_inc = np.zeros(len(hit), np.float32)
        cos_inc[local] = np.abs(np.einsum("ij,ij->i", n, rays[idx, 3:]))
        return lidar_returns(hits.t[sl], hit, cos_inc, _scatter_sample(sample, local, len(hit)), hits.instance[sl],
                             dirs_lidar, self.lidar_cfg, cond, rng, alive, self._beam_gain, origins)

    def _shade(self, hits: Hits, idx: np.ndarray, rays: np.ndarray, cond: ConditionConfig):
        """Hit points, normals facing the ray, and surface samples of the rays ``idx``."""
        d = rays[idx, 3:]
        p = rays[idx, :3] + hits.t[idx, None] * d
        n = hits.normal[idx]
        flip = np.einsum("ij,ij->i", n, d) > 0
        n[flip] = -n[flip]
        attrs = HitAttributes(p, n, hits.kind[idx], hits.label[idx], hits.albedo[idx], hits.style[idx], hits.u0[idx])
        return p, n, self.world.shader(attrs, cond)

    def _lights(self, pose: np.ndarray, cond: ConditionConfig) -> FrameLights:
        rc = self.world.cfg.render
        lamps = np.zeros((0, 3))
        heads = self.world.town.lamp_heads
        if cond.street_lamps > 0 and len(heads):
            dist = np.linalg.norm(heads[:, :2] - pose[:2, 3], axis=1)
            order = np.argsort(dist, kind="stable")[: rc.lamps_lit]
            lamps = heads[order[dist[order] < LAMP_RADIUS]]
        headlight, aim = None, np.array([1.0, 0.0, 0.0])
        if cond.headlights > 0:
            headlight = (pose @ np.append(rc.headlight_position, 1.0))[:3]
            pitch = np.radians(rc.headlight_pitch_deg)
            aim = pose[:3, :3] @ np.array([np.cos(pitch), 0.0, -np.sin(pitch)])
        return FrameLights(sun_direction(cond), lamps, headlight, aim)

    def _boxes(self, pose: np.ndarray, states: list[AgentState], returns: LidarReturns,
               instances: list[np.ndarray]) -> tuple[Boxes, np.ndarray]:
        """Boxes of agents seen by at least one LiDAR return or a few pixels, in the ego frame, by instance id."""
        cfg = self.world.cfg.traffic
        seen_lidar = set(np.unique(returns.instance[returns.instance >= AGENT_INSTANCE_BASE]).tolist())
        ids, counts = np.unique(np.concatenate([m.ravel() for m in instances]), return_counts=True)
        seen_cam = {int(k) for k, c in zip(ids, counts) if k >= AGENT_INSTANCE_BASE and c >= cfg.min_visible_pixels}
        candidates: list[tuple[Agent, np.ndarray, float]] = [(s.agent, s.xy, s.yaw) for s in states]
        if len(self.traffic.parked):
            near = np.linalg.norm(self._parked_positions - pose[:2, 3], axis=1) < cfg.draw_radius
            candidates += [(a, a.position, a.yaw) for a, ok in zip(self.traffic.parked, near) if ok]
        chosen = sorted((c for c in candidates if c[0].instance in seen_lidar | seen_cam), key=lambda c: c[0].instance)
        if not chosen:
            return Boxes.empty(), np.zeros(0, np.int64)
        inv = np.linalg.inv(pose)
        ego_yaw = np.arctan2(pose[1, 0], pose[0, 0])
        centre = np.array([[*xy, a.ground + a.shape.size[2] / 2] for a, xy, _ in chosen])
        if self._surface is not None:
            centre[:, 2] += self._surface.height(centre[:, :2])
        centre = centre @ inv[:3, :3].T + inv[:3, 3]
        yaw = np.array([np.angle(np.exp(1j * (y - ego_yaw))) for _, _, y in chosen])
        boxes = Boxes(centre, np.array([a.shape.size for a, _, _ in chosen]), yaw, [a.shape.label for a, _, _ in chosen],
                      np.array([a.moving for a, _, _ in chosen], dtype=bool))
        return boxes, np.array([a.instance for a, _, _ in chosen], dtype=np.int64)


def _outside_roof(lidar: LidarModel, roof: tuple[float, float, float, float, float] | None) -> np.ndarray | None:
    """Per ray: whether it clears the ego's roof (a ray going down through the roof's elliptic top does not)."""
    if roof is None:
        return None
    cx, cy, ax, ay, top = roof
    R, o = lidar.lidar_to_ego[:3, :3], lidar.lidar_to_ego[:3, 3]
    d = lidar.dirs_lidar @ R.T
    down = d[:, 2] < 0
    t = np.where(down, (top - o[2]) / np.where(down, d[:, 2], -1.0), 0.0)
    x, y = o[0] + t * d[:, 0], o[1] + t * d[:, 1]
    return ~(down & (((x - cx) / ax) ** 2 + ((y - cy) / ay) ** 2 < 1.0))


def _scatter_sample(s: SurfaceSample, idx: np.ndarray, n: int) -> SurfaceSample:
    """A sample of the rays ``idx`` spread over all ``n`` rays (zeros elsewhere)."""
    out = {}
    for k, v in vars(s).items():
        full = np.zeros((n, *v.shape[1:]), dtype=v.dtype)
        full[idx] = v
        out[k] = full
    return SurfaceSample(**out)
