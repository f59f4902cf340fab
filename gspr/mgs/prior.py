"""The MGS point prior: where the Gaussians start (GSPR's MGS steps 1-5: world frame,
LiDAR points, dome, colouring, downsampling).

A window's LiDAR sweeps are brought into the current frame's ego frame (the *world* frame of MGS), cleared of
the sensor's near field, of every vehicle, person and cycle and of the ground, coloured from the cameras,
completed by a distant dome of points that stands in for what the LiDAR cannot reach (sky, far facades), and
voxel-downsampled.

The defaults follow the paper where it is clear and otherwise choose the reading that fits it best: each frame's
points are coloured from that frame's own cameras with bilinear sampling, a point two cameras see takes the
closer camera's colour, the ground is a fitted near-horizontal plane. ``PriorConfig.code_parity()`` reproduces
the public code instead (the last frame's cameras for every point, truncated pixel look-up, later cameras
overwrite earlier ones, the z > 0.3 m ground rule, the dome held back only by the filtered returns).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Sequence

import cv2
import numpy as np
from scipy.spatial import cKDTree

from gspr.data.semantics import box_semantic_class
from gspr.data.window import Boxes, SensorWindow
from gspr.mgs.projection import (
    PinholeView,
    Projection,
    horizontal_fov_deg,
    pixel_index,
    sample_bilinear,
    scale_intrinsics,
    transform_points,
)

GroundMode = Literal["ransac", "height"]
Sampling = Literal["bilinear", "floor"]
CameraSource = Literal["own", "last"]
OverlapRule = Literal["nearest", "last"]
DomeFootprint = Literal["all", "kept"]

#: plane hypotheses scored together in one vectorised RANSAC step
_RANSAC_BATCH = 64


@dataclass(frozen=True)
class GroundConfig:
    """How the ground is found and removed; shared with the geometric segmenter, which labels it road.

    "ransac" fits the dominant near-horizontal plane with a seeded RANSAC of its own: Open3D's
    ``segment_plane`` returns a different plane on repeated calls even after ``open3d.utility.random.seed``
    (its threaded sampling), and a prior must be reproducible.
    """

    mode: GroundMode = "ransac"  # paper code: "height"
    height_m: float = 0.3  # paper: keep z > 0.3 m in the world frame ("height" mode)
    ransac_distance_m: float = 0.2  # inlier band around the plane (as Open3D segment_plane's distance_threshold)
    ransac_iterations: int = 1000  # upper bound on plane hypotheses; it stops once ``confidence`` is reached
    ransac_confidence: float = 0.999  # probability of having drawn at least one all-inlier sample
    ransac_seed: int = 0
    ransac_max_points: int = 20000  # hypotheses are scored on a seeded subset of at most this many candidates
    search_band_m: tuple[float, float] = (-2.0, 1.0)  # world-z range of plane candidates (z = 0 is roughly ground)
    max_tilt_deg: float = 10.0  # only near-horizontal planes count as ground (roads rarely exceed ~6 deg)
    margin_m: float = 0.2  # "ransac" mode drops every point below plane + margin (inliers and below)
    min_points: int = 100  # fewer candidates (or inliers) than this: fall back to the height rule

    def __post_init__(self) -> None:
        if self.mode not in ("ransac", "height"):
            raise ValueError(f"GroundConfig.mode must be 'ransac' or 'height', got {self.mode!r}")
        _positive("GroundConfig.ransac_distance_m", self.ransac_distance_m)
        _positive("GroundConfig.ransac_iterations", self.ransac_iterations)
        _positive("GroundConfig.ransac_max_points", self.ransac_max_points)
        if not 0.0 < self.ransac_confidence < 1.0:
            raise ValueError(f"GroundConfig.ransac_confidence must be in (0, 1), got {self.ransac_confidence}")
        if not self.search_band_m[0] < self.search_band_m[1]:
            raise ValueError(f"GroundConfig.search_band_m must be (low, high) with low < high, got {self.search_band_m}")


@dataclass(frozen=True)
class PriorConfig:
    near_radius_m: float = 2.0  # paper: drop points within this xy radius in the LiDAR frame
    box_scale: float = 1.3  # paper: vehicle / person / cycle boxes enlarged 1.3x before erasing
    ground: GroundConfig = field(default_factory=GroundConfig)
    dome_far_fraction: float = 0.01  # paper: radius from the farthest 1 % of points...
    dome_radius_scale: float = 1.2  # paper: ...times 1.2
    dome_polar_deg: tuple[float, float] = (80.0, 90.0)  # paper: polar angle from +z in [80, 90), a band above the horizon
    dome_step_deg: float = 0.5  # paper: both polar and azimuth steps (20 x 720 = 14,400 points)
    dome_lidar_halfwidth_px: float = 20.0  # paper: a dome point within +-20 px of a LiDAR pixel is dropped...
    dome_reference_width_px: int = 1600  # ...at nuScenes' 1600 px width; scaled with the image width
    #: which returns hold the dome back: "all" (every return past the near cut, so the dome does not fill the
    #: space behind an erased object with that object's colours) or, paper code, "kept" (after erasing and
    #: ground removal)
    dome_footprint: DomeFootprint = "all"
    sampling: Sampling = "bilinear"  # paper code: "floor" (int() of the projected coordinate)
    camera_source: CameraSource = "own"  # paper code: "last" (the window's last frame's cameras colour all points)
    overlap: OverlapRule = "nearest"  # paper code: "last" (later cameras overwrite earlier ones)
    view_half_angle_deg: float = 35.0  # paper: visible only if |atan2(x_c, z_c)| < 35 deg...
    wide_view_half_angle_deg: float = 55.0  # paper: ...or 55 deg for the wide CAM_BACK
    wide_fov_deg: float = 80.0  # a camera whose horizontal FOV exceeds this is wide (nuScenes: CAM_BACK 89, others 65)
    min_depth_m: float = 0.1  # points closer to the image plane than this are not projected
    keep_unseen: bool = True  # paper: points no camera sees stay, black (their geometry still describes the place)
    voxel_m: float = 0.1  # paper: Open3D voxel_down_sample(0.1)
    #: the MGS strategies, both on in the paper; switched off only for its ablations (``gspr prepare --without``)
    dome: bool = True  # add the distant dome of points
    #: True: Gaussians start at the LiDAR points. False: 3D-GS's fallback without a point cloud, as many points
    #: uniformly at random in the LiDAR points' bounding box with random colours (the dome is kept as it is)
    lidar_init: bool = True
    random_init_seed: int = 0  # seeds the lidar_init=False points, so a window always gives the same scene

    def __post_init__(self) -> None:
        _positive("PriorConfig.box_scale", self.box_scale)
        _positive("PriorConfig.voxel_m", self.voxel_m)
        _positive("PriorConfig.dome_step_deg", self.dome_step_deg)
        _positive("PriorConfig.dome_radius_scale", self.dome_radius_scale)
        if not 0.0 < self.dome_far_fraction <= 1.0:
            raise ValueError(f"PriorConfig.dome_far_fraction must be in (0, 1], got {self.dome_far_fraction}")
        lo, hi = self.dome_polar_deg
        if not 0.0 <= lo < hi <= 180.0:
            raise ValueError(f"PriorConfig.dome_polar_deg must be (low, high) within [0, 180], got {self.dome_polar_deg}")
        for name, value, allowed in (
            ("sampling", self.sampling, ("bilinear", "floor")),
            ("camera_source", self.camera_source, ("own", "last")),
            ("overlap", self.overlap, ("nearest", "last")),
            ("dome_footprint", self.dome_footprint, ("all", "kept")),
        ):
            if value not in allowed:
                raise ValueError(f"PriorConfig.{name} must be one of {allowed}, got {value!r}")

    @classmethod
    def code_parity(cls) -> "PriorConfig":
        """The public GSPR code's behaviour (its LiDAR filtering, dome and colouring)."""
        return cls(ground=GroundConfig(mode="height"), sampling="floor", camera_source="last", overlap="last",
                   dome_footprint="kept")


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value}")


@dataclass
class Prior:
    points: np.ndarray  # (N, 3) float32, current-frame ego coordinates
    colors: np.ndarray  # (N, 3) float32 in [0, 1]
    is_dome: np.ndarray  # (N,) bool
    stats: dict[str, int]  # counts after each step, see build_prior


# ---------------------------------------------------------------------------------------------------- LiDAR


def near_keep(lidar_xyz: np.ndarray, radius_m: float) -> np.ndarray:
    """(N,) bool: points at or beyond ``radius_m`` in xy of the sensor frame (the near field is the ego car)."""
    return np.hypot(lidar_xyz[:, 0], lidar_xyz[:, 1]) >= radius_m


def object_boxes(boxes: Boxes) -> Boxes:
    """The vehicle, person and cycle boxes (GSPR's annotations hold only these; barriers and cones are
    static structure and stay in the prior)."""
    keep = [i for i, label in enumerate(boxes.label) if box_semantic_class(label) is not None]
    return Boxes(boxes.center[keep], boxes.size[keep], boxes.yaw[keep], [boxes.label[i] for i in keep],
                 boxes.moving[keep])


def outside_boxes(points: np.ndarray, boxes: Boxes, scale: float) -> np.ndarray:
    """(N,) bool: points outside every box enlarged by ``scale`` (points and boxes in the same frame).

    Only points within a box's circumscribed radius are tested against it, which keeps this linear in N.
    """
    keep = np.ones(points.shape[0], dtype=bool)
    if len(boxes) == 0 or points.shape[0] == 0:
        return keep
    tree = cKDTree(points[:, :3])
    radii = 0.5 * scale * np.linalg.norm(boxes.size, axis=1)
    for m, near in enumerate(tree.query_ball_point(boxes.center, radii)):
        if near:
            near = np.asarray(near, dtype=np.int64)
            one = Boxes(boxes.center[m:m + 1], boxes.size[m:m + 1], boxes.yaw[m:m + 1])
            keep[near[one.contains(points[near], scale)[0]]] = False
    return keep


@dataclass
class GroundSplit:
    plane: np.ndarray  # (4,) a, b, c, d with unit normal (a, b, c) pointing up: height = n . p + d
    height: np.ndarray  # (N,) signed height of each point above the plane
    ground: np.ndarray  # (N,) bool: removed as ground (height <= threshold)
    method: str  # "ransac" or "height" (also when "ransac" fell back to the height rule)


def split_ground(points: np.ndarray, config: GroundConfig) -> GroundSplit:
    """Split points (world frame, z up, z = 0 near the ground) into ground and the rest."""
    if config.mode == "ransac":
        plane = _fit_ground_plane(points, config)
        if plane is not None:
            height = _plane_height(points, plane)
            return GroundSplit(plane, height, height <= config.margin_m, "ransac")
    plane = np.array([0.0, 0.0, 1.0, 0.0])
    height = points[:, 2].astype(np.float64)
    return GroundSplit(plane, height, height <= config.height_m, "height")


def _fit_ground_plane(points: np.ndarray, config: GroundConfig) -> np.ndarray | None:
    """The near-horizontal plane with the most inliers among low points (RANSAC, then a least-squares refit),
    or None when too few points support one. Hypotheses steeper than ``max_tilt_deg`` are never scored, so
    a large facade cannot win."""
    lo, hi = config.search_band_m
    candidates = points[(points[:, 2] >= lo) & (points[:, 2] <= hi), :3].astype(np.float64)
    n = candidates.shape[0]
    if n < config.min_points:
        return None
    rng = np.random.default_rng(config.ransac_seed)
    scored = candidates if n <= config.ransac_max_points else candidates[rng.choice(n, config.ransac_max_points, replace=False)]
    cos_max = np.cos(np.radians(config.max_tilt_deg))
    best, best_count, drawn, needed = None, 0, 0, config.ransac_iterations
    while drawn < min(needed, config.ransac_iterations):
        sample = scored[rng.integers(0, scored.shape[0], (_RANSAC_BATCH, 3))]
        normal = np.cross(sample[:, 1] - sample[:, 0], sample[:, 2] - sample[:, 0])
        length = np.linalg.norm(normal, axis=1)
        normal = normal / np.where(length > 0, length, 1.0)[:, None]
        normal *= np.where(normal[:, 2:3] < 0, -1.0, 1.0)  # pointing up
        ok = (length > 1e-9) & (normal[:, 2] >= cos_max)
        drawn += _RANSAC_BATCH
        if not ok.any():
            continue
        normal = normal[ok]
        offset = -np.einsum("ij,ij->i", normal, sample[ok, 0])
        dist = scored[:, 0:1] * normal[:, 0] + scored[:, 1:2] * normal[:, 1] + scored[:, 2:3] * normal[:, 2] + offset
        counts = (np.abs(dist) <= config.ransac_distance_m).sum(axis=0)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best, best_count = np.append(normal[k], offset[k]), int(counts[k])
            inlier_ratio = best_count / scored.shape[0]
            miss = 1.0 - inlier_ratio ** 3
            needed = 0 if miss <= 0 else int(np.ceil(np.log(1.0 - config.ransac_confidence) / np.log(miss)))
    if best is None:
        return None
    for _ in range(2):  # refit to all candidate inliers; the sign keeps the normal pointing up
        inliers = candidates[np.abs(_plane_height(candidates, best)) <= config.ransac_distance_m]
        if inliers.shape[0] < config.min_points:
            return None
        centre = inliers.mean(axis=0)
        spread = inliers - centre
        normal = np.linalg.eigh(spread.T @ spread)[1][:, 0]  # direction of least variance
        normal = normal if normal[2] >= 0 else -normal
        if normal[2] < cos_max:
            return None
        best = np.append(normal, -normal @ centre)
    return best


def _plane_height(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    return points[:, 0] * plane[0] + points[:, 1] * plane[1] + points[:, 2] * plane[2] + plane[3]


# ---------------------------------------------------------------------------------------------------- dome


def dome_radius(points: np.ndarray, far_fraction: float, scale: float) -> float:
    """``scale`` x the mean distance, from the cloud's centroid, of its farthest ``far_fraction`` of points."""
    if points.shape[0] == 0:
        raise ValueError("dome_radius: no points left to size the dome (the window's LiDAR is empty after filtering)")
    d = np.linalg.norm(points[:, :3] - points[:, :3].mean(axis=0), axis=1)
    k = max(1, int(d.shape[0] * far_fraction))
    far = np.partition(d, d.shape[0] - k)[-k:]
    return float(scale * far.mean())


def make_dome(radius: float, polar_deg: tuple[float, float], step_deg: float) -> np.ndarray:
    """(P, 3) points on a band of the sphere of ``radius`` around the world origin (polar angle from +z)."""
    theta = np.radians(np.arange(polar_deg[0], polar_deg[1], step_deg))
    phi = np.radians(np.arange(0.0, 360.0, step_deg))
    t, p = np.meshgrid(theta, phi, indexing="ij")
    return radius * np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)


# ---------------------------------------------------------------------------------------------------- colour


@dataclass
class Coloring:
    colors: np.ndarray  # (N, 3) float32 in [0, 1]; black where unseen
    seen: np.ndarray  # (N,) bool
    camera: np.ndarray  # (N,) int64 index into the views list that gave the colour, -1 where unseen
    uv: np.ndarray  # (N, 2) float64 pixel coordinates in that view (NaN where unseen)


def visible_in(view: PinholeView, points: np.ndarray, config: PriorConfig) -> tuple[Projection, np.ndarray]:
    """The projection of ``points`` into ``view`` and the paper's visibility test (angle limit and image bounds)."""
    proj = view.project(points, config.min_depth_m)
    wide = horizontal_fov_deg(view.K, view.size[0]) > config.wide_fov_deg
    limit = config.wide_view_half_angle_deg if wide else config.view_half_angle_deg
    return proj, proj.in_image & proj.within_azimuth(limit)


def color_points(points: np.ndarray, views: Sequence[PinholeView], config: PriorConfig) -> Coloring:
    """Colour world points from ``views``; where several see a point, ``config.overlap`` decides which wins."""
    n = points.shape[0]
    best = np.full(n, np.inf)
    camera = np.full(n, -1, dtype=np.int64)
    uv = np.full((n, 2), np.nan)
    for k, view in enumerate(views):
        proj, vis = visible_in(view, points, config)
        if config.overlap == "nearest":
            dist = np.full(n, np.inf)
            dist[vis] = proj.range[vis]
            take = dist < best
            best[take] = dist[take]
        else:
            take = vis
        camera[take] = k
        uv[take, 0], uv[take, 1] = proj.u[take], proj.v[take]
    colors = np.zeros((n, 3), dtype=np.float32)
    for k, view in enumerate(views):
        sel = np.flatnonzero(camera == k)
        if sel.size:
            colors[sel] = _sample(view, uv[sel], config.sampling)
    return Coloring(colors, camera >= 0, camera, uv)


def _sample(view: PinholeView, uv: np.ndarray, sampling: Sampling) -> np.ndarray:
    image = view.image
    scale = 255.0 if image.dtype == np.uint8 else 1.0
    if sampling == "bilinear":
        values = sample_bilinear(image, uv)
    else:
        w, h = view.size
        cols = np.clip(np.floor(uv[:, 0]).astype(np.int64), 0, w - 1)
        rows = np.clip(np.floor(uv[:, 1]).astype(np.int64), 0, h - 1)
        values = image[rows, cols].astype(np.float64)
    return np.clip(values / scale, 0.0, 1.0).astype(np.float32)


def lidar_footprints(points: np.ndarray, views: Sequence[PinholeView], config: PriorConfig) -> list[np.ndarray]:
    """Per view, an (H, W) bool image of the squares of +-halfwidth px around every visible LiDAR point."""
    out = []
    for view in views:
        proj, vis = visible_in(view, points, config)
        w, h = view.size
        occupied = np.zeros((h, w), dtype=np.uint8)
        rows, cols = pixel_index(np.stack([proj.u[vis], proj.v[vis]], axis=1), (w, h))
        occupied[rows, cols] = 1
        half = int(round(config.dome_lidar_halfwidth_px * w / config.dome_reference_width_px))
        kernel = np.ones((2 * half + 1, 2 * half + 1), dtype=np.uint8)
        out.append(cv2.dilate(occupied, kernel) > 0)
    return out


def dome_keep(dome: np.ndarray, views: Sequence[PinholeView], footprints: Sequence[np.ndarray],
              config: PriorConfig) -> np.ndarray:
    """(P,) bool: dome points that no view shows within the LiDAR footprint (the dome fills only LiDAR gaps)."""
    keep = np.ones(dome.shape[0], dtype=bool)
    for view, foot in zip(views, footprints):
        proj, vis = visible_in(view, dome, config)
        rows, cols = pixel_index(np.stack([proj.u[vis], proj.v[vis]], axis=1), view.size)
        hit = np.flatnonzero(vis)[foot[rows, cols]]
        keep[hit] = False
    return keep


# ---------------------------------------------------------------------------------------------------- voxels


def voxel_downsample(points: np.ndarray, colors: np.ndarray, flags: np.ndarray, voxel_m: float):
    """Average points and colours per cell of a ``voxel_m`` grid anchored at the world origin.

    This is Open3D's ``voxel_down_sample`` (a mean per occupied voxel) except that Open3D anchors its grid at
    the cloud's minimum corner, which makes the cells depend on the farthest point (here: the dome). Output is
    deterministic: voxels sorted by their integer index. ``flags`` (bool) is carried as a majority vote.
    Returns (points float32, colors float32, flags bool).
    """
    if points.shape[0] == 0:
        return points.astype(np.float32), colors.astype(np.float32), flags.astype(bool)
    p = points.astype(np.float64)
    idx = np.floor(p / voxel_m).astype(np.int64)
    idx -= idx.min(axis=0)
    dims = idx.max(axis=0) + 1
    key = (idx[:, 0] * dims[1] + idx[:, 1]) * dims[2] + idx[:, 2]
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    m = counts.shape[0]

    def mean(values: np.ndarray) -> np.ndarray:
        return np.stack([np.bincount(inverse, values[:, j], minlength=m) for j in range(values.shape[1])], 1) / counts[:, None]

    flag_mean = np.bincount(inverse, flags.astype(np.float64), minlength=m) / counts
    return mean(p).astype(np.float32), mean(colors.astype(np.float64)).astype(np.float32), flag_mean > 0.5


# ---------------------------------------------------------------------------------------------------- pipeline


def frame_views(window: SensorWindow, frame_index: int,
                images: Sequence[Sequence[np.ndarray]] | None = None) -> list[PinholeView]:
    """Frame ``frame_index``'s cameras posed in the world (current ego) frame, optionally with override images."""
    frame = window.frames[frame_index]
    to_world = window.frame_to_current(frame_index)
    views = []
    for c, cam in enumerate(frame.cameras):
        image, K = cam.image, cam.K
        if images is not None:
            image = _override_image(images, frame_index, c, cam.name)
            K = scale_intrinsics(cam.K, (cam.width, cam.height), (image.shape[1], image.shape[0]))
        views.append(PinholeView(image, K, np.linalg.inv(to_world @ cam.cam_to_ego)))
    return views


def _override_image(images: Sequence[Sequence[np.ndarray]], f: int, c: int, name: str) -> np.ndarray:
    try:
        image = images[f][c]
    except IndexError:
        raise ValueError(f"images[{f}][{c}] ({name}): missing; give one image per camera of every frame") from None
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"images[{f}][{c}] ({name}): expected an (H, W, 3) array")
    return image


def build_prior(window: SensorWindow, config: PriorConfig = PriorConfig(),
                images: Sequence[Sequence[np.ndarray]] | None = None) -> Prior:
    """The Gaussian initialisation of a window, in the current frame's ego frame.

    ``images`` (optional) replaces the cameras' images for colouring, indexed [frame][camera], uint8 or float
    in [0, 1], at any resolution (intrinsics are rescaled). ``stats`` holds the LiDAR point count after each
    step (``input``, ``after_near``, ``after_boxes``, ``after_ground``, ``coloured`` = seen by a camera,
    ``lidar_kept`` = after dropping unseen points when configured), the dome's (``dome_total``, ``dome_kept``),
    ``output`` (after downsampling) and ``ground_ransac`` (1 when the RANSAC plane was used).
    """
    stats = {"input": 0, "after_near": 0, "after_boxes": 0}
    per_frame, returns = [], []
    for i, frame in enumerate(window.frames):
        stats["input"] += frame.lidar.shape[0]
        ego = frame.lidar_in_ego()[near_keep(frame.lidar[:, :3], config.near_radius_m)]
        stats["after_near"] += ego.shape[0]
        world = transform_points(window.frame_to_current(i), ego)
        returns.append(world)
        world = world[outside_boxes(ego, object_boxes(frame.boxes), config.box_scale)]  # boxes are in ego
        stats["after_boxes"] += world.shape[0]
        per_frame.append(world)
    points = np.concatenate(per_frame)
    source = np.repeat(np.arange(len(per_frame)), [p.shape[0] for p in per_frame])

    ground = split_ground(points, config.ground)
    points, source = points[~ground.ground], source[~ground.ground]
    stats["after_ground"] = points.shape[0]
    stats["ground_ransac"] = int(ground.method == "ransac")

    views = [frame_views(window, i, images) for i in range(len(window.frames))]
    if config.camera_source == "own":
        groups = [(np.flatnonzero(source == i), views[i]) for i in range(len(views))]
        dome_views = views[window.current]
    else:
        groups = [(np.arange(points.shape[0]), views[-1])]
        dome_views = views[-1]
    colors = np.zeros((points.shape[0], 3), dtype=np.float32)
    seen = np.zeros(points.shape[0], dtype=bool)
    for sel, group_views in groups:
        colouring = color_points(points[sel], group_views, config)
        colors[sel], seen[sel] = colouring.colors, colouring.seen
    stats["coloured"] = int(seen.sum())
    if not config.keep_unseen:
        points, colors = points[seen], colors[seen]
    stats["lidar_kept"] = points.shape[0]

    dome, dome_colors = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    stats["dome_total"] = 0
    if config.dome:
        dome = make_dome(dome_radius(points, config.dome_far_fraction, config.dome_radius_scale),
                         config.dome_polar_deg, config.dome_step_deg)
        stats["dome_total"] = dome.shape[0]
        blocking = np.concatenate(returns) if config.dome_footprint == "all" else points
        dome = dome[dome_keep(dome, dome_views, lidar_footprints(blocking, dome_views, config), config)]
        dome_colouring = color_points(dome, dome_views, config)
        kept = dome_colouring.seen | config.keep_unseen
        dome, dome_colors = dome[kept], dome_colouring.colors[kept]
    stats["dome_kept"] = dome.shape[0]

    flags = np.concatenate([np.zeros(points.shape[0], bool), np.ones(dome.shape[0], bool)])
    out_points, out_colors, out_dome = voxel_downsample(
        np.concatenate([points, dome]), np.concatenate([colors, dome_colors]), flags, config.voxel_m)
    if not config.lidar_init:
        out_points, out_colors = random_init(out_points, out_colors, ~out_dome, config.random_init_seed)
    stats["output"] = out_points.shape[0]
    return Prior(out_points, out_colors, out_dome, stats)


def random_init(points: np.ndarray, colors: np.ndarray, replace: np.ndarray, seed: int):
    """``points`` and ``colors`` with the ``replace`` rows drawn uniformly in those rows' bounding box, colours
    uniform in [0, 1]: 3D-GS's initialisation when no point cloud is given, as many Gaussians as LiDAR points."""
    points, colors = points.copy(), colors.copy()
    n = int(replace.sum())
    if n:
        rng = np.random.default_rng(seed)
        lo, hi = points[replace].min(axis=0), points[replace].max(axis=0)
        points[replace] = rng.uniform(lo, hi, size=(n, 3)).astype(points.dtype)
        colors[replace] = rng.uniform(0.0, 1.0, size=(n, 3)).astype(colors.dtype)
    return points, colors


__all__ = [
    "Coloring",
    "GroundConfig",
    "GroundSplit",
    "Prior",
    "PriorConfig",
    "build_prior",
    "color_points",
    "dome_keep",
    "dome_radius",
    "frame_views",
    "lidar_footprints",
    "make_dome",
    "near_keep",
    "object_boxes",
    "outside_boxes",
    "random_init",
    "split_ground",
    "visible_in",
    "voxel_downsample",
]
