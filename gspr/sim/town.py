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
from gspr.sim.terrain import RoadSurface, Terrain, ground_grid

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
CROWN_OVERLAP = 0.6  # a crown may reach over a wall by this share of its radius
#: attempts to fit a building into a lot, shrinking its depth and frontage by these factors each time.
PLACEMENT_TRIES = 3
SHRINK = (0.65, 0.8)
#: facade patterns of office blocks and of other buildings, in the order of FacadeConfig's probabilities.
HIGHRISE_PATTERNS = (FacadePattern.CURTAIN, FacadePattern.PANELS, FacadePattern.PLASTER)
LOWRISE_PATTERNS = (FacadePattern.PLASTER, FacadePattern.BRICK, FacadePattern.PANELS)
#: vertex spacing (m) of the raised ground (sidewalks, kerbs, medians) when kerbs have a height; a kerb's face
#: spans one cell, and points are evaluated this many at a time while building it.
RAISED_GRID = 0.2
RAISED_CHUNK = 1_000_000
RAISED_RUN = 16
#: a crowned carriageway is meshed in blocks of this many cells where its height is a plain slope (points at least
#: RAISED_SMOOTH m inside the kerbs and off the medians, bilinear to RAISED_TOLERANCE m).
RAISED_BLOCK = 5
RAISED_SMOOTH = 0.3
RAISED_TOLERANCE = 0.002
#: cell (m) of the ground grid that carries a rolling terrain (the flat town's ground is one quad), kept this far
#: (m) beyond the town's outermost junction; coarser cells reach out to the horizon.
TERRAIN_CELL = 8.0
TERRAIN_FINE_MARGIN = 200.0
#: m before the stop line where a junction's traffic sign stands.
SIGN_SETBACK = 1.5
#: the crown's centre sits this many crown radii above the top of the bare trunk minus one radius.
CROWN_SINK = 0.2
BARK_COLOUR = (0.12, 0.08, 0.05)


@dataclass
class BuildingPart:
    center: np.ndarray  # (2,)
    length: float  # along ``yaw``
    width: float
    yaw: float
    height: float  # eaves height (top of walls)

    def corners(self) -> np.ndarray:
        return rectangle(self.center, self.length, self.width, self.yaw)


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
    terrain: Terrain | None = None  # rolling ground the town is lifted onto (None: flat at z = 0)

    @property
    def surface(self) -> RoadSurface | None:
        """What road users stand on, where it is not the flat plane z = 0 (a terrain, a crowned carriageway)."""
        if self.terrain is None and self.roads.cfg.road_crown == 0:
            return None
        return RoadSurface(self.terrain, self.roads)

    @property
    def lamp_heads(self) -> np.ndarray:
        heads = np.array([lp.head for lp in self.lamps]).reshape(-1, 3)
        if self.terrain is not None and len(heads):
            heads = heads + np.column_stack([np.zeros((len(heads), 2)), self.terrain.height(heads[:, :2])])
        return heads


def generate_town(cfg: TownConfig, seed: int) -> Town:
    """The town for ``seed``; the same seed and config always give the same town."""
    cfg.validate()
    roads = generate_roads(cfg, rng_for(seed, "roads"))
    layout = _Layout(cfg, roads, seed)
    layout.place_buildings(rng_for(seed, "buildings"))
    layout.place_furniture(rng_for(seed, "furniture"))
    layout.place_trees(rng_for(seed, "trees"))
    layout.place_parking()
    terrain = Terrain.from_config(cfg.roads, rng_for(seed, "terrain")) if cfg.roads.slope_grade > 0 else None
    mesh = layout.build_mesh(rng_for(seed, "mesh"), terrain)
    return Town(cfg, seed, roads, layout.buildings, layout.facade_styles(), layout.trees, layout.lamps, layout.parking,
                seed_for(seed, "textures"), mesh, layout.next_id, terrain)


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
                u = roads.clearance[e, 0] + sw + rng.uniform(*cfg.corner_gap)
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
                            depth *= SHRINK[0]
                            frontage *= SHRINK[1]
                    u += frontage + gap

    def _try_building(self, rng, centre, frontage, depth, yaw, back_dir, along) -> bool:
        cfg, fc = self.cfg, self.cfg.facade
        centrality = 1.0 - min(1.0, float(np.linalg.norm(centre - self._centre)) / self._radius)
        lo, hi = cfg.floors
        skew = cfg.floor_skew[0] + (cfg.floor_skew[1] - cfg.floor_skew[0]) * centrality  # taller toward the centre
        floors = int(np.clip(lo + np.floor(rng.random() ** skew * (hi - lo + 1)), lo, hi))
        fh = rng.uniform(*cfg.floor_height)
        height = floors * fh + cfg.parapet
        main = BuildingPart(np.asarray(centre), frontage, depth, yaw, height)
        if not self._part_free(main):
            return False
        parts = [main]
        if rng.random() < cfg.wing_fraction:
            wl = frontage * rng.uniform(*cfg.wing_length)
            wd = rng.uniform(*cfg.wing_depth)
            end = 1.0 if rng.random() < 0.5 else -1.0
            wc = main.center + back_dir * (depth / 2 + wd / 2) + along * end * (frontage - wl) / 2
            wing_floors = int(rng.integers(max(1, floors // 2), floors + 1))
            wing = BuildingPart(wc, wl, wd, yaw, wing_floors * fh + cfg.parapet)
            if self._part_free(wing):
                parts.append(wing)
        gable = 0.0
        if len(parts) == 1 and floors <= 3 and rng.random() < cfg.gabled_fraction:
            gable = rng.uniform(*cfg.ridge_height)
        if floors >= fc.highrise_floors:
            kinds, p = HIGHRISE_PATTERNS, fc.highrise_patterns
        else:
            kinds, p = LOWRISE_PATTERNS, fc.lowrise_patterns
        pattern = kinds[int(rng.choice(len(kinds), p=p))]
        colours = WALL_COLOURS[pattern]
        wall = np.asarray(colours[rng.integers(len(colours))]) * (1 + fc.colour_jitter * rng.uniform(-1, 1))
        pick = lambda options: options[rng.integers(len(options))]  # noqa: E731
        self._style_rows.append(dict(
            pattern=int(pattern), floors=floors, floor_height=fh, window_spacing=rng.uniform(*fc.window_spacing),
            window_width=rng.uniform(*fc.window_width), window_height=rng.uniform(*fc.window_height),
            sill=rng.uniform(*fc.sill),
            shopfront=bool(rng.random() < fc.shopfront[0] + (fc.shopfront[1] - fc.shopfront[0]) * centrality),
            glass=pick(GLASS_COLOURS), frame=pick(FRAME_COLOURS), seed=int(rng.integers(0, 2**31 - 1)),
            wall=tuple(wall), roof=pick(ROOF_COLOURS), tiles=pick(TILE_COLOURS),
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
            kerb = half + cfg.furniture_kerb_offset
            u = roads.clearance[e, 0] + sw + rng.uniform(0.0, cfg.lamp_spacing[0] / 3)
            while u < roads.length[e] - roads.clearance[e, 1] - sw:
                foot = roads.a[e] + d * u + side * n_left * kerb
                head = np.append(roads.a[e] + d * u + side * n_left * (kerb - cfg.lamp_reach), cfg.lamp_height)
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
                kerb = right * (roads.half_width[e] + cfg.furniture_kerb_offset)
                facing = float(np.arctan2(-d_in[1], -d_in[0]))
                if len(nbrs) >= cfg.traffic_light_min_degree:  # at the corner, before the crossing
                    corner = roads.nodes[node] - d_in * (c + cfg.furniture_kerb_offset) + kerb
                    self.lights.append((corner, facing, 1 if j % 2 else 0))  # alternate approaches red / green
                    self.poles.append(corner)
                if rng.random() < cfg.sign_probability:  # a little before the stop line
                    base = roads.nodes[node] - d_in * (c + sw + SIGN_SETBACK) + kerb
                    self.signs.append((base, facing, int(rng.integers(len(SIGN_COLOURS))), rng.uniform(*cfg.sign_height)))
                    self.poles.append(base)

    def place_trees(self, rng: np.random.Generator) -> None:
        cfg, roads = self.cfg, self.roads
        sw = roads.cfg.sidewalk_width
        poles = np.array(self.poles).reshape(-1, 2)

        def add(pos: np.ndarray) -> None:
            crown = rng.uniform(*cfg.crown_radius)
            if self._inside_building(pos, max(TREE_WALL_CLEARANCE, CROWN_OVERLAP * crown)):
                return
            if len(poles) and np.min(np.linalg.norm(poles - pos, axis=1)) < cfg.pole_clearance:
                return
            self.trees.append(Tree(self._new_id(), pos, rng.uniform(*cfg.trunk_height), crown))

        for e in range(len(roads.edges)):
            d = roads.direction[e]
            n_left = np.array([-d[1], d[0]])
            for side in (1.0, -1.0):
                if rng.random() >= cfg.tree_lined_fraction:
                    continue
                u = roads.clearance[e, 0] + sw + rng.uniform(0.0, cfg.tree_spacing[0])
                while u < roads.length[e] - roads.clearance[e, 1] - sw:
                    add(roads.a[e] + d * u + side * n_left * (roads.half_width[e] + sw - cfg.tree_kerb_offset))
                    u += rng.uniform(*cfg.tree_spacing)
        margin = roads.half_width.max() + sw + cfg.crown_radius[1]
        lo, hi = roads.nodes.min(axis=0) - margin, roads.nodes.max(axis=0) + margin
        count = int(cfg.yard_trees_per_lot * len(self.buildings))
        for pos in rng.uniform(lo, hi, (count, 2)):
            if roads.kerb_distance(pos[None])[0] > sw + cfg.crown_radius[0]:
                add(pos)

    def place_parking(self) -> None:
        roads = self.roads
        rc = roads.cfg
        slot = rc.parking_slot
        for e in np.nonzero(roads.parking)[0]:
            d = roads.direction[e]
            n_left = np.array([-d[1], d[0]])
            yaw = float(np.arctan2(d[1], d[0]))
            start = roads.clearance[e, 0] + rc.sidewalk_width + rc.parking_slot / 2  # clear of the stop line
            stop = roads.length[e] - roads.clearance[e, 1] - rc.sidewalk_width - rc.parking_slot / 2
            for side in (1.0, -1.0):
                if roads.has_boulevards:
                    lateral = roads.half_width[e] - rc.parking_width / 2
                else:
                    lateral = rc.lane_width + rc.parking_width / 2
                for u in np.arange(start, stop - slot, slot) + slot / 2:
                    centre = roads.a[e] + d * u + side * n_left * lateral
                    self.parking.append(ParkingSlot(centre, yaw if side < 0 else yaw + np.pi, int(e)))

    # ------------------------------------------------------------------------------------------ mesh

    def build_mesh(self, rng: np.random.Generator, terrain: Terrain | None = None) -> Mesh:
        mb = MeshBuilder()
        g = self.cfg.ground_extent
        ground = Surface(K.GROUND, Label.TERRAIN, (0.1, 0.1, 0.1))
        if terrain is None:
            corners = np.array([[-g, -g, 0], [g, -g, 0], [g, g, 0], [-g, g, 0]], dtype=np.float64)
            mb.quad(corners + np.append(self._centre, 0), ground)
        else:  # a grid the terrain can bend
            mb.triangles(*ground_grid(self._centre, g, self._radius + TERRAIN_FINE_MARGIN, TERRAIN_CELL), ground)
        for b in self.buildings:
            self._building_mesh(mb, b)
        for t in self.trees:
            cfg = self.cfg
            trunk = Surface(K.BARK, Label.VEGETATION, BARK_COLOUR, t.instance)
            r = t.crown_radius
            trunk_top = t.trunk_height + CROWN_SINK * r  # the trunk reaches into the crown
            mb.prism(regular_polygon(t.position, rng.uniform(*cfg.trunk_radius), 7), 0.0, trunk_top, trunk)
            crown = Surface(K.FOLIAGE, Label.VEGETATION, CROWN_COLOURS[rng.integers(len(CROWN_COLOURS))], t.instance)
            centre = np.append(t.position, t.trunk_height + (1 - CROWN_SINK) * r)
            mb.blob(centre, np.array([r, r, r * rng.uniform(*cfg.crown_stretch)]), rng, cfg.crown_lumpiness, crown)
        for lamp in self.lamps:
            _lamp_mesh(mb, lamp)
        for pos, facing, colour, height in self.signs:
            _sign_mesh(mb, self._new_id(), pos, facing, SIGN_COLOURS[colour], height)
        for pos, facing, lit in self.lights:
            _traffic_light_mesh(mb, self._new_id(), pos, facing, lit)
        mesh = mb.build()
        if self.roads.cfg.kerb_height > 0 or self.roads.cfg.road_crown > 0:
            mesh = Mesh.concat([mesh, raised_ground(self.roads)])
        return mesh if terrain is None else terrain.lift(mesh)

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


def raised_ground(roads: RoadNetwork, step: float = RAISED_GRID) -> Mesh:
    """The ground that stands above the kerb line (sidewalks behind their kerbs, median islands, a crowned
    carriageway) as a height field over the cells where it is raised; the flat ground plane lies beneath and
    shows everywhere else."""
    reach = float(roads.half_width.max()) + roads.cfg.sidewalk_width + roads.cfg.sidewalk_ramp + 2 * step
    lo = roads.nodes.min(axis=0) - reach
    hi = roads.nodes.max(axis=0) + reach
    nx, ny = (np.ceil((hi - lo) / step).astype(int) + 1)
    gx, gy = np.meshgrid(lo[0] + step * np.arange(nx), lo[1] + step * np.arange(ny), indexing="ij")
    xy = np.stack([gx.ravel(), gy.ravel()], 1)
    parts = [roads.ground_height(xy[a : a + RAISED_CHUNK], RAISED_SMOOTH) for a in range(0, len(xy), RAISED_CHUNK)]
    z = np.concatenate([zp for zp, _ in parts])
    zz = z.reshape(nx, ny)
    corners = (zz[:-1, :-1], zz[1:, :-1], zz[:-1, 1:], zz[1:, 1:])
    up = np.logical_or.reduce([c > 0 for c in corners])
    # a crowned carriageway is a plain slope away from kerbs and medians: there, blocks of RAISED_BLOCK x
    # RAISED_BLOCK cells whose height is bilinear to RAISED_TOLERANCE become one quad each
    block_i, block_j, covered = _coarse_blocks(zz, np.concatenate([m for _, m in parts]).reshape(nx, ny))
    up &= ~covered
    # cells wholly on the raised level are merged into runs along the grid's second axis (one quad per run): the
    # shared edges all lie at that level, so the coarser quads leave no cracks against their neighbours
    level = np.float32(roads.cfg.kerb_height)
    flat = np.logical_and.reduce([c == level for c in corners]) & ~covered
    ci, cj = np.nonzero(up & ~flat)
    pad = np.pad(flat, ((0, 0), (1, 1)))
    si, sj = np.nonzero(pad[:, 1:-1] & ~pad[:, :-2])  # run starts, row-major
    _, ej = np.nonzero(pad[:, 1:-1] & ~pad[:, 2:])  # run ends, in the same order
    # runs of at most RAISED_RUN cells, so that a terrain lifting only their corners bends them by under a mm
    pieces = (ej - sj) // RAISED_RUN + 1
    first = np.repeat(np.cumsum(pieces) - pieces, pieces)
    k = np.arange(pieces.sum()) - first
    si, sj, ej = np.repeat(si, pieces), np.repeat(sj, pieces) + k * RAISED_RUN, np.repeat(ej, pieces)
    ej = np.minimum(ej, sj + RAISED_RUN - 1)
    B = RAISED_BLOCK
    i0 = np.concatenate([ci, si, block_i * B])
    i1 = np.concatenate([ci + 1, si + 1, block_i * B + B])
    j0 = np.concatenate([cj, sj, block_j * B])
    j1 = np.concatenate([cj + 1, ej + 1, block_j * B + B])
    v00, v10, v01, v11 = i0 * ny + j0, i1 * ny + j0, i0 * ny + j1, i1 * ny + j1
    tri = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    used, inverse = np.unique(tri, return_inverse=True)
    vertices = np.column_stack([xy[used], z[used]]).astype(np.float32)
    n = len(tri)
    surface = Surface(K.GROUND, Label.SIDEWALK, (0.3, 0.3, 0.3))
    return Mesh(vertices, inverse.reshape(-1, 3).astype(np.uint32), np.full(n, surface.kind, np.uint8),
                np.full(n, surface.label, np.uint8), np.full(n, surface.instance, np.int32),
                np.tile(np.asarray(surface.albedo, np.float32), (n, 1)), np.zeros(n, np.int32), np.zeros(n, np.float32))


def _coarse_blocks(zz: np.ndarray, smooth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blocks of the raised-ground grid that one quad can stand for: every vertex smooth, raised, and on the
    bilinear patch of the block's corners to within RAISED_TOLERANCE (so the block's edges meet the fine cells
    beside them without cracks). Returns the blocks' indices and the (nx - 1, ny - 1) mask of cells they cover."""
    B = RAISED_BLOCK
    nx, ny = zz.shape
    nbx, nby = (nx - 1) // B, (ny - 1) // B
    covered = np.zeros((nx - 1, ny - 1), bool)
    if nbx == 0 or nby == 0 or not smooth.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64), covered
    win = np.lib.stride_tricks.sliding_window_view(zz, (B + 1, B + 1))[::B, ::B][:nbx, :nby]
    ok = np.lib.stride_tricks.sliding_window_view(smooth, (B + 1, B + 1))[::B, ::B][:nbx, :nby].all(axis=(2, 3))
    ok &= (win > 0).all(axis=(2, 3))
    u = (np.arange(B + 1) / B)[:, None]
    v = (np.arange(B + 1) / B)[None, :]
    z00, z10, z01, z11 = (win[..., 0, 0, None, None], win[..., -1, 0, None, None], win[..., 0, -1, None, None],
                          win[..., -1, -1, None, None])
    patch = z00 * (1 - u) * (1 - v) + z10 * u * (1 - v) + z01 * (1 - u) * v + z11 * u * v
    ok &= np.abs(win - patch).max(axis=(2, 3)) < RAISED_TOLERANCE
    covered[: nbx * B, : nby * B] = np.repeat(np.repeat(ok, B, axis=0), B, axis=1)
    bi, bj = np.nonzero(ok)
    return bi, bj, covered


def _rectangles_overlap(a: BuildingPart, b: BuildingPart) -> bool:
    """Separating-axis test for two oriented rectangles (touching edges do not count as overlap)."""
    ca, cb = a.corners(), b.corners()
    for yaw in (a.yaw, a.yaw + np.pi / 2, b.yaw, b.yaw + np.pi / 2):
        axis = np.array([np.cos(yaw), np.sin(yaw)])
        pa, pb = ca @ axis, cb @ axis
        if pa.max() <= pb.min() + 1e-6 or pb.max() <= pa.min() + 1e-6:
            return False
    return True


# ----------------------------------------------------------------------------------------------- street assets
# Dimensions in metres of the street furniture meshes (typical European street furniture).
LAMP_POLE = (0.09, 0.3)  # radius, height above the lamp head
LAMP_ARM = (0.08, 0.1)  # width, thickness
LAMP_HEAD = (0.7, 0.3, 0.25)  # length, width, height
SIGN_POLE = (0.04, 0.1)  # radius, how far the post rises above the plate
SIGN_PLATE = (0.75, 0.5, 0.03, 0.06)  # outer size, inner size, thickness, offset in front of the pole
LIGHT_POLE = (0.1, 3.6)  # radius, height
LIGHT_HOUSING = (0.3, 0.35, 3.0, 4.0, 0.25)  # depth, width, bottom, top, offset in front of the pole
LIGHT_LAMPS = (3.8, 0.3, 0.2)  # height of the top lamp, spacing, lamp size
METAL_GREY, METAL_DARK = (0.25, 0.25, 0.26), (0.08, 0.08, 0.08)


def _lamp_mesh(mb: MeshBuilder, lamp: Lamp) -> None:
    """A street lamp: pole, arm over the road and the lamp head (which glows at night)."""
    metal = Surface(K.METAL, Label.POLE, METAL_GREY, lamp.instance)
    radius, above = LAMP_POLE
    top = lamp.head[2] + above
    mb.prism(regular_polygon(lamp.position, radius, 8), 0.0, top, metal, top=metal)
    arm = lamp.head[:2] - lamp.position
    arm_yaw = float(np.arctan2(arm[1], arm[0]))
    width, thick = LAMP_ARM
    mb.box((lamp.position + lamp.head[:2]) / 2, float(np.linalg.norm(arm)), width, arm_yaw, top - thick, top, metal)
    head = Surface(K.STREET_LAMP, Label.POLE, (0.6, 0.6, 0.55), lamp.instance)
    length, hw, hh = LAMP_HEAD
    mb.box(lamp.head[:2], length, hw, arm_yaw, top - thick - hh, top - thick, head)


def _sign_mesh(mb: MeshBuilder, iid: int, pos: np.ndarray, facing: float, colours, height: float) -> None:
    """A traffic sign: a post and a two-colour plate (border and face) turned toward oncoming traffic."""
    radius, above = SIGN_POLE
    outer_size, inner_size, thick, offset = SIGN_PLATE
    mb.prism(regular_polygon(pos, radius, 6), 0.0, height + outer_size + above,
             Surface(K.METAL, Label.POLE, (0.4, 0.4, 0.4), iid))
    fwd = np.array([np.cos(facing), np.sin(facing)])
    outer, inner = colours
    plate = pos + fwd * offset
    mb.box(plate, thick, outer_size, facing, height, height + outer_size, Surface(K.SIGN_FACE, Label.SIGN, outer, iid))
    margin = (outer_size - inner_size) / 2
    mb.box(plate + fwd * thick * 0.7, thick * 0.7, inner_size, facing, height + margin, height + outer_size - margin,
           Surface(K.SIGN_FACE, Label.SIGN, inner, iid))


def _traffic_light_mesh(mb: MeshBuilder, iid: int, pos: np.ndarray, facing: float, lit: int) -> None:
    """A traffic light: pole, housing and three lamps of which ``lit`` (0 red, 1 green, 2 amber) glows."""
    radius, height = LIGHT_POLE
    mb.prism(regular_polygon(pos, radius, 8), 0.0, height, Surface(K.METAL, Label.POLE, METAL_DARK, iid))
    fwd = np.array([np.cos(facing), np.sin(facing)])
    depth, width, z0, z1, offset = LIGHT_HOUSING
    mb.box(pos + fwd * offset, depth, width, facing, z0, z1, Surface(K.METAL, Label.SIGN, (0.04, 0.04, 0.04), iid))
    top, spacing, size = LIGHT_LAMPS
    for k, colour in enumerate((0, 2, 1)):  # red, amber, green from the top
        z = top - spacing * k
        kind = K.TRAFFIC_LIGHT if colour == lit else K.METAL
        surf = Surface(kind, Label.SIGN, (0.1, 0.1, 0.1), iid, style=colour)
        mb.box(pos + fwd * (offset + depth / 2 + 0.01), 0.03, size, facing, z - size / 2, z + size / 2, surf)
