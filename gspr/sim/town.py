"""A procedural town from a seed: roads, buildings in lots along them, street furniture, parking slots.

The layout is kept as plain records (footprints, positions) next to the triangle mesh built from it, so tests
and traffic can reason about the geometry analytically (e.g. where a wall is) without going through the mesh.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gspr.data.semantics import Label
from gspr.sim.config import TownConfig
from gspr.sim.materials import FacadePattern, FacadeStyles, MaterialKind as K
from gspr.sim.mesh import Mesh, MeshBuilder, Surface, rectangle, regular_polygon
from gspr.sim.roads import RoadNetwork, generate_roads
from gspr.sim.seeding import rng_for, seed_for

#: linear-RGB wall colours per facade pattern.
WALL_COLOURS: dict[FacadePattern, tuple[tuple[float, float, float], ...]] = {
    FacadePattern.PLASTER: ((0.65, 0.58, 0.45), (0.7, 0.7, 0.68), (0.45, 0.45, 0.45), (0.6, 0.42, 0.2),
                            (0.5, 0.25, 0.15), (0.4, 0.5, 0.6), (0.45, 0.55, 0.4), (0.65, 0.45, 0.45)),
    FacadePattern.BRICK: ((0.35, 0.12, 0.07), (0.28, 0.16, 0.1), (0.55, 0.45, 0.3)),
    FacadePattern.PANELS: ((0.4, 0.4, 0.38), (0.2, 0.2, 0.22), (0.55, 0.52, 0.47)),
    FacadePattern.CURTAIN: ((0.3, 0.31, 0.33), (0.12, 0.12, 0.13)),
}
GLASS_COLOURS = ((0.03, 0.04, 0.05), (0.04, 0.07, 0.08), (0.05, 0.05, 0.07), (0.06, 0.08, 0.1))
FRAME_COLOURS = ((0.7, 0.7, 0.68), (0.08, 0.08, 0.08), (0.35, 0.3, 0.25))
ROOF_COLOURS = ((0.12, 0.12, 0.12), (0.2, 0.19, 0.18))
TILE_COLOURS = ((0.35, 0.1, 0.06), (0.18, 0.09, 0.06), (0.15, 0.15, 0.16))
CROWN_COLOURS = ((0.05, 0.12, 0.03), (0.08, 0.15, 0.04), (0.1, 0.14, 0.05), (0.25, 0.13, 0.03))
SIGN_COLOURS = (((0.6, 0.04, 0.03), (0.75, 0.75, 0.75)), ((0.04, 0.14, 0.5), (0.75, 0.75, 0.75)),
                ((0.75, 0.55, 0.02), (0.05, 0.05, 0.05)))

#: clearance of building footprints from the sidewalk's outer edge, and of trees from walls (m).
BUILDING_CLEARANCE = 0.3
TREE_WALL_CLEARANCE = 1.2
#: attempts to fit a building into a lot, shrinking it each time.
PLACEMENT_TRIES = 3


@dataclass
class BuildingPart:
    center: np.ndarray  # (2,)
    length: float  # along ``yaw``
    width: float
    yaw: float
    height: float  # eaves height (top of walls)

    def corners(self) -> np.ndarray:
        return rectangle(self.center, self.length, self.width, self.yaw)

    def contains(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        d = np.atleast_2d(xy) - self.center
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        lx, ly = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
        return (np.abs(lx) <= self.length / 2 + margin) & (np.abs(ly) <= self.width / 2 + margin)


@dataclass
class Building:
    instance: int
    parts: list[BuildingPart]
    style: int  # row in Town.facades
    gable_rise: float  # 0: flat roof


@dataclass
class Tree:
    instance: int
    position: np.ndarray  # (2,)
    trunk_height: float
    crown_radius: float


@dataclass
class Lamp:
    instance: int
    position: np.ndarray  # (2,) foot of the pole
    head: np.ndarray  # (3,) light source position


@dataclass
class ParkingSlot:
    center: np.ndarray  # (2,)
    yaw: float  # heading of a car parked with the traffic on its side
    edge: int


@dataclass
class Town:
    cfg: TownConfig
    seed: int
    roads: RoadNetwork
    buildings: list[Building]
    facades: FacadeStyles
    trees: list[Tree]
    lamps: list[Lamp]
    parking: list[ParkingSlot]
    texture_seed: int
    mesh: Mesh = field(repr=False)
    instances: int = 0  # static instance ids used (agents number from AGENT_INSTANCE_BASE)

    @property
    def lamp_heads(self) -> np.ndarray:
        return np.array([lp.head for lp in self.lamps]).reshape(-1, 3)


def generate_town(cfg: TownConfig, seed: int) -> Town:
    """The town for ``seed``; the same seed and config always give the same town."""
    cfg.validate()
    roads = generate_roads(cfg, rng_for(seed, "roads"))
    layout = _Layout(cfg, roads, seed)
    layout.place_buildings(rng_for(seed, "buildings"))
    layout.place_furniture(rng_for(seed, "furniture"))
    layout.place_trees(rng_for(seed, "trees"))
    layout.place_parking()
    mesh = layout.build_mesh(rng_for(seed, "mesh"))
    return Town(cfg, seed, roads, layout.buildings, layout.facade_styles(), layout.trees, layout.lamps, layout.parking,
                seed_for(seed, "textures"), mesh, layout.next_id)


class _Layout:
    """Mutable state while placing things; each placement checks roads and what is already there."""

    def __init__(self, cfg: TownConfig, roads: RoadNetwork, seed: int):
        self.cfg, self.roads, self.seed = cfg, roads, seed
        self.buildings: list[Building] = []
        self.trees: list[Tree] = []
        self.lamps: list[Lamp] = []
        self.parking: list[ParkingSlot] = []
        self.poles: list[np.ndarray] = []  # foot positions of every pole (lamps, signs, lights)
        self.signs: list[tuple[np.ndarray, float, int, float]] = []  # position, facing yaw, colour, height
        self.lights: list[tuple[np.ndarray, float, int]] = []  # position, facing yaw, lit colour index
        self._style_rows: list[dict] = []
        self._parts: list[BuildingPart] = []
        self._part_table: np.ndarray | None = None  # parts as rows (centre, cos, sin, half sizes), built lazily
        self.next_id = 0
        centre = roads.nodes.mean(axis=0)
        self._centre = centre
        self._radius = float(np.max(np.linalg.norm(roads.nodes - centre, axis=1))) + 1.0

    def _new_id(self) -> int:
        self.next_id += 1
        return self.next_id - 1

    # ------------------------------------------------------------------------------------------ buildings

    def _part_free(self, part: BuildingPart) -> bool:
        """Clear of the sidewalks (sampled over the footprint) and of other buildings."""
        corners = part.corners()
        g = np.linspace(0, 1, max(2, int(part.length / 1.5) + 1))
        k = np.linspace(0, 1, max(2, int(part.width / 1.5) + 1))
        a, b = np.meshgrid(g, k, indexing="ij")
        pts = (corners[2] + a.reshape(-1, 1) * (corners[3] - corners[2]) + b.reshape(-1, 1) * (corners[1] - corners[2]))
        rc = self.roads.cfg
        if np.any(self.roads.kerb_distance(pts) < rc.sidewalk_width + BUILDING_CLEARANCE):
            return False
        r = np.hypot(part.length, part.width) / 2
        for other in self._parts:
            if np.linalg.norm(other.center - part.center) > r + np.hypot(other.length, other.width) / 2:
                continue
            if _rectangles_overlap(part, other):
                return False
        return True

    def place_buildings(self, rng: np.random.Generator) -> None:
        cfg, roads = self.cfg, self.roads
        sw = roads.cfg.sidewalk_width
        for e in range(len(roads.edges)):
            d = roads.direction[e]
            n_left = np.array([-d[1], d[0]])
            yaw = float(np.arctan2(d[1], d[0]))
            for side in (1.0, -1.0):
                u = roads.clearance[e, 0] + sw + rng.uniform(0.5, 3.0)
                end = roads.length[e] - roads.clearance[e, 1] - sw
                while True:
                    frontage = rng.uniform(*cfg.frontage)
                    if u + frontage > end:
                        break
                    depth = rng.uniform(*cfg.depth)
                    setback = rng.uniform(*cfg.setback)
                    gap = 0.0 if rng.random() < cfg.terraced_fraction else rng.uniform(*cfg.lot_gap)
                    if rng.random() >= cfg.vacant_fraction:
                        for _ in range(PLACEMENT_TRIES):  # shrink the lot until it fits
                            lateral = roads.half_width[e] + sw + setback + depth / 2
                            centre = roads.a[e] + d * (u + frontage / 2) + side * n_left * lateral
                            if self._try_building(rng, centre, frontage, depth, yaw, side * n_left, d):
                                break
                            depth *= 0.65
                            frontage *= 0.8
                    u += frontage + gap

    def _try_building(self, rng, centre, frontage, depth, yaw, back_dir, along) -> bool:
        cfg = self.cfg
        centrality = 1.0 - min(1.0, float(np.linalg.norm(centre - self._centre)) / self._radius)
        lo, hi = cfg.floors
        floors = int(np.clip(lo + np.floor(rng.random() ** (2.6 - 1.8 * centrality) * (hi - lo + 1)), lo, hi))
        fh = rng.uniform(*cfg.floor_height)
        height = floors * fh + 0.4
        main = BuildingPart(np.asarray(centre), frontage, depth, yaw, height)
        if not self._part_free(main):
            return False
        parts = [main]
        if rng.random() < cfg.wing_fraction:
            wl = frontage * rng.uniform(0.3, 0.55)
            wd = rng.uniform(5.0, 12.0)
            end = 1.0 if rng.random() < 0.5 else -1.0
            wc = main.center + back_dir * (depth / 2 + wd / 2) + along * end * (frontage - wl) / 2
            wing_floors = int(rng.integers(max(1, floors // 2), floors + 1))
            wing = BuildingPart(wc, wl, wd, yaw, wing_floors * fh + 0.4)
            if self._part_free(wing):
                parts.append(wing)
        gable = 0.0
        if len(parts) == 1 and floors <= 3 and rng.random() < cfg.gabled_fraction:
            gable = rng.uniform(*cfg.ridge_height)
        if floors >= 7:
            pattern = rng.choice([FacadePattern.CURTAIN, FacadePattern.PANELS, FacadePattern.PLASTER], p=[0.45, 0.35, 0.2])
        else:
            pattern = rng.choice([FacadePattern.PLASTER, FacadePattern.BRICK, FacadePattern.PANELS], p=[0.5, 0.3, 0.2])
        pattern = FacadePattern(int(pattern))
        colours = WALL_COLOURS[pattern]
        wall = np.asarray(colours[rng.integers(len(colours))]) * rng.uniform(0.85, 1.15)
        self._style_rows.append(dict(
            pattern=int(pattern), floors=floors, floor_height=fh, window_spacing=rng.uniform(2.2, 3.6),
            window_width=rng.uniform(0.35, 0.65), window_height=rng.uniform(0.4, 0.58), sill=rng.uniform(0.25, 0.35),
            shopfront=bool(rng.random() < 0.25 + 0.4 * centrality), glass=GLASS_COLOURS[rng.integers(len(GLASS_COLOURS))],
            frame=FRAME_COLOURS[rng.integers(len(FRAME_COLOURS))], seed=int(rng.integers(0, 2**31 - 1)), wall=tuple(wall),
            roof=ROOF_COLOURS[rng.integers(len(ROOF_COLOURS))], tiles=TILE_COLOURS[rng.integers(len(TILE_COLOURS))],
        ))
        self.buildings.append(Building(self._new_id(), parts, len(self._style_rows) - 1, gable))
        self._parts.extend(parts)
        return True

    def facade_styles(self) -> FacadeStyles:
        rows = self._style_rows
        col = lambda k, dt: np.array([r[k] for r in rows], dtype=dt).reshape(len(rows))  # noqa: E731
        rgb = lambda k: np.array([r[k] for r in rows], dtype=np.float32).reshape(-1, 3)  # noqa: E731
        return FacadeStyles(
            pattern=col("pattern", np.int64), floors=col("floors", np.int64), floor_height=col("floor_height", np.float32),
            window_spacing=col("window_spacing", np.float32), window_width=col("window_width", np.float32),
            window_height=col("window_height", np.float32), sill=col("sill", np.float32),
            shopfront=col("shopfront", bool), glass=rgb("glass"), frame=rgb("frame"), seed=col("seed", np.int64),
        )

    def _inside_building(self, xy: np.ndarray, margin: float) -> bool:
        """Whether ``xy`` lies in a building footprint grown by ``margin`` (all parts tested at once)."""
        if not self._parts:
            return False
        if self._part_table is None or len(self._part_table) != len(self._parts):
            self._part_table = np.array([[*p.center, np.cos(p.yaw), np.sin(p.yaw), p.length / 2, p.width / 2]
                                         for p in self._parts])
        t = self._part_table
        d = xy - t[:, :2]
        lx = d[:, 0] * t[:, 2] + d[:, 1] * t[:, 3]
        ly = -d[:, 0] * t[:, 3] + d[:, 1] * t[:, 2]
        return bool(np.any((np.abs(lx) <= t[:, 4] + margin) & (np.abs(ly) <= t[:, 5] + margin)))

    # ------------------------------------------------------------------------------------------ furniture

    def place_furniture(self, rng: np.random.Generator) -> None:
        cfg, roads = self.cfg, self.roads
        sw = roads.cfg.sidewalk_width
        for e in range(len(roads.edges)):
            d = roads.direction[e]
            n_left = np.array([-d[1], d[0]])
            half = roads.half_width[e]
            side = 1.0 if e % 2 == 0 else -1.0
            u = roads.clearance[e, 0] + sw + rng.uniform(2.0, 8.0)
            while u < roads.length[e] - roads.clearance[e, 1] - sw - 2.0:
                foot = roads.a[e] + d * u + side * n_left * (half + 0.5)
                head = np.append(roads.a[e] + d * u + side * n_left * (half - 1.2), cfg.lamp_height)
                self.lamps.append(Lamp(self._new_id(), foot, head))
                self.poles.append(foot)
                u += rng.uniform(*cfg.lamp_spacing)
                side = -side
        for node in range(len(roads.nodes)):
            nbrs = roads.neighbours(node)
            for j, (e, _) in enumerate(nbrs):
                at_a = roads.edges[e, 0] == node
                d_in = -roads.direction[e] if at_a else roads.direction[e]  # travel direction toward the node
                right = np.array([d_in[1], -d_in[0]])
                c = roads.clearance[e, 0 if at_a else 1]
                base = roads.nodes[node] - d_in * (c + sw + 1.5) + right * (roads.half_width[e] + 0.6)
                facing = float(np.arctan2(-d_in[1], -d_in[0]))
                if len(nbrs) >= cfg.traffic_light_min_degree:
                    corner = roads.nodes[node] - d_in * (c + 0.8) + right * (roads.half_width[e] + 0.6)
                    self.lights.append((corner, facing, 1 if j % 2 else 0))
                    self.poles.append(corner)
                if rng.random() < cfg.sign_probability:
                    self.signs.append((base, facing, int(rng.integers(len(SIGN_COLOURS))), rng.uniform(2.1, 2.6)))
                    self.poles.append(base)

    def place_trees(self, rng: np.random.Generator) -> None:
        cfg, roads = self.cfg, self.roads
        sw = roads.cfg.sidewalk_width
        poles = np.array(self.poles).reshape(-1, 2)

        def add(pos: np.ndarray) -> None:
            crown = rng.uniform(*cfg.crown_radius)
            if self._inside_building(pos, max(TREE_WALL_CLEARANCE, 0.6 * crown)):
                return
            if len(poles) and np.min(np.linalg.norm(poles - pos, axis=1)) < 2.5:
                return
            self.trees.append(Tree(self._new_id(), pos, rng.uniform(*cfg.trunk_height), crown))

        for e in range(len(roads.edges)):
            d = roads.direction[e]
            n_left = np.array([-d[1], d[0]])
            for side in (1.0, -1.0):
                if rng.random() >= cfg.tree_lined_fraction:
                    continue
                u = roads.clearance[e, 0] + sw + rng.uniform(3.0, 8.0)
                while u < roads.length[e] - roads.clearance[e, 1] - sw - 3.0:
                    add(roads.a[e] + d * u + side * n_left * (roads.half_width[e] + sw - 0.8))
                    u += rng.uniform(*cfg.tree_spacing)
        lo = roads.nodes.min(axis=0) - 20.0
        hi = roads.nodes.max(axis=0) + 20.0
        count = int(cfg.yard_trees_per_lot * len(self.buildings))
        for pos in rng.uniform(lo, hi, (count, 2)):
            if roads.kerb_distance(pos[None])[0] > sw + 2.0:
                add(pos)

    def place_parking(self) -> None:
        roads = self.roads
        rc = roads.cfg
        slot = rc.parking_slot
        for e in np.nonzero(roads.parking)[0]:
            d = roads.direction[e]
            n_left = np.array([-d[1], d[0]])
            yaw = float(np.arctan2(d[1], d[0]))
            start = roads.clearance[e, 0] + rc.sidewalk_width + 4.0
            stop = roads.length[e] - roads.clearance[e, 1] - rc.sidewalk_width - 4.0
            for side in (1.0, -1.0):
                lateral = rc.lane_width + rc.parking_width / 2
                for u in np.arange(start, stop - slot, slot) + slot / 2:
                    centre = roads.a[e] + d * u + side * n_left * lateral
                    self.parking.append(ParkingSlot(centre, yaw if side < 0 else yaw + np.pi, int(e)))

    # ------------------------------------------------------------------------------------------ mesh

    def build_mesh(self, rng: np.random.Generator) -> Mesh:
        mb = MeshBuilder()
        g = self.cfg.ground_extent
        ground = Surface(K.GROUND, Label.TERRAIN, (0.1, 0.1, 0.1))
        mb.quad(np.array([[-g, -g, 0], [g, -g, 0], [g, g, 0], [-g, g, 0]], dtype=np.float64) + np.append(self._centre, 0), ground)
        for b in self.buildings:
            self._building_mesh(mb, b)
        for t in self.trees:
            trunk = Surface(K.BARK, Label.VEGETATION, (0.12, 0.08, 0.05), t.instance)
            mb.prism(regular_polygon(t.position, rng.uniform(0.12, 0.25), 7), 0.0, t.trunk_height + 0.5, trunk)
            crown = Surface(K.FOLIAGE, Label.VEGETATION, CROWN_COLOURS[rng.integers(len(CROWN_COLOURS))], t.instance)
            r = t.crown_radius
            centre = np.append(t.position, t.trunk_height + 0.8 * r)
            mb.blob(centre, np.array([r, r, r * rng.uniform(0.8, 1.3)]), rng, 0.35, crown)
        for lamp in self.lamps:
            metal = Surface(K.METAL, Label.POLE, (0.25, 0.25, 0.26), lamp.instance)
            top = lamp.head[2] + 0.3
            mb.prism(regular_polygon(lamp.position, 0.09, 8), 0.0, top, metal, top=metal)
            arm = lamp.head[:2] - lamp.position
            arm_len = float(np.linalg.norm(arm))
            arm_yaw = float(np.arctan2(arm[1], arm[0]))
            mb.box((lamp.position + lamp.head[:2]) / 2, arm_len, 0.08, arm_yaw, top - 0.1, top, metal)
            head = Surface(K.STREET_LAMP, Label.POLE, (0.6, 0.6, 0.55), lamp.instance)
            mb.box(lamp.head[:2], 0.7, 0.3, arm_yaw, lamp.head[2] - 0.05, top - 0.1, head)
        for pos, facing, colour, height in self.signs:
            iid = self._new_id()
            mb.prism(regular_polygon(pos, 0.04, 6), 0.0, height + 0.35, Surface(K.METAL, Label.POLE, (0.4, 0.4, 0.4), iid))
            outer, inner = SIGN_COLOURS[colour]
            fwd = np.array([np.cos(facing), np.sin(facing)])
            plate_c = pos + fwd * 0.06
            mb.box(plate_c, 0.03, 0.75, facing, height, height + 0.75, Surface(K.SIGN_FACE, Label.SIGN, outer, iid))
            mb.box(plate_c + fwd * 0.02, 0.02, 0.5, facing, height + 0.125, height + 0.625, Surface(K.SIGN_FACE, Label.SIGN, inner, iid))
        for pos, facing, lit in self.lights:
            iid = self._new_id()
            mb.prism(regular_polygon(pos, 0.1, 8), 0.0, 3.6, Surface(K.METAL, Label.POLE, (0.08, 0.08, 0.08), iid))
            fwd = np.array([np.cos(facing), np.sin(facing)])
            mb.box(pos + fwd * 0.25, 0.3, 0.35, facing, 3.0, 4.0, Surface(K.METAL, Label.SIGN, (0.04, 0.04, 0.04), iid))
            for k, colour in enumerate((0, 2, 1)):  # red, amber, green from the top
                z = 3.8 - 0.3 * k
                on = colour == lit
                surf = Surface(K.TRAFFIC_LIGHT if on else K.METAL, Label.SIGN, (0.1, 0.1, 0.1), iid, style=colour)
                mb.box(pos + fwd * 0.41, 0.03, 0.2, facing, z - 0.1, z + 0.1, surf)
        return mb.build()

    def _building_mesh(self, mb: MeshBuilder, b: Building) -> None:
        row = self._style_rows[b.style]
        for part in b.parts:
            c = part.corners()
            for k in range(4):
                p0, p1 = c[k], c[(k + 1) % 4]
                along = p1 - p0
                wall_len = float(np.linalg.norm(along))
                t = along / wall_len
                u0 = float(p0 @ t) + (wall_len % row["window_spacing"]) / 2
                wall = Surface(K.FACADE, Label.BUILDING, row["wall"], b.instance, b.style, u0)
                mb.quad(np.array([[*p0, 0.0], [*p1, 0.0], [*p1, part.height], [*p0, part.height]]), wall)
            if b.gable_rise > 0:
                roof = Surface(K.ROOF_TILES, Label.BUILDING, row["tiles"], b.instance, b.style)
                gable_wall = Surface(K.FACADE, Label.BUILDING, row["wall"], b.instance, b.style)
                mb.gable(part.center, part.length, part.width, part.yaw, part.height, b.gable_rise, roof, gable_wall)
            else:
                roof = Surface(K.ROOF, Label.BUILDING, row["roof"], b.instance, b.style)
                mb.quad(np.column_stack([c, np.full(4, part.height)]), roof)


def _rectangles_overlap(a: BuildingPart, b: BuildingPart) -> bool:
    """Separating-axis test for two oriented rectangles (touching edges do not count as overlap)."""
    ca, cb = a.corners(), b.corners()
    for yaw in (a.yaw, a.yaw + np.pi / 2, b.yaw, b.yaw + np.pi / 2):
        axis = np.array([np.cos(yaw), np.sin(yaw)])
        pa, pb = ca @ axis, cb @ axis
        if pa.max() <= pb.min() + 1e-6 or pb.max() <= pa.min() + 1e-6:
            return False
    return True
