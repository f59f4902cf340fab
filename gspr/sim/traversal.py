"""Traversal planning: routes through the town that revisit each other, and the ego's motion along them.

The first traversal drives a random route. Each later one drives a contiguous stretch of that route (its
``overlap`` share, possibly in the opposite direction, then in the other lane) framed by roads of its own before
and after, so places are revisited from other lanes, directions, times of day and weather. Poses are sampled at
the key-frame interval from a speed profile that slows through turns; the recorded pose adds GNSS-like error
(a slowly wandering bias plus white noise) to the true one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gspr.sim.config import ConditionConfig, SimConfig
from gspr.sim.paths import Path, lane_path
from gspr.sim.roads import RoadNetwork
from gspr.sim.seeding import rng_for
from gspr.sim.traffic import random_walk
from gspr.sim.town import Town

#: the first traversal's midnight (2026-01-05 00:00 UTC); traversal k happens k days later at its condition's hour.
EPOCH = 1_767_571_200.0
DAY = 86_400.0
#: integration step of the speed profile (s) and the curvature window that limits speed in turns (m).
MOTION_STEP = 0.05
CURVATURE_WINDOW = 12.0
#: the route ahead is planned this much longer than the expected drive (m), so a slow start never runs out of road.
ROUTE_SLACK = 120.0
#: distance into the first route edge where a traversal starts (m).
START_OFFSET = 8.0
#: radius (m) within which a frame of a later traversal revisits the first traversal (GSPR's 9 m positives).
REVISIT_RADIUS = 9.0


@dataclass
class TraversalPlan:
    index: int
    name: str
    condition: ConditionConfig
    reversed: bool
    route: list[int]  # junctions driven
    path: Path  # the lane path (centre of the ego's lane plus its offset)
    lane_offset: float  # m, mean lateral offset from the lane centre (positive: left)
    timestamps: np.ndarray  # (F,) s
    gt_poses: np.ndarray  # (F, 4, 4) true ego -> world
    poses: np.ndarray  # (F, 4, 4) recorded (GNSS-like) ego -> world
    speed: float  # cruising speed, m/s
    lidar: str = "hdl32e"  # name of the LiDAR unit (SimConfig.lidar_of)
    lane: int = 0  # lane kept on multi-lane roads (0: next to the median)

    @property
    def duration(self) -> float:
        return float(self.timestamps[-1] - self.timestamps[0]) if len(self.timestamps) else 0.0

    @property
    def relative_times(self) -> np.ndarray:
        return self.timestamps - self.timestamps[0]

    def meta(self) -> dict:
        return {"condition": self.condition.name, "reversed": self.reversed, "lane_offset": round(self.lane_offset, 3),
                "speed": round(self.speed, 3), "route": [int(n) for n in self.route], "lidar": self.lidar, "lane": self.lane}


def pose_matrix(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [x, y, z]
    return T


def plan_traversals(town: Town, cfg: SimConfig) -> list[TraversalPlan]:
    cfg.validate()
    roads, tc = town.roads, cfg.traversal
    plans: list[TraversalPlan] = []
    base_route: list[int] = []
    covered = (0.0, 0.0)  # centre-line arc-length interval of the first route driven by the first traversal
    for k in range(cfg.traversals):
        rng = rng_for(cfg.seed, "traversal", k)
        speed = float(rng.uniform(*tc.speed))
        expected = cfg.frames * tc.frame_interval * speed
        offset = float(np.clip(rng.normal(0.0, tc.lane_offset), -2 * tc.lane_offset, 2 * tc.lane_offset))
        reverse = cfg.reversed_of(k)
        if k == 0:
            route = random_walk(roads, rng, expected + ROUTE_SLACK, visited_weight=tc.explore_weight)
            start = START_OFFSET
        else:
            route, start = _revisiting_route(roads, rng, base_route, covered, expected, reverse, cfg)
        centre = Path.from_points(roads.nodes[np.asarray(route)])
        lane = _ego_lane(cfg, k) if roads.has_boulevards else 0
        path = lane_path(roads, route, roads.route_lane_offsets(route, lane) + offset, tc.turn_radius)
        s0 = path.project(centre.at(start)[0][0], hint=start)
        s = _drive(path, s0, speed, cfg, rng)
        if k == 0:
            base_route = route
            covered = (centre.project(path.at(s[0])[0][0], hint=s[0]), centre.project(path.at(s[-1])[0][0], hint=s[-1]))
        xy, heading = path.at(s)
        wander = _wander(len(s), tc.lane_wander, rng)
        xy = xy + wander[:, None] * np.stack([-np.sin(heading), np.cos(heading)], 1)
        surface = town.surface
        if surface is None:
            gt = np.array([pose_matrix(p[0], p[1], 0.0, h) for p, h in zip(xy, heading)])
        else:  # the vehicle rests on its wheels on the rolling or crowned road, tilted with it
            gt = np.array([surface.pose(p[0], p[1], h) for p, h in zip(xy, heading)])
        cond = cfg.condition_of(k)
        t0 = EPOCH + k * DAY + cond.hour * 3600.0
        stamps = t0 + np.arange(len(s)) * tc.frame_interval
        plans.append(TraversalPlan(k, f"traversal_{k:02d}", cond, reverse, route, path, offset, stamps, gt,
                                   gnss_poses(gt, cfg, rng), speed, cfg.lidar_of(k).name, lane))
    return plans


def _ego_lane(cfg: SimConfig, k: int) -> int:
    """Which lane traversal k keeps to on multi-lane roads (0: next to the median), from its own stream."""
    w = np.asarray(cfg.traversal.ego_lane_weights, dtype=np.float64)
    return int(rng_for(cfg.seed, "ego-lane", k).choice(len(w), p=w / w.sum()))


def _revisiting_route(roads: RoadNetwork, rng: np.random.Generator, base: list[int], covered: tuple[float, float],
                      expected: float, reverse: bool, cfg: SimConfig) -> tuple[list[int], float]:
    """A route sharing a stretch of ``base`` (inside its driven interval ``covered``), with its own ends."""
    tc = cfg.traversal
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(roads.nodes[np.asarray(base)], axis=0), axis=1))])
    c0, c1 = covered
    share_len = min(expected * rng.uniform(*tc.overlap), c1 - c0)
    a = rng.uniform(c0, max(c0, c1 - share_len))  # c1 - (c1 - c0) can round below c0
    b = a + share_len
    i = int(np.searchsorted(cum, a, side="right") - 1)
    j = int(min(np.searchsorted(cum, b, side="left"), len(base) - 1))
    j = max(j, i + 1)
    core = list(base[i : j + 1])
    entry = a - cum[i]  # where the shared stretch begins, measured along ``core``
    if reverse:
        core = core[::-1]
        entry = cum[j] - b
    lead = (expected - share_len) * rng.uniform(*tc.lead_in)  # driven before the shared stretch
    start = entry - lead
    prefix: list[int] = []
    if start < START_OFFSET:
        back = random_walk(roads, rng, START_OFFSET - start + 1.0, start=core[0], avoid=core[1])
        prefix = back[::-1][:-1]
        start += float(np.sum(np.linalg.norm(np.diff(roads.nodes[np.asarray(back)], axis=0), axis=1)))
    tail = random_walk(roads, rng, expected + ROUTE_SLACK, start=core[-1], avoid=core[-2])
    return prefix + core + tail[1:], start


def _drive(path: Path, s0: float, cruise: float, cfg: SimConfig, rng: np.random.Generator) -> np.ndarray:
    """Arc lengths of the key frames: cruising speed with a slow variation, limited by lateral acceleration."""
    tc = cfg.traversal
    period = rng.uniform(20.0, 40.0)
    phase = rng.uniform(0, 2 * np.pi)
    steps = int(round(tc.frame_interval / MOTION_STEP))
    s, t = s0, 0.0
    out = [s]
    for _ in range(cfg.frames - 1):
        for _ in range(steps):
            v = cruise * (1 + tc.speed_variation * np.sin(2 * np.pi * t / period + phase))
            kappa = float(path.curvature(np.array([s + CURVATURE_WINDOW / 4]), CURVATURE_WINDOW)[0])
            if kappa > 1e-6:
                v = min(v, max(tc.min_speed, np.sqrt(tc.lateral_accel / kappa)))
            s += v * MOTION_STEP
            t += MOTION_STEP
        if s > path.length:
            raise RuntimeError("route too short for the requested frames; raise ROUTE_SLACK")
        out.append(s)
    return np.array(out)


def _wander(n: int, amplitude: float, rng: np.random.Generator) -> np.ndarray:
    """A smooth lateral wander within the lane: two slow sinusoids."""
    k = np.arange(n)
    return amplitude * (np.sin(2 * np.pi * k / rng.uniform(30, 60) + rng.uniform(0, 6.3))
                        + 0.5 * np.sin(2 * np.pi * k / rng.uniform(9, 17) + rng.uniform(0, 6.3))) / 1.5


def gnss_poses(gt: np.ndarray, cfg: SimConfig, rng: np.random.Generator) -> np.ndarray:
    """The recorded poses: true poses with a correlated bias (Gauss-Markov) and white noise on x, y, z, yaw."""
    tc = cfg.traversal
    n = len(gt)
    rho = np.exp(-tc.frame_interval / tc.gnss_bias_tau)
    bias = np.empty((n, 2))
    bias[0] = rng.normal(0, tc.gnss_bias_std, 2)
    for i in range(1, n):
        bias[i] = rho * bias[i - 1] + np.sqrt(1 - rho**2) * rng.normal(0, tc.gnss_bias_std, 2)
    white = rng.normal(0, tc.gnss_white_std, (n, 2))
    dz = rng.normal(0, tc.gnss_z_std, n)
    dyaw = np.radians(rng.normal(0, tc.gnss_yaw_std_deg, n))
    out = np.empty_like(gt)
    for i in range(n):
        yaw = np.arctan2(gt[i, 1, 0], gt[i, 0, 0]) + dyaw[i]
        x, y = gt[i, :2, 3] + bias[i] + white[i]
        out[i] = pose_matrix(x, y, gt[i, 2, 3] + dz[i], yaw)
        if gt[i, 2, 2] != 1.0:  # tilted on a slope: an INS reports the attitude too, with the heading error
            c, s = np.cos(dyaw[i]), np.sin(dyaw[i])
            out[i, :3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ gt[i, :3, :3]
    return out


def revisit_fraction(plans: list[TraversalPlan], k: int, radius: float = REVISIT_RADIUS) -> float:
    """Share of traversal k's frames with a frame of the first traversal within ``radius`` (true poses)."""
    ref = plans[0].gt_poses[:, :2, 3]
    xy = plans[k].gt_poses[:, :2, 3]
    d = np.linalg.norm(xy[:, None, :] - ref[None, :, :], axis=2).min(axis=1)
    return float(np.mean(d <= radius))
