"""Other road users: parked cars, moving cars and trucks, walking and standing pedestrians.

Each traversal draws its own population (the same street holds other cars on another day). Agents carry a mesh
in their own frame (x forward, origin at the centre of the box's base) and a box label in the nuScenes style;
moving agents follow lane or sidewalk paths at constant speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gspr.data.semantics import Label
from gspr.sim.config import TrafficConfig
from gspr.sim.materials import MaterialKind as K
from gspr.sim.mesh import Mesh, MeshBuilder, Surface
from gspr.sim.paths import Path, lane_path
from gspr.sim.roads import RoadNetwork
from gspr.sim.town import Town

#: agents number their instance ids from here; static structures use the ids below it.
AGENT_INSTANCE_BASE = 1_000_000
CAR_COLOURS = ((0.7, 0.7, 0.7), (0.02, 0.02, 0.02), (0.35, 0.36, 0.38), (0.5, 0.04, 0.03), (0.04, 0.1, 0.35),
               (0.15, 0.15, 0.16), (0.55, 0.5, 0.42), (0.05, 0.2, 0.1), (0.8, 0.8, 0.78))
CLOTH_COLOURS = ((0.02, 0.02, 0.03), (0.05, 0.07, 0.15), (0.35, 0.05, 0.04), (0.4, 0.4, 0.38), (0.15, 0.1, 0.06),
                 (0.5, 0.45, 0.2), (0.05, 0.18, 0.08), (0.6, 0.6, 0.6))
SKIN_COLOURS = ((0.55, 0.38, 0.28), (0.35, 0.22, 0.15), (0.18, 0.11, 0.07), (0.6, 0.45, 0.35))
#: route slack beyond the distance an agent covers in a traversal (m).
ROUTE_MARGIN = 60.0
#: corner radii (m) of car and pedestrian paths, and how far (rad, 1 sigma) a waiting pedestrian turns from the road.
CAR_TURN_RADIUS = 8.0
WALK_TURN_RADIUS = 2.0
STANDING_YAW_STD = 0.5
#: body proportions: car sill height (m), window line (share of the height above the sill), cabin length (share of
#: the length), truck cab length (share of the length).
CAR_SILL = 0.3
CAR_BELT = 0.42
CAR_CABIN = (0.48, 0.58)
TRUCK_CAB = 0.28


@dataclass
class AgentShape:
    mesh: Mesh  # in the agent frame
    size: np.ndarray  # (3,) box length, width, height
    label: str  # nuScenes-style category


@dataclass
class Agent:
    instance: int
    shape: AgentShape
    speed: float  # m/s along ``path``; 0 for parked cars and standing pedestrians
    path: Path | None = None
    s0: float = 0.0
    position: np.ndarray | None = None  # (2,) for agents without a path
    yaw: float = 0.0
    ground: float = 0.0  # m above the carriageway where it stands (pedestrians on a raised sidewalk)

    @property
    def moving(self) -> bool:
        return self.speed > 0

    def pose_at(self, t: float) -> tuple[np.ndarray, float]:
        """(xy, yaw) at ``t`` seconds after the traversal started."""
        if self.path is None:
            return self.position, self.yaw
        xy, heading = self.path.at(self.s0 + self.speed * t)
        return xy[0], float(heading[0])


@dataclass
class AgentState:
    agent: Agent
    xy: np.ndarray
    yaw: float

    def mesh(self) -> Mesh:
        return self.agent.shape.mesh.transformed(self.yaw, np.append(self.xy, self.agent.ground))


@dataclass
class Traffic:
    parked: list[Agent]
    moving: list[Agent]  # on paths: driving cars, walking and standing pedestrians

    @property
    def agents(self) -> list[Agent]:
        return self.parked + self.moving

    def parked_mesh(self) -> Mesh:
        return Mesh.concat([AgentState(a, a.position, a.yaw).mesh() for a in self.parked])

    def states_near(self, ego_pose: np.ndarray, t: float, cfg: TrafficConfig, agents: list[Agent]) -> list[AgentState]:
        """Agents within the draw radius at time ``t`` and clear of the ego's body."""
        out = []
        inv = np.linalg.inv(ego_pose)
        x0, x1, y0, y1 = cfg.ego_extent
        for a in agents:
            xy, yaw = a.pose_at(t)
            local = inv[:2, :2] @ xy + inv[:2, 3]
            if np.hypot(*local) > cfg.draw_radius:
                continue
            reach = float(np.hypot(a.shape.size[0], a.shape.size[1])) / 2 + cfg.keep_out
            if x0 - reach < local[0] < x1 + reach and y0 - reach < local[1] < y1 + reach:
                continue
            out.append(AgentState(a, xy, yaw))
        return out


def populate_traffic(town: Town, duration: float, cfg: TrafficConfig, rng: np.random.Generator) -> Traffic:
    """One traversal's road users; ``duration`` (s) sets how far moving agents' routes must reach."""
    cfg.validate()
    roads = town.roads
    next_id = iter(range(AGENT_INSTANCE_BASE, AGENT_INSTANCE_BASE + 10**6))
    parked = []
    for slot in town.parking:
        if rng.random() < cfg.parked_occupancy:
            iid = next(next_id)
            shape = vehicle_shape(rng, iid, cfg, lights=False)
            d = np.array([np.cos(slot.yaw), np.sin(slot.yaw)])
            along, across, turn = cfg.parked_jitter
            pos = slot.center + d * rng.uniform(-along, along) + np.array([-d[1], d[0]]) * rng.uniform(-across, across)
            parked.append(Agent(iid, shape, 0.0, position=pos, yaw=slot.yaw + rng.normal(0, turn)))
    moving = []
    km = roads.total_length / 1000.0
    for _ in range(int(round(cfg.moving_cars_per_km * km))):
        iid = next(next_id)
        speed = rng.uniform(*cfg.car_speed)
        route = random_walk(roads, rng, speed * duration + ROUTE_MARGIN)
        path = lane_path(roads, route, roads.route_lane_offsets(route, iid % 2), CAR_TURN_RADIUS)
        moving.append(Agent(iid, vehicle_shape(rng, iid, cfg, lights=True), speed, path, rng.uniform(0, roads.length.min())))
    for _ in range(int(round(cfg.pedestrians_per_km * km))):
        iid = next(next_id)
        standing = rng.random() < cfg.standing_fraction
        speed = 0.0 if standing else rng.uniform(*cfg.walk_speed)
        route = random_walk(roads, rng, speed * duration + ROUTE_MARGIN)
        e = roads.edge_between(route[0], route[1])
        side = 1.0 if rng.random() < 0.5 else -1.0
        offset = side * (roads.half_width[e] + roads.cfg.sidewalk_width * rng.uniform(*cfg.sidewalk_band))
        path = lane_path(roads, route, offset, WALK_TURN_RADIUS)
        first = roads.clearance[e, 0] + roads.cfg.sidewalk_width  # start on the first road's sidewalk, not a corner
        s0 = rng.uniform(first, max(first, roads.length[e] - first))
        if standing:
            xy, heading = path.at(s0)
            toward_road = float(heading[0]) + (np.pi / 2 if side < 0 else -np.pi / 2)
            moving.append(Agent(iid, person_shape(rng, iid, cfg), 0.0, position=xy[0],
                                yaw=toward_road + rng.normal(0, STANDING_YAW_STD), ground=roads.cfg.kerb_height))
        else:
            moving.append(Agent(iid, person_shape(rng, iid, cfg), speed, path, s0, ground=roads.cfg.kerb_height))
    return Traffic(parked, moving)


def random_walk(roads: RoadNetwork, rng: np.random.Generator, length: float, start: int | None = None,
                avoid: int | None = None, visited_weight: float = 1.0) -> list[int]:
    """Junctions of a drive of at least ``length`` m that never turns back; ``avoid`` bars the first step.

    Roads already driven get weight ``visited_weight`` relative to new ones (< 1 explores the town).
    """
    node = int(rng.integers(len(roads.nodes))) if start is None else start
    route, prev, total, used = [node], avoid, 0.0, set()
    while total < length:
        options = [(e, m) for e, m in roads.neighbours(node) if m != prev]
        w = np.array([visited_weight if e in used else 1.0 for e, _ in options])
        e, m = options[int(rng.choice(len(options), p=w / w.sum()))]
        used.add(e)
        total += roads.length[e]
        prev, node = node, m
        route.append(m)
    return route


# ------------------------------------------------------------------------------------------------- shapes


def _wheel(mb: MeshBuilder, x: float, y: float, radius: float, width: float, surface: Surface) -> None:
    """An octagonal wheel with its axle along y."""
    a = np.arange(8) * np.pi / 4 + np.pi / 8
    ring = np.stack([x + radius * np.cos(a), radius + radius * np.sin(a)], 1)
    verts = np.concatenate([np.column_stack([ring[:, 0], np.full(8, y - width / 2), ring[:, 1]]),
                            np.column_stack([ring[:, 0], np.full(8, y + width / 2), ring[:, 1]])])
    i = np.arange(8)
    j = (i + 1) % 8
    fan = np.stack([np.zeros(6, int), np.arange(1, 7), np.arange(2, 8)], 1)
    faces = np.concatenate([np.stack([i, j, j + 8], 1), np.stack([i, j + 8, i + 8], 1), fan, fan + 8])
    mb.triangles(verts, faces, surface)


def vehicle_shape(rng: np.random.Generator, instance: int, cfg: TrafficConfig, lights: bool) -> AgentShape:
    """A car (body, glass cabin, wheels, lamps) or a box truck, centred on its box."""
    mb = MeshBuilder()
    style = 1 if lights else 0
    paint = Surface(K.CAR_PAINT, Label.VEHICLE, CAR_COLOURS[rng.integers(len(CAR_COLOURS))], instance)
    glass = Surface(K.GLASS, Label.VEHICLE, (0.02, 0.025, 0.03), instance)
    tyre = Surface(K.TYRE, Label.VEHICLE, (0.02, 0.02, 0.02), instance)
    head = Surface(K.HEADLAMP, Label.VEHICLE, (0.6, 0.6, 0.6), instance, style)
    tail = Surface(K.TAILLAMP, Label.VEHICLE, (0.35, 0.02, 0.02), instance, style)
    truck = rng.random() < cfg.truck_fraction
    kind = cfg.truck if truck else cfg.car
    L, W, H = (rng.uniform(*r) for r in (kind.length, kind.width, kind.height))
    r = kind.wheel_radius
    if truck:
        cab = TRUCK_CAB * L
        mb.box((L / 2 - cab / 2, 0.0), cab, W, 0.0, r * 0.9, H * 0.55, paint)
        mb.box((L / 2 - cab / 2 - 0.1, 0.0), cab - 0.4, W * 0.96, 0.0, H * 0.55, H * 0.78, glass, top=paint)
        cargo = Surface(K.CAR_PAINT, Label.VEHICLE, (0.75, 0.75, 0.73), instance)
        mb.box((-cab / 2, 0.0), L - cab - 0.1, W, 0.0, r * 0.9, H, cargo)
    else:
        belt = CAR_SILL + CAR_BELT * (H - CAR_SILL)  # window line
        mb.box((0.0, 0.0), L, W, 0.0, 0.22, belt, paint)
        cabin_l = L * rng.uniform(*CAR_CABIN)
        mb.box((-L * 0.06, 0.0), cabin_l, W * 0.88, 0.0, belt, H, glass, top=paint)
    for sx in (1.0, -1.0):
        for sy in (1.0, -1.0):
            _wheel(mb, sx * (L / 2 - r * 2.4), sy * (W / 2 - 0.13), r, 0.24, tyre)
    lamp_z = 0.9 if truck else 0.62
    for sy in (1.0, -1.0):
        y = sy * (W / 2 - 0.3)
        mb.box((L / 2 + 0.005, y), 0.02, 0.35, 0.0, lamp_z, lamp_z + 0.14, head)
        mb.box((-L / 2 - 0.005, y), 0.02, 0.3, 0.0, lamp_z + 0.05, lamp_z + 0.2, tail)
    return _centred(mb.build(), kind.label)


def person_shape(rng: np.random.Generator, instance: int, cfg: TrafficConfig) -> AgentShape:
    """Legs, torso, arms and head of an adult pedestrian, centred on its box."""
    mb = MeshBuilder()
    h = rng.uniform(*cfg.person_height)
    trousers = Surface(K.CLOTH, Label.PERSON, CLOTH_COLOURS[rng.integers(len(CLOTH_COLOURS))], instance)
    shirt = Surface(K.CLOTH, Label.PERSON, CLOTH_COLOURS[rng.integers(len(CLOTH_COLOURS))], instance)
    skin = Surface(K.SKIN, Label.PERSON, SKIN_COLOURS[rng.integers(len(SKIN_COLOURS))], instance)
    stride = rng.uniform(-0.12, 0.12)
    for sy, sx in ((0.1, stride), (-0.1, -stride)):
        mb.box((sx, sy), 0.15, 0.14, 0.0, 0.0, 0.48 * h, trousers)
    mb.box((0.0, 0.0), 0.24, 0.4, 0.0, 0.48 * h, 0.82 * h, shirt)
    for sy in (0.25, -0.25):
        mb.box((0.0, sy), 0.11, 0.1, 0.0, 0.5 * h, 0.8 * h, shirt)
    mb.blob(np.array([0.0, 0.0, 0.82 * h + 0.11 * h / 1.7]), np.array([0.1, 0.09, 0.12]) * h / 1.7, rng, 0.1, skin)
    return _centred(mb.build(), "human.pedestrian.adult")


def _centred(mesh: Mesh, label: str) -> AgentShape:
    """Shift the mesh so its bounding box is centred at the origin in x, y with its base at z = 0."""
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    mesh.vertices -= np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], dtype=np.float32)
    return AgentShape(mesh, (hi - lo).astype(np.float64), label)
