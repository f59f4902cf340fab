"""Materials: what a surface looks like to the cameras and the LiDAR at a hit point.

Each triangle names a :class:`MaterialKind`; its shader turns hit points into albedo (linear RGB), emission
(lamps, lit windows), gloss (how much sky it mirrors) and near-infrared reflectivity (LiDAR intensity). Textures
are procedural, evaluated in world coordinates: window grids, bricks, panels, paving, lane markings, zebra
crossings, grass. The ground shader also decides the semantic class of ground points (road, sidewalk, terrain).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from gspr.data.semantics import Label
from gspr.sim.config import ConditionConfig, FacadeConfig, RoadConfig
from gspr.sim.procedural import NoiseField, hash_unit
from gspr.sim.roads import RoadNetwork


class MaterialKind(IntEnum):
    GROUND = 0
    FACADE = 1
    ROOF = 2
    ROOF_TILES = 3
    BARK = 4
    FOLIAGE = 5
    METAL = 6
    SIGN_FACE = 7
    CAR_PAINT = 8
    GLASS = 9
    TYRE = 10
    HEADLAMP = 11
    TAILLAMP = 12
    STREET_LAMP = 13
    TRAFFIC_LIGHT = 14
    SKIN = 15
    CLOTH = 16


@dataclass(frozen=True)
class MaterialProps:
    reflectivity: float  # near-infrared (905 nm) diffuse reflectivity, drives LiDAR intensity and reach
    gloss: float = 0.0  # strength of the mirrored sky (Fresnel-weighted)
    retroreflective: bool = False  # returns light toward the source whatever the incidence (signs, reflectors)
    lidar_pass: float = 0.0  # chance a LiDAR pulse passes through instead of returning (glass)


PROPS: dict[MaterialKind, MaterialProps] = {
    MaterialKind.GROUND: MaterialProps(0.1),  # overridden per ground class below
    MaterialKind.FACADE: MaterialProps(0.35),
    MaterialKind.ROOF: MaterialProps(0.15),
    MaterialKind.ROOF_TILES: MaterialProps(0.25, gloss=0.05),
    MaterialKind.BARK: MaterialProps(0.25),
    MaterialKind.FOLIAGE: MaterialProps(0.5),  # leaves are bright in the near infrared
    MaterialKind.METAL: MaterialProps(0.3, gloss=0.1),
    MaterialKind.SIGN_FACE: MaterialProps(0.9, gloss=0.05, retroreflective=True),
    MaterialKind.CAR_PAINT: MaterialProps(0.25, gloss=0.3),
    MaterialKind.GLASS: MaterialProps(0.08, gloss=0.7, lidar_pass=0.5),
    MaterialKind.TYRE: MaterialProps(0.04),
    MaterialKind.HEADLAMP: MaterialProps(0.7, gloss=0.4, retroreflective=True),
    MaterialKind.TAILLAMP: MaterialProps(0.7, gloss=0.3, retroreflective=True),
    MaterialKind.STREET_LAMP: MaterialProps(0.3),
    MaterialKind.TRAFFIC_LIGHT: MaterialProps(0.3, gloss=0.2),
    MaterialKind.SKIN: MaterialProps(0.35),
    MaterialKind.CLOTH: MaterialProps(0.3),
}
_N_KINDS = len(MaterialKind)
_REFL = np.array([PROPS[MaterialKind(k)].reflectivity for k in range(_N_KINDS)], np.float32)
_GLOSS = np.array([PROPS[MaterialKind(k)].gloss for k in range(_N_KINDS)], np.float32)
_RETRO = np.array([PROPS[MaterialKind(k)].retroreflective for k in range(_N_KINDS)])
_PASS = np.array([PROPS[MaterialKind(k)].lidar_pass for k in range(_N_KINDS)], np.float32)


@dataclass(frozen=True)
class Palette:
    """Linear-RGB colours and reflectivities of the painted ground and of lights."""

    asphalt: tuple[float, float, float] = (0.075, 0.075, 0.08)
    asphalt_patch: float = 0.35  # relative brightness variation of repaired patches and wear
    marking: tuple[float, float, float] = (0.62, 0.62, 0.6)
    kerb: tuple[float, float, float] = (0.33, 0.32, 0.3)
    paving: tuple[float, float, float] = (0.27, 0.25, 0.23)
    paving_tile: float = 0.4  # m, sidewalk tile size
    grass: tuple[float, float, float] = (0.07, 0.13, 0.035)
    dry_grass: tuple[float, float, float] = (0.16, 0.14, 0.07)
    refl_asphalt: float = 0.08
    refl_marking: float = 0.55
    refl_kerb: float = 0.3
    refl_paving: float = 0.25
    refl_grass: float = 0.3
    window_light: tuple[float, float, float] = (1.0, 0.72, 0.42)
    window_light_level: tuple[float, float] = (0.08, 0.3)  # emitted radiance of a lit window
    lamp_light: tuple[float, float, float] = (1.0, 0.8, 0.55)  # sodium-ish street lighting (glow and light cast)
    lamp_level: float = 3.0
    headlamp_level: float = 2.5
    taillamp: tuple[float, float, float] = (1.0, 0.04, 0.02)
    taillamp_level: float = 1.2
    traffic_colors: tuple[tuple[float, float, float], ...] = ((1.0, 0.08, 0.05), (0.1, 1.0, 0.35), (1.0, 0.6, 0.05))
    traffic_level: float = 2.0


PALETTE = Palette()


class FacadePattern(IntEnum):
    PLASTER = 0
    BRICK = 1
    PANELS = 2
    CURTAIN = 3  # glass curtain wall (office towers)


@dataclass
class FacadeStyles:
    """One row per building: how its walls are patterned (indexed by the triangles' ``style``)."""

    pattern: np.ndarray  # (B,) FacadePattern
    floors: np.ndarray  # (B,) storeys with windows
    floor_height: np.ndarray  # (B,) m
    window_spacing: np.ndarray  # (B,) m, window column pitch
    window_width: np.ndarray  # (B,) fraction of the pitch
    window_height: np.ndarray  # (B,) fraction of the floor height
    sill: np.ndarray  # (B,) fraction of the floor height below the window
    shopfront: np.ndarray  # (B,) bool, ground floor of shop windows
    glass: np.ndarray  # (B, 3) glass colour
    frame: np.ndarray  # (B, 3) window frame colour
    seed: np.ndarray  # (B,) per-building hash seed (which windows are lit)


@dataclass
class SurfaceSample:
    """Shader output for N hits."""

    label: np.ndarray  # (N,) uint8 semantic class
    albedo: np.ndarray  # (N, 3) float32 linear RGB
    emission: np.ndarray  # (N, 3) float32
    gloss: np.ndarray  # (N,) float32
    reflectivity: np.ndarray  # (N,) float32 near-infrared reflectivity
    retroreflective: np.ndarray  # (N,) bool
    lidar_pass: np.ndarray  # (N,) float32


@dataclass
class HitAttributes:
    """What the shaders read at N hits: world position, the normal facing the ray, and triangle attributes."""

    p: np.ndarray  # (N, 3) float32
    n: np.ndarray  # (N, 3) float32
    kind: np.ndarray
    label: np.ndarray
    albedo: np.ndarray
    style: np.ndarray
    u0: np.ndarray


class SurfaceShader:
    """Evaluates materials for a town (its roads, facade styles and texture seed) under one condition."""

    def __init__(self, roads: RoadNetwork, facades: FacadeStyles, facade_cfg: FacadeConfig, seed: int,
                 palette: Palette = PALETTE, terrain=None):
        self.roads, self.facades, self.fc, self.seed, self.pal = roads, facades, facade_cfg, seed, palette
        self.terrain = terrain  # gspr.sim.terrain.Terrain: facades count floors from the ground they stand on
        self.noise = NoiseField(seed)

    def __call__(self, h: HitAttributes, cond: ConditionConfig) -> SurfaceSample:
        n = h.p.shape[0]
        kind = h.kind.astype(np.int64)
        out = SurfaceSample(
            label=h.label.copy(),
            albedo=h.albedo.copy(),
            emission=np.zeros((n, 3), np.float32),
            gloss=_GLOSS[kind].copy(),
            reflectivity=_REFL[kind].copy(),
            retroreflective=_RETRO[kind].copy(),
            lidar_pass=_PASS[kind].copy(),
        )
        for k, fn in (
            (MaterialKind.GROUND, self._ground),
            (MaterialKind.FACADE, self._facade),
            (MaterialKind.ROOF, self._roof),
            (MaterialKind.ROOF_TILES, self._tiles),
            (MaterialKind.FOLIAGE, self._foliage),
            (MaterialKind.BARK, self._bark),
        ):
            idx = np.nonzero(kind == k)[0]
            if idx.size:
                fn(idx, h, out, cond)
        self._lights(kind, h, out, cond)
        return out

    # -------------------------------------------------------------------------------------- ground

    def _ground(self, idx: np.ndarray, h: HitAttributes, out: SurfaceSample, cond: ConditionConfig) -> None:
        pal, rc = self.pal, self.roads.cfg
        x, y = h.p[idx, 0], h.p[idx, 1]
        loc = self.roads.locate(np.stack([x, y], 1))
        road = loc.sdf < 0
        kerb = (loc.sdf >= 0) & (loc.sdf < rc.kerb_width)
        walk = (loc.sdf >= rc.kerb_width) & (loc.sdf < rc.sidewalk_width)
        grass = loc.sdf >= rc.sidewalk_width
        if self.roads.has_boulevards:  # median islands: grass inside a kerb rim, no paint
            island = self.roads.median_mask(loc)
            rim = island & (np.abs(loc.v) > self.roads.median[np.maximum(loc.edge, 0)] / 2 - rc.kerb_width)
            road &= ~island
            kerb |= rim
            grass |= island & ~rim
            marking = road & self._boulevard_markings(loc, rc)
        else:
            marking = road & self._markings(loc, rc)

        label = np.full(idx.size, Label.TERRAIN, np.uint8)
        label[road] = Label.ROAD
        label[kerb | walk] = Label.SIDEWALK
        s = self.seed
        wear = self.noise.fbm(x * 0.35, y * 0.35, 2, channel=1)
        grain = self.noise.value(x * 6.0, y * 6.0, channel=2)
        col = np.empty((idx.size, 3), np.float32)
        refl = np.empty(idx.size, np.float32)
        asphalt = np.asarray(pal.asphalt, np.float32) * (1 + pal.asphalt_patch * (wear - 0.5) * 2 + 0.15 * (grain - 0.5))[:, None]
        col[:] = asphalt
        refl[:] = pal.refl_asphalt
        col[marking] = np.asarray(pal.marking, np.float32) * (0.85 + 0.3 * grain[marking, None])
        refl[marking] = pal.refl_marking
        col[kerb] = pal.kerb
        refl[kerb] = pal.refl_kerb
        if walk.any():
            tu = np.floor(loc.u[walk] / pal.paving_tile)
            tv = np.floor(loc.v[walk] / pal.paving_tile)
            tile = hash_unit(s + 3, tu, tv, loc.edge[walk])
            joint = (np.minimum(np.mod(loc.u[walk], pal.paving_tile), np.mod(loc.v[walk], pal.paving_tile)) < 0.025)
            shade = (0.85 + 0.3 * tile) * np.where(joint, 0.7, 1.0) * (0.9 + 0.2 * wear[walk])
            col[walk] = np.asarray(pal.paving, np.float32) * shade[:, None].astype(np.float32)
            refl[walk] = pal.refl_paving
        if grass.any():
            g = self.noise.fbm(x[grass] * 0.25, y[grass] * 0.25, 2, channel=4)[:, None]
            col[grass] = (np.asarray(pal.grass) * (1 - g) + np.asarray(pal.dry_grass) * g) * (0.8 + 0.4 * grain[grass, None])
            refl[grass] = pal.refl_grass
        if cond.wet > 0:
            paved = ~grass
            col[paved] *= np.float32(1 - 0.45 * cond.wet)
            out.gloss[idx[paved]] = 0.35 * cond.wet
        out.label[idx] = label
        out.albedo[idx] = col
        out.reflectivity[idx] = refl

    def _markings(self, loc, rc: RoadConfig) -> np.ndarray:
        """Painted lines: dashed centre line, lane edge lines, stop lines and zebra crossings at junctions."""
        e = np.maximum(loc.edge, 0)
        u, v = loc.u, loc.v
        length = self.roads.length[e]
        half = self.roads.half_width[e]
        c0, c1 = self.roads.clearance[e, 0], self.roads.clearance[e, 1]
        # distance into the segment from the nearer end, and that end's junction radius
        from_a = u < length / 2
        end_u = np.where(from_a, u, length - u)
        end_c = np.where(from_a, c0, c1)
        deg = self.roads.degree[np.where(from_a, self.roads.edges[e, 0], self.roads.edges[e, 1])]
        junction = deg >= 3
        inner = end_u > end_c + rc.sidewalk_width
        w = rc.line_width
        period = rc.dash_length + rc.dash_gap
        centre = (np.abs(v) < w / 2) & (np.mod(u, period) < rc.dash_length) & inner
        lane_edge = (np.abs(np.abs(v) - rc.lane_width) < w / 2) & inner & self.roads.parking[e]
        zebra_band = junction & (end_u > end_c + 0.4) & (end_u < end_c + rc.sidewalk_width - 0.4)
        zebra = zebra_band & (np.mod(v + half, 2 * rc.crosswalk_stripe) < rc.crosswalk_stripe) & (np.abs(v) < half - 0.3)
        # stop line across the incoming lane (right of travel toward the junction)
        incoming = np.where(from_a, v > 0, v < 0)
        stop_u = end_c + rc.sidewalk_width + 0.3
        stop = junction & incoming & (np.abs(end_u - stop_u - rc.stop_line_width / 2) < rc.stop_line_width / 2) & (
            np.abs(v) < rc.lane_width)
        return centre | lane_edge | zebra | stop

    def _boulevard_markings(self, loc, rc: RoadConfig) -> np.ndarray:
        """Painted lines of a town with multi-lane roads: a centre line where there is no median, dashed lines
        between lanes, parking-strip edges, zebra crossings and stop lines across the incoming lanes."""
        roads = self.roads
        e = np.maximum(loc.edge, 0)
        u, v, av = loc.u, loc.v, np.abs(loc.v)
        length, half, m2 = roads.length[e], roads.half_width[e], roads.median[e] / 2
        lw, lanes = roads.lane_w[e], roads.lanes[e]
        from_a = u < length / 2
        end_u = np.where(from_a, u, length - u)
        end_c = np.where(from_a, roads.clearance[e, 0], roads.clearance[e, 1])
        junction = roads.degree[np.where(from_a, roads.edges[e, 0], roads.edges[e, 1])] >= 3
        inner = end_u > end_c + rc.sidewalk_width
        w = rc.line_width
        dashed = np.mod(u, rc.dash_length + rc.dash_gap) < rc.dash_length
        centre = (m2 == 0) & (av < w / 2) & dashed & inner
        k = np.round((av - m2) / lw)  # nearest lane boundary counted from the median
        divider = (k >= 1) & (k < lanes) & (np.abs(av - m2 - k * lw) < w / 2) & dashed & inner
        carriage = m2 + lanes * lw  # outer edge of the driving lanes
        lane_edge = (np.abs(av - carriage) < w / 2) & inner & roads.parking[e]
        zebra_band = junction & (end_u > end_c + 0.4) & (end_u < end_c + rc.sidewalk_width - 0.4)
        zebra = zebra_band & (np.mod(v + half, 2 * rc.crosswalk_stripe) < rc.crosswalk_stripe) & (av < half - 0.3)
        incoming = np.where(from_a, v > 0, v < 0)
        stop_u = end_c + rc.sidewalk_width + 0.3
        stop = junction & incoming & (np.abs(end_u - stop_u - rc.stop_line_width / 2) < rc.stop_line_width / 2) & (
            av < carriage) & (av >= m2)
        return centre | divider | lane_edge | zebra | stop

    # -------------------------------------------------------------------------------------- buildings

    def _facade(self, idx: np.ndarray, h: HitAttributes, out: SurfaceSample, cond: ConditionConfig) -> None:
        f, s = self.facades, h.style[idx]
        p, nrm = h.p[idx], h.n[idx]
        nh = np.hypot(nrm[:, 0], nrm[:, 1]) + 1e-6
        tx, ty = -nrm[:, 1] / nh, nrm[:, 0] / nh
        u = p[:, 0] * tx + p[:, 1] * ty - h.u0[idx]
        z = p[:, 2] if self.terrain is None else p[:, 2] - self.terrain.height(p[:, :2]).astype(np.float32)
        fh, sp = f.floor_height[s], f.window_spacing[s]
        floor = np.floor(z / fh)
        fz = z / fh - floor
        col_i = np.floor(u / sp)
        fu = u / sp - col_i
        pattern = f.pattern[s]
        seed = f.seed[s]
        base = h.albedo[idx].copy()
        mod = np.ones(idx.size, np.float32)
        plaster = pattern == FacadePattern.PLASTER
        mod[plaster] = 0.85 + 0.3 * self.noise.fbm(u[plaster] * 0.6, z[plaster] * 0.6, 2, channel=11)
        brick = pattern == FacadePattern.BRICK
        if brick.any():
            brick_len, course = self.fc.brick
            row = np.floor(z[brick] / course)
            bu = u[brick] / brick_len + 0.5 * np.mod(row, 2)  # courses offset by half a brick
            mod[brick] = 0.7 + 0.55 * hash_unit(self.seed + 12, np.floor(bu), row, seed[brick])
        panels = pattern == FacadePattern.PANELS
        if panels.any():
            pu = u[panels] / self.fc.panel_width
            seam = (np.mod(pu, 1.0) < 0.03) | (fz[panels] < 0.02)
            mod[panels] = (0.85 + 0.3 * hash_unit(self.seed + 13, np.floor(pu), floor[panels], seed[panels])) * np.where(seam, 0.6, 1.0)
        base *= mod[:, None]

        ww, wh, sill = f.window_width[s], f.window_height[s], f.sill[s]
        curtain = pattern == FacadePattern.CURTAIN
        ww = np.where(curtain, 0.92, ww)
        wh = np.where(curtain, 0.86, wh)
        sill = np.where(curtain, 0.07, sill)
        shop = f.shopfront[s] & (floor == 0)
        ww = np.where(shop, 0.88, ww)
        wh = np.where(shop, 0.78, wh)
        sill = np.where(shop, 0.04, sill)
        storey = (floor >= 0) & (floor < f.floors[s])
        du = np.abs(fu - 0.5) * sp  # m from the window column's centre
        dz = fz * fh - (sill + wh / 2) * fh  # m from the window's centre height
        half_w, half_h = ww * sp / 2, wh * fh / 2
        window = storey & (np.abs(du) < half_w) & (np.abs(dz) < half_h)
        fw = self.fc.frame_width
        frame = storey & ~window & (np.abs(du) < half_w + fw) & (np.abs(dz) < half_h + fw)
        base[frame] = f.frame[s[frame]]
        wi = np.nonzero(window)[0]
        cell = hash_unit(self.seed + 14, col_i[wi], floor[wi], seed[wi], np.round(h.u0[idx[wi]] * 8))
        base[wi] = f.glass[s[wi]] * (0.7 + 0.6 * cell)[:, None]
        out.albedo[idx] = base
        g = out.gloss[idx]
        g[wi] = 0.55
        out.gloss[idx] = g
        r = out.reflectivity[idx]
        r[wi] = 0.08
        out.reflectivity[idx] = r
        lp = out.lidar_pass[idx]
        lp[wi] = 0.5
        out.lidar_pass[idx] = lp
        if cond.window_light_fraction > 0 and wi.size:
            lit_hash = hash_unit(self.seed + 15, col_i[wi], floor[wi], seed[wi], np.round(h.u0[idx[wi]] * 8))
            lit = lit_hash < cond.window_light_fraction
            lo, hi = self.pal.window_light_level
            level = lo + (hi - lo) * cell[lit]
            em = np.zeros((idx.size, 3), np.float32)
            em[wi[lit]] = np.asarray(self.pal.window_light, np.float32) * level[:, None]
            out.emission[idx] = em

    def _roof(self, idx, h, out, cond) -> None:
        p = h.p[idx]
        out.albedo[idx] *= (0.75 + 0.5 * self.noise.value(p[:, 0] * 2.0, p[:, 1] * 2.0, channel=21))[:, None]

    def _tiles(self, idx, h, out, cond) -> None:
        p = h.p[idx]
        width, course = self.fc.roof_tile
        row = np.floor(p[:, 2] / course)
        along = np.floor((p[:, 0] + p[:, 1]) / width + 0.5 * np.mod(row, 2))
        shade = 0.75 + 0.35 * hash_unit(self.seed + 22, row, along) - 0.2 * (np.mod(p[:, 2], course) < 0.04)
        out.albedo[idx] *= shade[:, None].astype(np.float32)

    # -------------------------------------------------------------------------------------- vegetation

    def _foliage(self, idx, h, out, cond) -> None:
        p = h.p[idx]
        leaf = self.noise.value((p[:, 0] + p[:, 2]) * 3.0, (p[:, 1] - p[:, 2]) * 3.0, channel=31)
        clump = self.noise.value((p[:, 0] - p[:, 2]) * 0.8, (p[:, 1] + p[:, 2]) * 0.8, channel=32)
        out.albedo[idx] *= (0.45 + 0.6 * leaf + 0.35 * clump)[:, None]

    def _bark(self, idx, h, out, cond) -> None:
        p = h.p[idx]
        out.albedo[idx] *= (0.7 + 0.6 * self.noise.value((p[:, 0] + p[:, 1]) * 8.0, p[:, 2] * 1.5, channel=33))[:, None]

    # -------------------------------------------------------------------------------------- lights

    def _lights(self, kind: np.ndarray, h: HitAttributes, out: SurfaceSample, cond: ConditionConfig) -> None:
        pal = self.pal
        if cond.street_lamps > 0:
            m = kind == MaterialKind.STREET_LAMP
            out.emission[m] = np.asarray(pal.lamp_light, np.float32) * pal.lamp_level
        if cond.vehicle_lights:
            on = h.style == 1  # set on moving vehicles
            m = (kind == MaterialKind.HEADLAMP) & on
            out.emission[m] = pal.headlamp_level
            m = (kind == MaterialKind.TAILLAMP) & on
            out.emission[m] = np.asarray(pal.taillamp, np.float32) * pal.taillamp_level
        m = kind == MaterialKind.TRAFFIC_LIGHT
        if m.any():
            colors = np.asarray(pal.traffic_colors, np.float32)
            out.emission[m] = colors[h.style[m] % len(colors)] * pal.traffic_level
