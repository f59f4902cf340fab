"""3D boxes seen by a camera: their image outline and the 2D box GSPR's masks use (an object's pixels are
those of its semantic class inside this box).

Boxes are clipped at a near plane before projection, so a box that reaches behind the camera still gets a
correct outline instead of the wrapped-around projection of its rear corners.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from gspr.data.window import Boxes
from gspr.mgs.projection import transform_points

#: the 12 edges of a box as pairs of corner indices in ``Boxes.corners()`` order (corner k has sign bits 4, 2, 1
#: for x, y, z), i.e. pairs that differ in exactly one bit.
_EDGES = [(a, a | bit) for bit in (1, 2, 4) for a in range(8) if not a & bit]


@dataclass
class ProjectedBox:
    index: int  # the box's index in its Boxes
    polygon: np.ndarray  # (P, 2) float64 convex outline in pixels (may extend past the image)
    rect: tuple[int, int, int, int]  # x0, y0, x1, y1: the 2D box clipped to the image, half-open
    depth_min: float  # nearest and farthest depth of the (clipped) box along the optical axis
    depth_max: float


def project_boxes(boxes: Boxes, ego_to_cam: np.ndarray, K: np.ndarray, size: tuple[int, int],
                  near_m: float = 0.1) -> list[ProjectedBox]:
    """The boxes (in the ego frame of their frame) that appear in a camera of that frame, nearest last."""
    if len(boxes) == 0:
        return []
    w, h = size
    corners = transform_points(ego_to_cam, boxes.corners().reshape(-1, 3)).reshape(-1, 8, 3)
    out = []
    for m, c in enumerate(corners):
        pts = _clip_to_near(c, near_m)
        if pts.shape[0] < 3:
            continue
        uv = (pts @ K.T)[:, :2] / pts[:, 2:3]
        x0, y0 = np.floor(uv.min(axis=0)).astype(int)
        x1, y1 = np.ceil(uv.max(axis=0)).astype(int)
        rect = (max(x0, 0), max(y0, 0), min(x1, w), min(y1, h))
        if rect[0] >= rect[2] or rect[1] >= rect[3]:
            continue
        out.append(ProjectedBox(m, _convex_hull(uv), rect, float(pts[:, 2].min()), float(pts[:, 2].max())))
    out.sort(key=lambda b: -b.depth_min)
    return out


def _clip_to_near(corners: np.ndarray, near: float) -> np.ndarray:
    """Corners in front of the near plane plus the points where box edges cross it."""
    front = corners[:, 2] >= near
    pts = [corners[front]]
    for a, b in _EDGES:
        if front[a] != front[b]:
            t = (near - corners[a, 2]) / (corners[b, 2] - corners[a, 2])
            pts.append((corners[a] + t * (corners[b] - corners[a]))[None])
    return np.concatenate(pts)


def _convex_hull(uv: np.ndarray) -> np.ndarray:
    return cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(np.float64)


__all__ = ["ProjectedBox", "project_boxes"]
