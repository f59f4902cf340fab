"""The road network: a jittered junction grid with some streets removed, and the ground it paints.

The ground is one flat plane; what lies at a ground point (asphalt, kerb, sidewalk, grass) follows from its signed
distance to the kerb line of the nearest roads, a smooth minimum over road segments so that kerbs curve round the
junction corners. The exact distance goes through a coarse grid of candidate segments; it is sampled once per town
into a raster that per-frame queries interpolate (the distance is piecewise smooth, so bilinear interpolation is
accurate to millimetres along straight kerbs and about a centimetre in the rounded corners), while the road
coordinates (u, v) that place the lane markings stay exact.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from gspr.sim.config import RoadConfig, TownConfig

#: far-field value of the kerb distance where no road is near (metres; anything beyond the sidewalk).
FAR = 1.0e3
#: candidate-grid cell size (m) and how far beyond a kerb a candidate segment still matters (m).
CELL = 16.0
CANDIDATE_MARGIN = 12.0
#: spacing (m) of the kerb-distance raster that per-frame queries interpolate, and query chunk while building it.
RASTER_STEP = 0.5
RASTER_CHUNK = 200_000


@dataclass
class GroundLocation:
    """Where ground points lie relative to the roads (arrays over the points)."""

    sdf: np.ndarray  # (n,) signed distance to the kerb line: < 0 on the carriageway, FAR when no road is near
    edge: np.ndarray  # (n,) int nearest road segment, -1 when none
    u: np.ndarray  # (n,) distance along that segment from its first node
    v: np.ndarray  # (n,) lateral offset, positive to the left of the segment's direction


@dataclass
class RoadNetwork:
    nodes: np.ndarray  # (N, 2) junction positions
    edges: np.ndarray  # (E, 2) node indices, a < b
    half_width: np.ndarray  # (E,) centre line to kerb
    parking: np.ndarray  # (E,) bool: parking strips on both sides
    cfg: RoadConfig
    median: np.ndarray | None = None  # (E,) m, width of the island between the directions (0: none)
    lanes: np.ndarray | None = None  # (E,) lanes per direction
    lane_w: np.ndarray | None = None  # (E,) m, lane width
    a: np.ndarray = field(init=False)
    direction: np.ndarray = field(init=False)
    length: np.ndarray = field(init=False)
    clearance: np.ndarray = field(init=False)  # (E, 2) junction area at each end, measured along the segment
    degree: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        n = len(self.edges)
        self.median = np.zeros(n) if self.median is None else np.asarray(self.median, dtype=np.float64)
        self.lanes = np.ones(n, np.int64) if self.lanes is None else np.asarray(self.lanes, dtype=np.int64)
        self.lane_w = np.full(n, self.cfg.lane_width) if self.lane_w is None else np.asarray(self.lane_w, np.float64)
        self.a = self.nodes[self.edges[:, 0]]
        d = self.nodes[self.edges[:, 1]] - self.a
        self.length = np.linalg.norm(d, axis=1)
        self.direction = d / self.length[:, None]
        # float32 copies for the per-frame ground queries (mm precision over a town)
        self._a32, self._d32, self._len32 = (x.astype(np.float32) for x in (self.a, self.direction, self.length))
        self._half32 = self.half_width.astype(np.float32)
        self.degree = np.bincount(self.edges.ravel(), minlength=len(self.nodes))
        self.clearance = np.zeros((len(self.edges), 2))
        for e, (na, nb) in enumerate(self.edges):
            for end, n in enumerate((na, nb)):
                others = [self.half_width[o] for o, _ in self.neighbours(n) if o != e]
                self.clearance[e, end] = max(others, default=0.0)
        self._build_candidates()
        self._r_sdf: np.ndarray | None = None  # the raster is built on the first ``locate`` (planning needs none)
        self._raster_lock = threading.Lock()

    # ------------------------------------------------------------------------------------------ graph

    def neighbours(self, node: int) -> list[tuple[int, int]]:
        """(edge, other node) pairs at ``node`` in edge order (stable, so routes are deterministic)."""
        out = []
        for e in np.nonzero((self.edges[:, 0] == node) | (self.edges[:, 1] == node))[0]:
            na, nb = self.edges[e]
            out.append((int(e), int(nb if na == node else na)))
        return out

    def edge_between(self, n0: int, n1: int) -> int:
        for e, other in self.neighbours(n0):
            if other == n1:
                return e
        raise KeyError(f"no road between junctions {n0} and {n1}")

    @property
    def total_length(self) -> float:
        return float(self.length.sum())

    @property
    def has_boulevards(self) -> bool:
        return bool(np.any(self.median > 0) or np.any(self.lanes > 1))

    def lane_centre(self, edges: np.ndarray, lane: int | np.ndarray = 0) -> np.ndarray:
        """Distance (m) from the centre line to the centre of lane ``lane`` (0: next to the median or centre line,
        clipped to the road's lanes) on each of ``edges``, for traffic driving on the right."""
        e = np.asarray(edges)
        k = np.minimum(np.asarray(lane), self.lanes[e] - 1)
        return self.median[e] / 2 + self.lane_w[e] * (k + 0.5)

    def route_lane_offsets(self, route: list[int], lane: int = 0) -> np.ndarray | float:
        """Lateral offsets (negative: right of travel) of lane ``lane`` along each road of ``route``; a plain
        number where every road has one lane each way and no median (the town as before)."""
        if not self.has_boulevards:
            return -self.cfg.lane_width / 2
        edges = [self.edge_between(a, b) for a, b in zip(route[:-1], route[1:])]
        return -self.lane_centre(np.array(edges), lane)

    # ------------------------------------------------------------------------------------------ ground

    def _build_candidates(self) -> None:
        reach = self.half_width.max() + self.cfg.sidewalk_width + CANDIDATE_MARGIN
        lo = self.nodes.min(axis=0) - reach - CELL
        hi = self.nodes.max(axis=0) + reach + CELL
        shape = np.ceil((hi - lo) / CELL).astype(int)
        cx, cy = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
        centres = np.stack([cx, cy], -1).reshape(-1, 2) * CELL + lo + CELL / 2
        dist = self._segment_distance(centres, np.broadcast_to(np.arange(len(self.edges)), (len(centres), len(self.edges))))[0]
        near = dist - self.half_width[None] < reach + CELL * np.sqrt(0.5)  # anywhere in the cell
        k = max(int(near.sum(axis=1).max()), 1)
        order = np.argsort(~near, axis=1, kind="stable")[:, :k]
        cand = np.where(np.take_along_axis(near, order, 1), order, -1)
        self._grid_origin, self._grid_shape = lo, shape
        self._cand = cand.reshape(shape[0], shape[1], k)

    def _segment_distance(self, xy: np.ndarray, cand: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance, along-coordinate u and lateral v of points (n, 2) to candidate segments (n, K)."""
        c = np.maximum(cand, 0)
        ap = xy[:, None, :] - self._a32[c]
        d = self._d32[c]
        u = ap[..., 0] * d[..., 0] + ap[..., 1] * d[..., 1]
        v = d[..., 0] * ap[..., 1] - d[..., 1] * ap[..., 0]
        t = np.clip(u, 0.0, self._len32[c])
        dist = np.hypot(ap[..., 0] - t * d[..., 0], ap[..., 1] - t * d[..., 1])
        return dist, u, v

    def _build_raster(self) -> None:
        """Kerb distance and nearest road sampled every RASTER_STEP metres over the candidate grid."""
        lo = self._grid_origin
        shape = np.ceil(self._grid_shape * CELL / RASTER_STEP).astype(int) + 1
        gx, gy = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
        nodes = np.stack([gx.ravel(), gy.ravel()], 1) * RASTER_STEP + lo
        sdf = np.empty(len(nodes), np.float32)
        edge = np.empty(len(nodes), np.int32)
        for a in range(0, len(nodes), RASTER_CHUNK):
            loc = self.locate_exact(nodes[a : a + RASTER_CHUNK])
            sdf[a : a + RASTER_CHUNK] = loc.sdf
            edge[a : a + RASTER_CHUNK] = loc.edge
        self._r_origin = lo.astype(np.float32)
        self._r_shape = shape
        self._r_sdf = sdf
        self._r_edge = edge

    def locate(self, xy: np.ndarray) -> GroundLocation:
        """Kerb distance (bilinear from the raster) and exact road coordinates along the nearest road."""
        with self._raster_lock:  # frames shade cameras in parallel; the first query builds the raster once
            if self._r_sdf is None:
                self._build_raster()
        xy = np.asarray(xy, dtype=np.float32).reshape(-1, 2)
        g = (xy - self._r_origin) / np.float32(RASTER_STEP)
        i0 = np.floor(g)
        f = g - i0
        i0 = i0.astype(np.int64)
        nx, ny = self._r_shape
        inside = (i0[:, 0] >= 0) & (i0[:, 0] < nx - 1) & (i0[:, 1] >= 0) & (i0[:, 1] < ny - 1)
        k = np.where(inside, i0[:, 0] * ny + i0[:, 1], 0)
        r = self._r_sdf
        fx, fy = f[:, 0], f[:, 1]
        sdf = (r[k] * (1 - fx) + r[k + ny] * fx) * (1 - fy) + (r[k + 1] * (1 - fx) + r[k + ny + 1] * fx) * fy
        nearest = k + (fx >= 0.5) * ny + (fy >= 0.5)
        edge = np.where(inside, self._r_edge[nearest], -1)
        sdf = np.where(inside & (edge >= 0), sdf, np.float32(FAR))
        e = np.maximum(edge, 0)
        ap = xy - self._a32[e]
        d = self._d32[e]
        u = ap[:, 0] * d[:, 0] + ap[:, 1] * d[:, 1]
        v = d[:, 0] * ap[:, 1] - d[:, 1] * ap[:, 0]
        return GroundLocation(sdf, edge, u, v)

    def locate_exact(self, xy: np.ndarray) -> GroundLocation:
        """Kerb distance and road coordinates of ground points (n, 2), from the candidate segments."""
        xy = np.asarray(xy, dtype=np.float32).reshape(-1, 2)
        ij = np.floor((xy - self._grid_origin) / CELL).astype(np.int64)
        inside = np.all((ij >= 0) & (ij < self._grid_shape), axis=1)
        ij = np.clip(ij, 0, self._grid_shape - 1)
        cand = self._cand[ij[:, 0], ij[:, 1]]
        cand[~inside] = -1
        dist, u, v = self._segment_distance(xy, cand)
        s = np.where(cand >= 0, dist - self._half32[np.maximum(cand, 0)], np.float32(FAR))
        nearest = np.argmin(s, axis=1)
        rows = np.arange(len(xy))
        m = s[rows, nearest]
        k = self.cfg.junction_fillet
        sdf = m - np.float32(k) * np.log(np.sum(np.exp((m[:, None] - s) / np.float32(k)), axis=1))
        edge = np.where(m < FAR, cand[rows, nearest], -1)
        sdf = np.where(edge >= 0, sdf, FAR)
        return GroundLocation(sdf, edge, u[rows, nearest], v[rows, nearest])

    def median_mask(self, loc: GroundLocation) -> np.ndarray:
        """(n,) bool: the points lie on a road's median island (which stops short of the junction crossings)."""
        if not np.any(self.median > 0):
            return np.zeros(len(loc.sdf), bool)
        e = np.maximum(loc.edge, 0)
        end_u = np.minimum(loc.u - self.clearance[e, 0], self.length[e] - loc.u - self.clearance[e, 1])
        return (loc.edge >= 0) & (loc.sdf < 0) & (np.abs(loc.v) < self.median[e] / 2) & (end_u > self.cfg.sidewalk_width)

    def ground_height(self, xy: np.ndarray, smooth_margin: float | None = None):
        """(n,) float32 height of the ground surface above the kerb line: sidewalks and median islands stand
        ``kerb_height`` up, the raised ground falls back to the terrain over ``sidewalk_ramp`` beyond the sidewalk,
        a crowned carriageway rises ``road_crown`` per metre from its kerbs. With ``smooth_margin`` also a bool
        (n,) mask of points at least that far inside the carriageway and off any median (where the height is a
        plain slope, for coarser meshing)."""
        rc = self.cfg
        loc = self.locate(xy)
        h = np.float32(rc.kerb_height)
        ramp = np.clip(1.0 - (loc.sdf - rc.sidewalk_width) / rc.sidewalk_ramp, 0.0, 1.0)
        crown = self._crown(loc)
        z = np.where(loc.sdf >= 0, h * ramp, crown)
        median = self.median_mask(loc)
        z = np.where(median, h + crown, z).astype(np.float32)
        if smooth_margin is None:
            return z
        e = np.maximum(loc.edge, 0)
        off_median = np.abs(np.abs(loc.v) - self.median[e] / 2) > smooth_margin
        return z, (loc.sdf < -smooth_margin) & (off_median | (self.median[e] == 0)) & ~median

    def road_lift(self, xy: np.ndarray) -> np.ndarray:
        """(n,) height of the carriageway's crown above its kerb line (0 off the carriageway): what road users
        standing at ``xy`` are raised by."""
        if self.cfg.road_crown == 0:
            return np.zeros(len(np.asarray(xy).reshape(-1, 2)), np.float32)
        loc = self.locate(xy)
        on_road = (loc.sdf < 0) & ~self.median_mask(loc)
        return np.where(on_road, self._crown(loc), 0.0).astype(np.float32)

    def _crown(self, loc: GroundLocation) -> np.ndarray:
        """Crown height: rising ``road_crown`` per metre at the kerb, levelling off (a parabola) to the road's
        middle, so the profile has no ridge there."""
        if self.cfg.road_crown == 0:
            return np.zeros(len(loc.sdf), np.float32)
        d = np.maximum(-loc.sdf, 0.0)
        H = np.maximum(self.half_width[np.maximum(loc.edge, 0)], 1.0).astype(np.float32)
        d = np.minimum(d, H)
        return (np.float32(self.cfg.road_crown) * (d - d * d / (2 * H))).astype(np.float32)

    def kerb_distance(self, xy: np.ndarray) -> np.ndarray:
        """Exact signed kerb distance of a few points (placement checks; frames use the raster via ``locate``)."""
        return self.locate_exact(xy).sdf


def generate_roads(cfg: TownConfig, rng: np.random.Generator) -> RoadNetwork:
    """A jittered grid of junctions; streets are removed at random while every junction keeps two roads
    and the network stays connected, so every route can continue and the network has loops."""
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(*cfg.block_length, cfg.nodes_x - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(*cfg.block_length, cfg.nodes_y - 1))])
    gx, gy = np.meshgrid(xs - xs[-1] / 2, ys - ys[-1] / 2, indexing="ij")
    nodes = np.stack([gx.ravel(), gy.ravel()], 1) + rng.uniform(-cfg.node_jitter, cfg.node_jitter, (gx.size, 2))
    idx = np.arange(gx.size).reshape(gx.shape)
    edges = [(int(idx[i, j]), int(idx[i + 1, j])) for i in range(cfg.nodes_x - 1) for j in range(cfg.nodes_y)]
    edges += [(int(idx[i, j]), int(idx[i, j + 1])) for i in range(cfg.nodes_x) for j in range(cfg.nodes_y - 1)]
    keep = _remove_edges(len(nodes), edges, int(round(cfg.edge_removal * len(edges))), rng)
    e = np.array(sorted(keep), dtype=np.int64)
    r = cfg.roads
    parking = rng.random(len(e)) < r.parking_road_fraction
    half = r.lane_width + np.where(parking, r.parking_width, r.shoulder_width)
    if r.boulevard_fraction <= 0:
        return RoadNetwork(nodes, e, half, parking, r)
    # multi-lane roads with a median: drawn after everything above, so the rest of the town keeps its draws
    wide = rng.random(len(e)) < r.boulevard_fraction
    median = np.where(wide, rng.uniform(*r.median_width, len(e)), 0.0)
    lanes = np.where(wide, r.boulevard_lanes, 1)
    lane_w = np.where(wide, r.boulevard_lane_width, r.lane_width)
    half = np.where(wide, median / 2 + lanes * lane_w + np.where(parking, r.parking_width, r.shoulder_width), half)
    return RoadNetwork(nodes, e, half, parking, r, median, lanes, lane_w)


def _remove_edges(n: int, edges: list[tuple[int, int]], count: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    keep = list(edges)
    for k in rng.permutation(len(edges)):
        if count <= 0:
            break
        cand = edges[k]
        deg = np.bincount(np.array(keep).ravel(), minlength=n)
        if deg[cand[0]] <= 2 or deg[cand[1]] <= 2:
            continue
        rest = [x for x in keep if x != cand]
        if _connected(n, rest):
            keep = rest
            count -= 1
    return keep


def _connected(n: int, edges: list[tuple[int, int]]) -> bool:
    adj: list[list[int]] = [[] for _ in range(n)]
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    seen = {0}
    todo = deque([0])
    while todo:
        for m in adj[todo.popleft()]:
            if m not in seen:
                seen.add(m)
                todo.append(m)
    return len(seen) == n
