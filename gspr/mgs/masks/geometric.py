"""A training-free segmenter from the frame's own LiDAR and boxes: road, sky and annotated objects.

It labels only what the MGS masks need (road, sky, the boxed objects); every other pixel stays ``Label.UNKNOWN``.

- **Road**: the frame's ground returns (the same ground split as the prior) projected into the image, each pixel
  taking the class of its nearest return (scan lines are ~4x sparser vertically than along a line, so vertical
  distances count less), closed morphologically and kept below the ground plane's horizon. Everything at ground
  height counts, so sidewalks are included.
- **Sky**: only where no return exists above in that column (the image above the highest projected return),
  and only smooth, bright regions that hold enough confidently sky-coloured pixels (blue, or saturated white).
- **Objects**: each annotated box's image outline (every ray through it meets the box, which stands on the
  ground, before the ground) carries the box's class (``box_semantic_class``), except sky, pixels whose nearest
  return lies well in front of the box (an occluder) and road seen beyond the box (between legs, under a car).

Work happens at ``work_width`` and the labels are resized (nearest) to the camera's resolution.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt, minimum_filter1d

from gspr.data.semantics import Label, box_semantic_class
from gspr.data.window import Frame, SensorWindow
from gspr.mgs.masks.boxes2d import project_boxes
from gspr.mgs.prior import GroundConfig, near_keep, split_ground
from gspr.mgs.projection import PinholeView, pixel_index, scale_intrinsics


@dataclass(frozen=True)
class GeometricConfig:
    """Pixel sizes are at ``reference_width`` and scale with ``work_width``."""

    ground: GroundConfig = field(default_factory=GroundConfig)  # the prior's ground split
    near_radius_m: float = 2.0  # as the prior: returns this close to the sensor hit the ego car
    min_depth_m: float = 0.1  # returns and box corners closer to the image plane are not projected
    work_width: int = 800  # labels are computed at this width (half of nuScenes' 1600), then resized
    reference_width: int = 800
    fill_radius_px: float = 10.0  # a pixel takes its nearest return's class up to this far along a scan line...
    vertical_stretch: float = 1.5  # ...and this many times farther across them (nuScenes scan lines ~15 px apart)
    road_close_px: int = 9  # closing of the road region (gaps between scan lines and lane markings)
    sky_margin_px: int = 4  # sky starts this far above the highest return in a column...
    sky_column_window_px: int = 8  # ...taking the highest return within +-this many columns
    sky_edge_blur_sigma: float = 1.5  # Canny on the blurred grey image...
    sky_edge_thresholds: tuple[int, int] = (50, 130)
    sky_edge_window_px: int = 15  # ...and the edge density over this window...
    sky_max_edge_density: float = 0.04  # ...must stay below this for a pixel to be smooth
    sky_min_value: int = 140  # sky candidates are at least this bright (HSV value, 0-255)
    sky_seed_blue_minus_red: int = 20  # confident sky: blue exceeds red by this much...
    sky_seed_blue_value: int = 150  # ...at this brightness,
    sky_seed_white_value: int = 240  # or near-saturated white (an overexposed sky)
    sky_min_seed_fraction: float = 0.002  # a smooth bright region is sky if this fraction of the image seeds it
    sky_open_px: int = 5  # opening that detaches thin bright structures before regions are formed
    occluder_margin_m: float = 1.0  # a return this much in front of (behind) the box occludes it (is seen past it)

    def __post_init__(self) -> None:
        if self.work_width < 16:
            raise ValueError(f"GeometricConfig.work_width must be >= 16, got {self.work_width}")
        if self.vertical_stretch <= 0 or self.fill_radius_px <= 0:
            raise ValueError("GeometricConfig.fill_radius_px and vertical_stretch must be > 0")


class LidarGeometricSegmenter:
    """Road, sky and object labels from a frame's LiDAR, calibration and boxes; no learned model."""

    def __init__(self, config: GeometricConfig = GeometricConfig()):
        self.config = config

    def segment_frame(self, window: SensorWindow, frame_index: int) -> list[np.ndarray]:
        frame = window.frames[frame_index]
        cfg = self.config
        points = frame.lidar_in_ego()[near_keep(frame.lidar[:, :3], cfg.near_radius_m)]
        ground = split_ground(points, cfg.ground)
        return [self._segment_camera(frame, c, points, ground.ground, ground.plane) for c in range(len(frame.cameras))]

    def _px(self, value: float) -> float:
        return value * self.config.work_width / self.config.reference_width

    def _segment_camera(self, frame: Frame, c: int, points: np.ndarray, is_ground: np.ndarray,
                        plane: np.ndarray) -> np.ndarray:
        cfg = self.config
        cam = frame.cameras[c]
        size = (cfg.work_width, max(1, int(round(cam.height * cfg.work_width / cam.width))))
        image = cv2.resize(cam.image, size, interpolation=cv2.INTER_AREA)
        K = scale_intrinsics(cam.K, (cam.width, cam.height), size)
        ego_to_cam = np.linalg.inv(cam.cam_to_ego)
        proj = PinholeView(image, K, ego_to_cam).project(points, cfg.min_depth_m)
        rows, cols = pixel_index(proj.uv[proj.in_image], size)
        depth, ground = proj.depth[proj.in_image], is_ground[proj.in_image]

        near_depth, near_ground, reached = self._nearest_return(rows, cols, depth, ground, size)
        labels = np.full((size[1], size[0]), Label.UNKNOWN, dtype=np.uint8)
        road = self._road(near_ground & reached, K, ego_to_cam, plane, size)
        sky = self._sky(image, rows, cols, size) & ~road
        labels[road] = Label.ROAD
        labels[sky] = Label.SKY
        self._paint_objects(labels, frame, ego_to_cam, K, size, near_depth, reached)
        return cv2.resize(labels, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST_EXACT)

    def _nearest_return(self, rows, cols, depth, ground, size):
        """Per pixel: depth and ground flag of the nearest projected return, and whether one is within reach.

        Where several returns share a pixel the closest to the camera wins.
        """
        w, h = size
        flat = rows * w + cols
        order = np.lexsort((depth, flat))
        first = np.unique(flat[order], return_index=True)[1]
        pick = order[first]
        sparse_depth = np.full(h * w, np.inf)
        sparse_ground = np.zeros(h * w, dtype=bool)
        sparse_depth[flat[pick]] = depth[pick]
        sparse_ground[flat[pick]] = ground[pick]
        empty = np.isinf(sparse_depth).reshape(h, w)
        if empty.all():
            return np.full((h, w), np.inf), np.zeros((h, w), bool), np.zeros((h, w), bool)
        dist, (ir, ic) = distance_transform_edt(empty, sampling=(1.0 / self.config.vertical_stretch, 1.0),
                                                return_indices=True)
        src = ir * w + ic
        reached = dist <= self._px(self.config.fill_radius_px)
        return sparse_depth[src], sparse_ground[src], reached

    def _road(self, ground_px: np.ndarray, K, ego_to_cam, plane, size) -> np.ndarray:
        k = max(1, int(round(self._px(self.config.road_close_px))))
        road = cv2.morphologyEx(ground_px.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((k, k), np.uint8)) > 0
        return road & _below_horizon(K, ego_to_cam, plane[:3], size)

    def _sky(self, image: np.ndarray, rows: np.ndarray, cols: np.ndarray, size) -> np.ndarray:
        cfg = self.config
        w, h = size
        top = np.full(w, h, dtype=np.int64)
        np.minimum.at(top, cols, rows)
        window = 2 * int(round(self._px(cfg.sky_column_window_px))) + 1
        top = minimum_filter1d(top, size=window, mode="nearest")
        above = np.arange(h)[:, None] < (top[None, :] - int(round(self._px(cfg.sky_margin_px))))

        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        edges = cv2.Canny(cv2.GaussianBlur(grey, (0, 0), self._px(cfg.sky_edge_blur_sigma)), *cfg.sky_edge_thresholds)
        ew = max(1, int(round(self._px(cfg.sky_edge_window_px))))
        smooth = cv2.blur((edges > 0).astype(np.float32), (ew, ew)) < cfg.sky_max_edge_density
        rgb = image.astype(np.int16)
        value = rgb.max(axis=2)
        seed = ((rgb[..., 2] - rgb[..., 0] >= cfg.sky_seed_blue_minus_red) & (value >= cfg.sky_seed_blue_value)) | (
            value >= cfg.sky_seed_white_value)
        region = (above & smooth & (value >= cfg.sky_min_value)).astype(np.uint8)
        ok = max(1, int(round(self._px(cfg.sky_open_px))))
        region = cv2.morphologyEx(region, cv2.MORPH_OPEN, np.ones((ok, ok), np.uint8))
        n, comp = cv2.connectedComponents(region, connectivity=4)
        seeds = np.bincount(comp[(region > 0) & seed], minlength=n)
        seeds[0] = 0
        return (seeds >= cfg.sky_min_seed_fraction * w * h)[comp]

    def _paint_objects(self, labels, frame: Frame, ego_to_cam, K, size, near_depth, reached) -> None:
        """Fill box outlines, farthest first, with the box's class where the pixel is free and unoccluded."""
        cfg = self.config
        for box in project_boxes(frame.boxes, ego_to_cam, K, size, cfg.min_depth_m):
            cls = box_semantic_class(frame.boxes.label[box.index])
            if cls is None:
                continue
            x0, y0, x1, y1 = box.rect
            inside = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
            cv2.fillPoly(inside, [np.round(box.polygon - [x0, y0]).astype(np.int32)], 1)
            lab, depth, seen = labels[y0:y1, x0:x1], near_depth[y0:y1, x0:x1], reached[y0:y1, x0:x1]
            occluded = seen & (depth < box.depth_min - cfg.occluder_margin_m)
            road_beyond = (lab == Label.ROAD) & seen & (depth > box.depth_max + cfg.occluder_margin_m)
            lab[(inside > 0) & ~occluded & ~road_beyond & (lab != Label.SKY)] = cls


def _below_horizon(K: np.ndarray, ego_to_cam: np.ndarray, up: np.ndarray, size) -> np.ndarray:
    """(H, W) bool: pixels whose viewing ray points down, towards a ground plane with normal ``up`` (ego)."""
    w, h = size
    # ray(u, v) = K^-1 (u, v, 1), so ray . up_cam = a u + b v + c
    a, b, c = np.linalg.inv(K).T @ (ego_to_cam[:3, :3] @ up)
    return (a * np.arange(w)[None, :] + b * np.arange(h)[:, None] + c) < 0


__all__ = ["GeometricConfig", "LidarGeometricSegmenter"]
