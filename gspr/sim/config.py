"""Every constant of the simulator, grouped by what it configures.

Real-world references are given where a value imitates one: the nuScenes rig (six cameras, a Velodyne HDL-32E on
the roof, key frames at 2 Hz) and ordinary urban street geometry. ``SimConfig.validate()`` rejects bad values with
a :class:`SimConfigError` naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

import numpy as np

RGB = tuple[float, float, float]


class SimConfigError(ValueError):
    """A simulator setting is out of range; ``field`` is its dotted path (``rig.width``)."""

    def __init__(self, field_path: str, message: str):
        super().__init__(f"{field_path}: {message}")
        self.field = field_path
        self.message = message


def _require(ok: bool, path: str, message: str) -> None:
    if not ok:
        raise SimConfigError(path, message)


def _range(lo_hi: tuple[float, float], path: str, lo: float | None = None) -> None:
    _require(len(lo_hi) == 2 and lo_hi[0] <= lo_hi[1], path, f"must be a (min, max) pair with min <= max, got {lo_hi}")
    if lo is not None:
        _require(lo_hi[0] >= lo, path, f"must be >= {lo}, got {lo_hi}")


# ------------------------------------------------------------------------------------------------- town


@dataclass(frozen=True)
class RoadConfig:
    lane_width: float = 3.5  # m, a standard urban lane
    parking_width: float = 2.3  # m, parallel-parking strip on roads that have one
    shoulder_width: float = 0.5  # m, asphalt between lane and kerb on roads without parking
    parking_road_fraction: float = 0.6  # share of roads with parking strips on both sides
    parking_slot: float = 6.5  # m, length of one parallel-parking slot
    sidewalk_width: float = 3.0  # m
    kerb_width: float = 0.2  # m, the kerbstone band at the road edge
    junction_fillet: float = 1.0  # m, smooth-min radius that rounds kerbs at junction corners
    dash_length: float = 3.0  # m, centre-line dash
    dash_gap: float = 6.0  # m, centre-line gap
    line_width: float = 0.15  # m, painted lines
    crosswalk_stripe: float = 0.5  # m, zebra stripe width (and gap)
    stop_line_width: float = 0.4  # m
    # streets like the real ones (all off by default, so existing seeds build the same town)
    kerb_height: float = 0.0  # m the sidewalk stands above the carriageway (real kerbs 0.10-0.15; 0: flat ground)
    sidewalk_ramp: float = 1.0  # m beyond the sidewalk over which the raised ground falls back to the terrain
    boulevard_fraction: float = 0.0  # share of roads with a median and several lanes each way
    boulevard_lanes: int = 2  # lanes per direction on those roads
    boulevard_lane_width: float = 3.0  # m, narrower urban lanes on multi-lane roads
    median_width: tuple[float, float] = (3.0, 4.0)  # m, a raised island between the directions (drawn per road)
    road_crown: float = 0.0  # cross-fall of the carriageway toward its kerbs (real roads 0.02-0.025; 0: flat across)
    slope_grade: float = 0.0  # steepest grade of the gently rolling terrain (0.04 = 4 %; 0: flat town)
    slope_wavelength: tuple[float, float] = (250.0, 600.0)  # m, wavelengths of the terrain's undulations

    def validate(self, path: str = "town.roads") -> None:
        _require(0 <= self.kerb_height <= 0.3, f"{path}.kerb_height", "must be in [0, 0.3] m")
        _require(self.sidewalk_ramp > 0, f"{path}.sidewalk_ramp", "must be > 0")
        _require(0 <= self.boulevard_fraction <= 1, f"{path}.boulevard_fraction", "must be in [0, 1]")
        _require(1 <= self.boulevard_lanes <= 4, f"{path}.boulevard_lanes", "must be in [1, 4]")
        _require(2.5 <= self.boulevard_lane_width <= 4.0, f"{path}.boulevard_lane_width", "must be in [2.5, 4] m")
        _range(self.median_width, f"{path}.median_width", lo=0.5)
        _require(0 <= self.slope_grade <= 0.1, f"{path}.slope_grade", "gentle slopes only: must be in [0, 0.1]")
        _require(0 <= self.road_crown <= 0.05, f"{path}.road_crown", "must be in [0, 0.05]")
        _range(self.slope_wavelength, f"{path}.slope_wavelength", lo=50.0)


@dataclass(frozen=True)
class FacadeConfig:
    """How building walls are patterned; each building draws its own values from these ranges."""

    window_spacing: tuple[float, float] = (2.2, 3.6)  # m between window columns
    window_width: tuple[float, float] = (0.35, 0.65)  # fraction of the column pitch
    window_height: tuple[float, float] = (0.4, 0.58)  # fraction of the floor height
    sill: tuple[float, float] = (0.25, 0.35)  # fraction of the floor height below a window
    frame_width: float = 0.07  # m, window frame band
    shopfront: tuple[float, float] = (0.25, 0.65)  # chance of a shop ground floor at the edge / centre of town
    highrise_floors: int = 7  # from this many floors a building is an office block (curtain walls, panels)
    highrise_patterns: tuple[float, float, float] = (0.45, 0.35, 0.2)  # curtain wall, panels, plaster
    lowrise_patterns: tuple[float, float, float] = (0.5, 0.3, 0.2)  # plaster, brick, panels
    colour_jitter: float = 0.15  # relative brightness spread of a building's wall colour
    brick: tuple[float, float] = (0.23, 0.075)  # m, brick length and course height
    panel_width: float = 1.5  # m, concrete panels
    roof_tile: tuple[float, float] = (0.25, 0.3)  # m, tile width and course height

    def validate(self, path: str) -> None:
        for name in ("window_spacing", "window_width", "window_height", "sill", "shopfront"):
            _range(getattr(self, name), f"{path}.{name}", lo=0.0)
        _require(self.window_height[1] + self.sill[1] < 1.0, f"{path}.window_height", "window and sill exceed a floor")
        for name in ("highrise_patterns", "lowrise_patterns"):
            _require(abs(sum(getattr(self, name)) - 1.0) < 1e-6, f"{path}.{name}", "probabilities must sum to 1")


@dataclass(frozen=True)
class TownConfig:
    nodes_x: int = 5  # junction grid columns
    nodes_y: int = 5  # junction grid rows
    block_length: tuple[float, float] = (70.0, 110.0)  # m, spacing between junction columns / rows
    node_jitter: float = 10.0  # m, random displacement of each junction (streets are not a perfect grid)
    edge_removal: float = 0.18  # fraction of grid edges removed (every junction keeps degree >= 2: loops remain)
    roads: RoadConfig = field(default_factory=RoadConfig)
    ground_extent: float = 2000.0  # m, half-size of the ground plane (reaches the horizon)
    # buildings, placed in lots along both sides of every road
    setback: tuple[float, float] = (0.3, 4.0)  # m, from the sidewalk's outer edge
    frontage: tuple[float, float] = (8.0, 28.0)  # m, lot width along the road
    depth: tuple[float, float] = (9.0, 22.0)  # m
    lot_gap: tuple[float, float] = (0.0, 7.0)  # m between neighbouring buildings
    terraced_fraction: float = 0.35  # share of lots that touch their neighbour (gap 0)
    vacant_fraction: float = 0.08  # share of lots left empty (grass)
    corner_gap: tuple[float, float] = (0.5, 3.0)  # m between a junction's sidewalk corner and the first lot
    floors: tuple[int, int] = (1, 12)  # storeys; drawn with a bias toward low-rise
    floor_skew: tuple[float, float] = (2.6, 0.8)  # exponent on a uniform draw of floors at the edge / the centre
    floor_height: tuple[float, float] = (2.9, 3.8)  # m
    parapet: float = 0.4  # m of wall above the top floor
    wing_fraction: float = 0.35  # share of buildings with an L-shaped rear wing
    wing_length: tuple[float, float] = (0.3, 0.55)  # fraction of the frontage
    wing_depth: tuple[float, float] = (5.0, 12.0)  # m
    gabled_fraction: float = 0.5  # share of buildings of <= 3 floors with a gabled roof
    ridge_height: tuple[float, float] = (1.8, 4.0)  # m, gable rise above the eaves
    facade: FacadeConfig = field(default_factory=FacadeConfig)
    # street furniture
    tree_spacing: tuple[float, float] = (9.0, 16.0)  # m along tree-lined sidewalks
    tree_lined_fraction: float = 0.55  # share of road sides with street trees
    tree_kerb_offset: float = 0.8  # m, street trees stand this far inside the sidewalk's outer edge
    yard_trees_per_lot: float = 0.7  # mean number of trees behind/between buildings per lot
    trunk_height: tuple[float, float] = (1.8, 3.2)  # m
    trunk_radius: tuple[float, float] = (0.12, 0.25)  # m
    crown_radius: tuple[float, float] = (1.4, 3.2)  # m
    crown_stretch: tuple[float, float] = (0.8, 1.3)  # vertical / horizontal crown radius
    crown_lumpiness: float = 0.35  # relative jitter of the crown's surface
    pole_clearance: float = 2.5  # m between a tree and any pole
    lamp_spacing: tuple[float, float] = (24.0, 34.0)  # m between street lamps on one road side
    lamp_height: float = 7.0  # m
    lamp_reach: float = 1.7  # m, the lamp arm reaches this far from the pole over the road
    sign_probability: float = 0.7  # chance of a traffic sign on each junction approach
    sign_height: tuple[float, float] = (2.1, 2.6)  # m, bottom of the sign plate
    furniture_kerb_offset: float = 0.5  # m behind the kerb for lamp posts, signs and traffic lights
    traffic_light_min_degree: int = 4  # junctions with at least this many roads get traffic lights

    def validate(self, path: str = "town") -> None:
        _require(self.nodes_x >= 2 and self.nodes_y >= 2, f"{path}.nodes_x", "town needs at least a 2 x 2 junction grid")
        _range(self.block_length, f"{path}.block_length", lo=30.0)
        _require(0 <= self.node_jitter < self.block_length[0] / 3, f"{path}.node_jitter", "must be in [0, block/3)")
        _require(0 <= self.edge_removal < 1, f"{path}.edge_removal", "must be in [0, 1)")
        for name in ("setback", "frontage", "depth", "lot_gap", "floor_height", "trunk_height", "crown_radius"):
            _range(getattr(self, name), f"{path}.{name}", lo=0.0)
        _range(self.floors, f"{path}.floors", lo=1)
        _range(self.tree_spacing, f"{path}.tree_spacing", lo=1.0)
        _range(self.lamp_spacing, f"{path}.lamp_spacing", lo=1.0)
        self.roads.validate(f"{path}.roads")
        self.facade.validate(f"{path}.facade")


# ------------------------------------------------------------------------------------------------- sensors


@dataclass(frozen=True)
class CameraSpec:
    """One camera as calibrated at the nuScenes resolution; the rig rescales K to the configured size.

    Pose: optical centre in the ego frame and the heading of the optical axis (deg, counter-clockwise from ego +x).
    Values are the nuScenes CAM_* layout rounded (cm, 0.1 deg), read from the calibration's cam2ego/cam2img.
    """

    name: str
    fx: float  # px at 1600 x 900
    cx: float
    cy: float
    position: tuple[float, float, float]
    yaw_deg: float
    pitch_deg: float = 0.0  # positive looks down


NUSCENES_CAMERAS: tuple[CameraSpec, ...] = (
    CameraSpec("CAM_FRONT", 1266.4, 816.3, 491.5, (1.70, 0.02, 1.51), 0.3),
    CameraSpec("CAM_FRONT_RIGHT", 1260.8, 808.0, 495.3, (1.55, -0.49, 1.50), -56.4),
    CameraSpec("CAM_FRONT_LEFT", 1272.6, 826.6, 479.8, (1.52, 0.49, 1.51), 55.2),
    CameraSpec("CAM_BACK", 809.2, 829.2, 481.8, (0.03, 0.00, 1.58), 179.9),
    CameraSpec("CAM_BACK_LEFT", 1256.7, 792.1, 492.8, (1.04, 0.48, 1.59), 108.6),
    CameraSpec("CAM_BACK_RIGHT", 1259.5, 807.3, 501.2, (1.01, -0.48, 1.56), -110.8),
)


@dataclass(frozen=True)
class RigConfig:
    cameras: tuple[CameraSpec, ...] = NUSCENES_CAMERAS
    calib_width: int = 1600  # resolution the CameraSpec intrinsics refer to (nuScenes)
    calib_height: int = 900
    width: int = 320  # rendered resolution (1/5 of nuScenes keeps the aspect)
    height: int = 180
    image_encoding: str = "jpeg"  # how frames store images: "jpeg" (like nuScenes), "png" or "raw"
    jpeg_quality: int = 95

    def validate(self, path: str = "rig") -> None:
        _require(len(self.cameras) >= 1, f"{path}.cameras", "needs at least one camera")
        names = [c.name for c in self.cameras]
        _require(len(set(names)) == len(names), f"{path}.cameras", f"camera names must be unique, got {names}")
        _require(16 <= self.width <= 4096, f"{path}.width", f"must be in [16, 4096], got {self.width}")
        _require(9 <= self.height <= 4096, f"{path}.height", f"must be in [9, 4096], got {self.height}")
        _require(self.image_encoding in ("jpeg", "png", "raw"), f"{path}.image_encoding", "must be jpeg, png or raw")
        _require(1 <= self.jpeg_quality <= 100, f"{path}.jpeg_quality", "must be in [1, 100]")


@dataclass(frozen=True)
class LidarConfig:
    """A spinning multi-beam LiDAR; the defaults are the HDL-32E on nuScenes' roof (LIDAR_TOP).

    The beam table is ``elevations_deg`` when given (real units space their lasers unevenly), else ``beams`` angles
    evenly from ``elevation_min_deg`` to ``elevation_max_deg``. The mounting is a position in the ego frame (origin
    on the road below the vehicle), a yaw of the sensor's x axis and a pitch/roll of the sensor on the vehicle.
    """

    name: str = "hdl32e"
    beams: int = 32
    elevation_max_deg: float = 10.67  # HDL-32E: +10.67 .. -30.67 deg, 1.33 deg apart
    elevation_min_deg: float = -30.67
    elevations_deg: tuple[float, ...] = ()  # explicit beam table, lowest first (overrides the even spacing)
    azimuth_steps: int = 1084  # firings per revolution per beam (nuScenes sweeps hold 1084 per ring)
    position: tuple[float, float, float] = (0.94, 0.0, 1.84)  # m in the ego frame (nuScenes LIDAR_TOP)
    yaw_deg: float = -90.0  # LiDAR +x points to ego -y, as on nuScenes
    pitch_deg: float = 0.0  # positive tilts the sensor nose-down (its up axis toward ego +x)
    roll_deg: float = 0.0  # positive tilts its up axis toward ego -y
    rotation_hz: float = 0.0  # spin rate: > 0 skews a sweep by the ego's motion while it turns (0: all at once)
    min_range: float = 1.0  # m, closer returns are discarded
    max_range: float = 70.0  # m, HDL-32E reach for a bright target
    reference_reflectivity: float = 0.8  # a target this bright at normal incidence is seen out to max_range
    incidence_exponent: float = 0.25  # softened Lambert term in the detection budget (grazing asphalt ~ 20 m)
    edge_softness: float = 0.06  # relative width of the detection fall-off around a target's reach
    range_noise_std: float = 0.01  # m, 1 sigma (HDL-32E: < 2 cm accuracy)
    dropout: float = 0.02  # chance that any return is lost
    ring_dropout: float = 0.0  # chance that a whole ring returns nothing in a sweep (a laser misfiring)
    dead_rings: tuple[int, ...] = ()  # rings that never return (a degraded unit)
    beam_gain_std: float = 0.0  # spread of the lasers' power: each ring's reach is scaled by exp(N(0, std))
    #: the ego's roof under the sensor as an ellipse, (centre x, centre y, semi-axis x, semi-axis y, top z) in m in
    #: the ego frame: beams that pass through it return nothing (on nuScenes the lowest rings see the roof over
    #: front and back, the sides stay open). None: no body.
    ego_roof: tuple[float, float, float, float, float] | None = None
    intensity_scale: float = 100.0  # diffuse targets: intensity = reflectivity in percent (Velodyne's 0..100 scale)
    intensity_exponent: float = 1.0  # intensity = offset + scale * rho ** exponent (< 1 compresses, as KITTI's)
    intensity_offset: float = 0.0
    retro_intensity: tuple[float, float] = (101.0, 255.0)  # retroreflectors use the upper range, as on Velodyne
    intensity_noise_std: float = 2.0  # intensity units
    intensity_max: float = 255.0  # upper end of the intensity scale (nuScenes 0..255, KITTI 0..1)
    intensity_step: float = 1.0  # intensities are rounded to this (nuScenes integers, KITTI two decimals)

    def elevations(self) -> tuple[float, ...]:
        """The beam table (deg, lowest first)."""
        if self.elevations_deg:
            return tuple(float(a) for a in self.elevations_deg)
        return tuple(float(a) for a in np.linspace(self.elevation_min_deg, self.elevation_max_deg, self.beams))

    def validate(self, path: str = "lidar") -> None:
        _require(self.beams >= 1, f"{path}.beams", "must be >= 1")
        _require(self.azimuth_steps >= 8, f"{path}.azimuth_steps", "must be >= 8")
        _require(self.elevation_min_deg < self.elevation_max_deg, f"{path}.elevation_min_deg", "must be < max")
        if self.elevations_deg:
            e = self.elevations_deg
            _require(len(e) == self.beams, f"{path}.elevations_deg", f"needs {self.beams} angles (beams), got {len(e)}")
            _require(all(a < b for a, b in zip(e[:-1], e[1:])), f"{path}.elevations_deg",
                     "must rise strictly, lowest first")
            _require(-90 < e[0] and e[-1] < 90, f"{path}.elevations_deg", "angles must lie in (-90, 90) deg")
        _require(0 < self.min_range < self.max_range, f"{path}.min_range", "need 0 < min_range < max_range")
        _require(self.range_noise_std >= 0, f"{path}.range_noise_std", "must be >= 0")
        _require(0 <= self.dropout < 1, f"{path}.dropout", "must be in [0, 1)")
        _require(0 <= self.ring_dropout < 1, f"{path}.ring_dropout", "must be in [0, 1)")
        _require(all(0 <= r < self.beams for r in self.dead_rings), f"{path}.dead_rings",
                 f"rings are 0..{self.beams - 1}")
        _require(self.beam_gain_std >= 0, f"{path}.beam_gain_std", "must be >= 0")
        _require(0 <= self.rotation_hz <= 50, f"{path}.rotation_hz", "must be in [0, 50] Hz")
        _require(self.edge_softness > 0, f"{path}.edge_softness", "must be > 0")
        _require(0 < self.position[2] <= 4.0, f"{path}.position", "mounting height must be in (0, 4] m above the road")
        _require(abs(self.pitch_deg) <= 15 and abs(self.roll_deg) <= 15, f"{path}.pitch_deg", "tilts beyond 15 deg")
        _require(self.intensity_max > 0 and self.intensity_step > 0, f"{path}.intensity_max",
                 "scale and step must be > 0")
        _require(self.intensity_exponent > 0, f"{path}.intensity_exponent", "must be > 0")
        if self.ego_roof is not None:
            _, _, ax, ay, top = self.ego_roof
            _require(ax > 0 and ay > 0 and 0 < top < self.position[2], f"{path}.ego_roof",
                     "needs positive semi-axes and a top between the road and the sensor")


def _hdl64e_elevations() -> tuple[float, ...]:
    """HDL-64E S2 nominal table: the upper block's 32 lasers 1/3 deg apart from +2.0 to -8.33 deg, the lower
    block's 32 about 1/2 deg apart from -8.83 to -24.8 deg (26.8 deg field of view)."""
    upper = [2.0 - k * (10.33 / 31) for k in range(32)]
    lower = [-8.83 - k * ((24.8 - 8.83) / 31) for k in range(32)]
    return tuple(round(a, 3) for a in sorted(upper + lower))


#: the LiDAR units a traversal can be driven with (``TraversalConfig.lidar_models``). Mountings and intensity
#: scales follow the public datasets: nuScenes LIDAR_TOP (HDL-32E 1.84 m up, tilted 1.4 deg nose-down and 0.3 deg
#: in roll as its calibration says, intensities 0..255), the KITTI Velodyne (HDL-64E 1.73 m up, reflectance 0..1,
#: x forward) and a 128-beam roof unit like an Ouster OS1-128 (45 deg field of view, even spacing, 1024 columns).
#: "hdl32e" is the simulator's original model (``LidarConfig()``), kept so existing seeds render as before.
LIDAR_MODELS: dict[str, LidarConfig] = {
    m.name: m
    for m in (
        LidarConfig(),
        LidarConfig(name="nuscenes", yaw_deg=-89.88, pitch_deg=1.39, roll_deg=0.34, rotation_hz=20.0, max_range=90.0,
                    ring_dropout=0.002, beam_gain_std=0.08, ego_roof=(0.91, 0.0, 0.70, 0.46, 1.56),
                    intensity_scale=135.0),
        LidarConfig(name="kitti", beams=64, elevation_max_deg=2.0, elevation_min_deg=-24.8,
                    elevations_deg=_hdl64e_elevations(), azimuth_steps=2083, position=(0.0, 0.0, 1.73), yaw_deg=0.0,
                    rotation_hz=10.0,
                    max_range=120.0, range_noise_std=0.02, dropout=0.03, ring_dropout=0.002, beam_gain_std=0.1,
                    ego_roof=(0.0, 0.0, 0.65, 0.65, 1.45), intensity_scale=0.72, intensity_exponent=0.5,
                    intensity_offset=0.06, retro_intensity=(0.6, 0.99), intensity_noise_std=0.04, intensity_max=0.99,
                    intensity_step=0.01),
        LidarConfig(name="os128", beams=128, elevation_max_deg=22.5, elevation_min_deg=-22.5, azimuth_steps=1024,
                    position=(0.6, 0.0, 1.95), yaw_deg=0.0, rotation_hz=10.0, max_range=100.0, range_noise_std=0.015, dropout=0.03,
                    ring_dropout=0.002, beam_gain_std=0.06,
                    intensity_scale=135.0, intensity_noise_std=3.0),
    )
}


# ------------------------------------------------------------------------------------------------- conditions


@dataclass(frozen=True)
class ConditionConfig:
    """Illumination, weather and the sensors' response to them for one traversal (linear RGB radiometry)."""

    name: str
    hour: float  # local time of day, sets the frame timestamps
    sun_elevation_deg: float  # <= 0: no direct sun
    sun_azimuth_deg: float  # counter-clockwise from world +x
    sun_intensity: float
    sun_color: RGB
    ambient_intensity: float  # sky light on a horizontal surface
    ambient_color: RGB
    sky_zenith: RGB  # sky radiance looking up
    sky_horizon: RGB  # ... and at the horizon
    exposure: float = 1.0  # camera gain before tone mapping
    white_balance: RGB = (1.0, 1.0, 1.0)  # colour cast applied by the camera
    fog_density: float = 0.0  # 1/m extinction; visibility ~ 3 / density
    fog_color: RGB = (0.7, 0.72, 0.75)
    contrast: float = 1.0  # < 1 flattens the image toward its mean (haze, rain on the lens)
    rain_streaks: float = 0.0  # streaks per 1000 pixels
    wet: float = 0.0  # 0..1: darker, more reflective road
    noise_read: float = 0.004  # sensor read noise (std, linear units)
    noise_shot: float = 0.0004  # shot-noise variance per unit signal
    headlights: float = 0.0  # ego headlight intensity (0: off)
    street_lamps: float = 0.0  # street-lamp intensity (0: off)
    window_light_fraction: float = 0.0  # share of windows lit from inside
    vehicle_lights: bool = False  # moving cars show head/tail lights
    lidar_range_scale: float = 1.0  # fog/rain shorten the LiDAR's reach
    lidar_extra_dropout: float = 0.0
    lidar_clutter: float = 0.0  # fraction of beams returning from rain drops near the sensor

    def validate(self, path: str) -> None:
        _require(0 <= self.hour < 24, f"{path}.hour", "must be in [0, 24)")
        _require(-90 <= self.sun_elevation_deg <= 90, f"{path}.sun_elevation_deg", "must be in [-90, 90]")
        for name in ("sun_intensity", "ambient_intensity", "fog_density", "noise_read", "noise_shot", "headlights",
                     "street_lamps", "wet", "rain_streaks", "lidar_extra_dropout", "lidar_clutter"):
            _require(getattr(self, name) >= 0, f"{path}.{name}", "must be >= 0")
        _require(self.exposure > 0, f"{path}.exposure", "must be > 0")
        _require(0 < self.contrast <= 1, f"{path}.contrast", "must be in (0, 1]")
        _require(0 < self.lidar_range_scale <= 1, f"{path}.lidar_range_scale", "must be in (0, 1]")
        _require(0 <= self.window_light_fraction <= 1, f"{path}.window_light_fraction", "must be in [0, 1]")


CONDITIONS: dict[str, ConditionConfig] = {
    c.name: c
    for c in (
        ConditionConfig("day_clear", 11.0, 52.0, 135.0, 3.0, (1.0, 0.97, 0.9), 0.55, (0.62, 0.74, 1.0),
                        (0.25, 0.45, 0.9), (0.72, 0.82, 0.95)),
        ConditionConfig("day_overcast", 14.0, 0.0, 0.0, 0.0, (1.0, 1.0, 1.0), 1.5, (0.93, 0.95, 1.0),
                        (0.62, 0.64, 0.68), (0.8, 0.81, 0.83), exposure=0.9, white_balance=(0.97, 1.0, 1.04)),
        ConditionConfig("dusk", 19.3, 6.0, 300.0, 2.2, (1.0, 0.55, 0.25), 0.35, (0.55, 0.5, 0.75),
                        (0.2, 0.22, 0.45), (0.95, 0.55, 0.35), exposure=1.6, white_balance=(1.08, 0.98, 0.86),
                        noise_read=0.006, headlights=0.6, vehicle_lights=True, window_light_fraction=0.15),
        ConditionConfig("night", 23.0, -30.0, 0.0, 0.0, (1.0, 1.0, 1.0), 0.008, (0.5, 0.55, 0.8),
                        (0.004, 0.005, 0.011), (0.022, 0.019, 0.016), exposure=3.0, white_balance=(1.05, 1.0, 0.9),
                        noise_read=0.012, noise_shot=0.002, headlights=60.0, street_lamps=14.0,
                        window_light_fraction=0.3, vehicle_lights=True),
        ConditionConfig("fog", 8.0, 20.0, 80.0, 0.3, (1.0, 1.0, 1.0), 1.2, (0.9, 0.92, 0.95),
                        (0.72, 0.74, 0.77), (0.78, 0.79, 0.8), exposure=0.95, fog_density=0.035,
                        fog_color=(0.78, 0.79, 0.8), contrast=0.9, noise_read=0.006, headlights=0.4,
                        vehicle_lights=True, lidar_range_scale=0.75, lidar_extra_dropout=0.05),
        ConditionConfig("rain", 16.0, 0.0, 0.0, 0.0, (1.0, 1.0, 1.0), 0.9, (0.8, 0.84, 0.95),
                        (0.42, 0.45, 0.5), (0.58, 0.6, 0.64), exposure=1.3, white_balance=(0.95, 1.0, 1.06),
                        fog_density=0.006, fog_color=(0.55, 0.57, 0.6), contrast=0.82, rain_streaks=3.5, wet=0.8,
                        noise_read=0.008, headlights=0.5, vehicle_lights=True, lidar_range_scale=0.85,
                        lidar_extra_dropout=0.08, lidar_clutter=0.004),
    )
}


# ------------------------------------------------------------------------------------------------- agents


@dataclass(frozen=True)
class VehicleShape:
    """Size ranges (m) of one vehicle type, with the nuScenes category its boxes carry."""

    label: str
    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]
    wheel_radius: float


CAR = VehicleShape("vehicle.car", (3.9, 4.9), (1.72, 1.95), (1.42, 1.7), 0.32)
TRUCK = VehicleShape("vehicle.truck", (6.0, 8.5), (2.2, 2.5), (2.9, 3.5), 0.5)


@dataclass(frozen=True)
class TrafficConfig:
    moving_cars_per_km: float = 6.0  # per km of road (both directions together)
    car_speed: tuple[float, float] = (5.0, 11.0)  # m/s, urban traffic
    parked_occupancy: float = 0.45  # chance a slot holds a car in a given traversal
    pedestrians_per_km: float = 14.0
    standing_fraction: float = 0.3  # pedestrians who wait instead of walking
    walk_speed: tuple[float, float] = (0.9, 1.6)  # m/s
    person_height: tuple[float, float] = (1.55, 1.95)  # m
    car: VehicleShape = CAR
    truck: VehicleShape = TRUCK
    truck_fraction: float = 0.12  # share of vehicles that are box trucks (the rest are cars)
    parked_jitter: tuple[float, float, float] = (0.6, 0.15, 0.02)  # m along, m across, rad: how cars sit in a slot
    sidewalk_band: tuple[float, float] = (0.3, 0.7)  # where across the sidewalk pedestrians walk (fraction)
    ego_extent: tuple[float, float, float, float] = (-0.7, 3.4, -0.9, 0.9)  # m: ego body x min/max, y min/max
    keep_out: float = 1.0  # m of clearance around the ego body inside which agents are not drawn
    draw_radius: float = 90.0  # m, agents farther from the ego are left out of a frame
    min_visible_pixels: int = 4  # an agent seen by no LiDAR return needs this many pixels to get a box

    def validate(self, path: str = "traffic") -> None:
        for name in ("moving_cars_per_km", "pedestrians_per_km", "keep_out", "draw_radius"):
            _require(getattr(self, name) >= 0, f"{path}.{name}", "must be >= 0")
        _range(self.car_speed, f"{path}.car_speed", lo=0.0)
        _range(self.walk_speed, f"{path}.walk_speed", lo=0.0)
        _range(self.person_height, f"{path}.person_height", lo=0.5)
        _require(0 <= self.parked_occupancy <= 1, f"{path}.parked_occupancy", "must be in [0, 1]")
        _require(0 <= self.standing_fraction <= 1, f"{path}.standing_fraction", "must be in [0, 1]")
        _require(0 <= self.truck_fraction <= 1, f"{path}.truck_fraction", "must be in [0, 1]")


@dataclass(frozen=True)
class TraversalConfig:
    frame_interval: float = 0.5  # s between key frames (nuScenes: 2 Hz)
    speed: tuple[float, float] = (5.5, 9.5)  # m/s, a traversal's cruising speed is drawn from this
    speed_variation: float = 0.15  # relative slow sinusoidal variation of speed within a traversal
    lateral_accel: float = 2.0  # m/s^2, speed is limited in turns to keep within this
    min_speed: float = 2.5  # m/s, slowest speed through a turn
    turn_radius: float = 9.0  # m, corners of routes are rounded with this radius
    overlap: tuple[float, float] = (0.65, 0.9)  # share of a later traversal's route driven by the first one
    lead_in: tuple[float, float] = (0.25, 0.75)  # share of the non-shared drive that comes before the shared stretch
    explore_weight: float = 0.15  # first route: weight of an already driven road against a new one
    conditions: tuple[str, ...] = ("day_clear", "night", "rain", "dusk", "fog", "day_overcast")  # cycled
    reversed: tuple[bool, ...] = (False, False, True)  # cycled; the first traversal defines "forward"
    lidar_models: tuple[str, ...] = ()  # cycled names of SimConfig.lidar_models; empty: all use SimConfig.lidar
    ego_lane_weights: tuple[float, ...] = (0.6, 0.4)  # multi-lane roads: chance of keeping lane 0 (by the median), 1
    lane_offset: float = 0.45  # m, std of the lateral offset from the lane centre (clipped to 2 std)
    lane_wander: float = 0.15  # m, slow wander of the offset within a traversal
    gnss_bias_std: float = 0.6  # m, slowly varying position bias (random walk, per axis)
    gnss_bias_tau: float = 20.0  # s, correlation time of the bias
    gnss_white_std: float = 0.08  # m, per-fix position noise
    gnss_yaw_std_deg: float = 0.4  # heading noise
    gnss_z_std: float = 0.05  # m

    def validate(self, path: str = "traversal") -> None:
        _require(self.frame_interval > 0, f"{path}.frame_interval", "must be > 0")
        _range(self.speed, f"{path}.speed", lo=0.5)
        _range(self.overlap, f"{path}.overlap", lo=0.0)
        _require(self.overlap[1] <= 1.0, f"{path}.overlap", "must be <= 1")
        _require(len(self.conditions) >= 1, f"{path}.conditions", "needs at least one condition name")
        _require(len(self.reversed) >= 1, f"{path}.reversed", "needs at least one entry")
        _require(len(self.ego_lane_weights) >= 1 and min(self.ego_lane_weights) >= 0 and sum(self.ego_lane_weights) > 0,
                 f"{path}.ego_lane_weights", "needs non-negative weights, not all zero")
        _require(self.turn_radius > 0, f"{path}.turn_radius", "must be > 0")
        for name in ("lane_offset", "lane_wander", "gnss_bias_std", "gnss_white_std", "gnss_yaw_std_deg", "gnss_z_std"):
            _require(getattr(self, name) >= 0, f"{path}.{name}", "must be >= 0")


# ------------------------------------------------------------------------------------------------- rendering


@dataclass(frozen=True)
class RenderConfig:
    shadows: bool = True  # cast shadow rays toward the sun
    cull_agents: bool = True  # cast only rays that can reach an agent's box against the agents (same result, faster)
    shadow_bias: float = 0.02  # m, shadow rays start this far off the surface
    lamps_lit: int = 6  # nearest street lamps that light a night frame
    headlight_position: tuple[float, float, float] = (3.6, 0.0, 0.7)  # m in the ego frame (front bumper)
    headlight_cone_deg: tuple[float, float] = (16.0, 38.0)  # full intensity inside, dark outside
    headlight_pitch_deg: float = 3.0  # low beam aims down
    headlight_color: RGB = (1.0, 0.97, 0.9)  # halogen-white
    vignetting: float = 0.25  # brightness loss at the image corners
    gamma: float = 2.2  # display encoding
    threads: int = 0  # ray-casting threads (0: all cores)
    workers: int = 2  # threads shading the cameras and the LiDAR of a frame side by side (1: serial)


# ------------------------------------------------------------------------------------------------- top level


@dataclass(frozen=True)
class SimConfig:
    seed: int = 0
    traversals: int = 3
    frames: int = 40  # key frames per traversal
    town: TownConfig = field(default_factory=TownConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    traversal: TraversalConfig = field(default_factory=TraversalConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    conditions: dict[str, ConditionConfig] = field(default_factory=lambda: dict(CONDITIONS))
    lidar_models: dict[str, LidarConfig] = field(default_factory=lambda: dict(LIDAR_MODELS))

    def validate(self) -> "SimConfig":
        _require(isinstance(self.seed, int) and self.seed >= 0, "seed", f"must be a non-negative integer, got {self.seed!r}")
        _require(self.traversals >= 1, "traversals", f"must be >= 1, got {self.traversals}")
        _require(self.frames >= 1, "frames", f"must be >= 1, got {self.frames}")
        self.town.validate()
        self.rig.validate()
        self.lidar.validate()
        self.traffic.validate()
        self.traversal.validate()
        for name in self.traversal.conditions:
            _require(name in self.conditions, "traversal.conditions", f"unknown condition {name!r}; known: {sorted(self.conditions)}")
        for name, cond in self.conditions.items():
            cond.validate(f"conditions.{name}")
        for name in self.traversal.lidar_models:
            _require(name in self.lidar_models, "traversal.lidar_models",
                     f"unknown LiDAR model {name!r}; known: {sorted(self.lidar_models)}")
        for name, model in self.lidar_models.items():
            model.validate(f"lidar_models.{name}")
            _require(model.name == name, f"lidar_models.{name}.name", f"must equal its key, got {model.name!r}")
        return self

    def lidar_of(self, traversal: int) -> LidarConfig:
        """The LiDAR unit traversal ``traversal`` is driven with (a mixed rig cycles through the named models)."""
        names = self.traversal.lidar_models
        return self.lidar_models[names[traversal % len(names)]] if names else self.lidar

    def condition_of(self, traversal: int) -> ConditionConfig:
        names = self.traversal.conditions
        return self.conditions[names[traversal % len(names)]]

    def reversed_of(self, traversal: int) -> bool:
        flags = self.traversal.reversed
        return traversal > 0 and bool(flags[traversal % len(flags)])


def config_to_dict(obj: Any) -> Any:
    """A JSON-ready tree of a config (for dataset metadata), in declaration order."""
    if is_dataclass(obj):
        return {f.name: config_to_dict(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, dict):
        return {k: config_to_dict(v) for k, v in obj.items()}
    if isinstance(obj, (tuple, list)):
        return [config_to_dict(v) for v in obj]
    return obj


#: named town sizes: "tiny" (3 x 3 junctions, short blocks) keeps tests fast; "default" is a 5 x 5 grid (~3 km
#: of road); "large" a 7 x 7 grid (~6 km).
TOWN_PRESETS: dict[str, TownConfig] = {
    "tiny": replace(TownConfig(), nodes_x=3, nodes_y=3, block_length=(50.0, 70.0), node_jitter=6.0, edge_removal=0.0),
    "small": replace(TownConfig(), nodes_x=4, nodes_y=4),
    "default": TownConfig(),
    "large": replace(TownConfig(), nodes_x=7, nodes_y=7),
}

#: the LiDAR units of the sensor mix, cycled over traversals (``gspr sim --lidar mix``).
SENSOR_MIX: tuple[str, ...] = ("nuscenes", "kitti", "os128")


def with_real_streets(town: TownConfig) -> TownConfig:
    """``town`` with the real-street options on: 15 cm kerbs, medians and two lanes each way on 30 % of the roads,
    carriageways crowned 2 % toward their kerbs, slopes up to 3 % (``gspr sim --streets``)."""
    return replace(town, roads=replace(town.roads, kerb_height=0.15, boulevard_fraction=0.3, road_crown=0.02,
                                       slope_grade=0.03))
