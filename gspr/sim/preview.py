"""A contact sheet of one place seen by several traversals: the six cameras and a bird's-eye LiDAR view each.

Rows are traversals; in each row the cameras sit as on the vehicle (front row FL, F, FR; back row BL, B, BR) and
the LiDAR is drawn from above in the ego frame (colour = height, boxes: moving red, parked/still cyan).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from gspr.sim.traversal import REVISIT_RADIUS, TraversalPlan
from gspr.sim.world import SimFrame

CAMERA_GRID = (("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT"), ("CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"))
BEV_RANGE = 40.0  # m, half-size of the bird's-eye view
BEV_HEIGHT_RANGE = (-0.5, 4.0)  # m, mapped onto the colour map
BEV_GROUND_HEIGHT = 0.3  # m above the ego frame's ground: higher points are drawn larger
CAPTION_HEIGHT = 20  # px
MAX_ROWS = 3  # the first traversal and up to two revisits
MOVING_BGR, STATIC_BGR, EGO_BGR = (60, 60, 255), (255, 220, 0), (255, 255, 255)


def choose_preview_frames(plans: list[TraversalPlan]) -> dict[int, int]:
    """{traversal: frame} for one place: a frame of the first traversal and the nearest frames of up to two
    later traversals within the revisit radius, preferring the place that most traversals revisit closely."""
    ref = plans[0].gt_poses[:, :2, 3]
    n = len(ref)
    candidates = range(n // 4, max(n // 4 + 1, 3 * n // 4))
    best: tuple[tuple[int, float], dict[int, int]] | None = None
    for i in candidates:
        choice, dist_sum = {0: i}, 0.0
        for k in range(1, len(plans)):
            if len(choice) >= MAX_ROWS:
                break
            d = np.linalg.norm(plans[k].gt_poses[:, :2, 3] - ref[i], axis=1)
            j = int(np.argmin(d))
            if d[j] <= REVISIT_RADIUS:
                choice[k] = j
                dist_sum += float(d[j])
        key = (-len(choice), dist_sum)
        if best is None or key < best[0]:
            best = (key, choice)
    return best[1] if best else {0: 0}


def bird_eye(sf: SimFrame, size: int) -> np.ndarray:
    """(size, size, 3) BGR top view of the frame's LiDAR and boxes, ego at the centre facing up."""
    img = np.full((size, size, 3), 18, np.uint8)
    scale = size / (2 * BEV_RANGE)
    pts = sf.frame.lidar_in_ego()
    col = (size / 2 - pts[:, 1] * scale).astype(int)
    row = (size / 2 - pts[:, 0] * scale).astype(int)
    ok = (col >= 0) & (col < size) & (row >= 0) & (row < size)
    lo, hi = BEV_HEIGHT_RANGE
    level = np.clip((pts[ok, 2] - lo) / (hi - lo) * 255, 0, 255).astype(np.uint8)
    colours = cv2.applyColorMap(level.reshape(-1, 1), cv2.COLORMAP_TURBO).reshape(-1, 3)
    order = np.argsort(pts[ok, 2], kind="stable")  # higher points drawn last
    r, c, colours = row[ok][order], col[ok][order], colours[order]
    img[r, c] = colours
    raised = pts[ok, 2][order] > BEV_GROUND_HEIGHT  # walls, poles, cars: drawn 2 x 2 so structure stands out
    img[np.minimum(r[raised] + 1, size - 1), c[raised]] = colours[raised]
    img[r[raised], np.minimum(c[raised] + 1, size - 1)] = colours[raised]
    img[np.minimum(r[raised] + 1, size - 1), np.minimum(c[raised] + 1, size - 1)] = colours[raised]
    boxes = sf.frame.boxes
    for corners, moving in zip(boxes.corners(), boxes.moving):
        top = corners[[1, 3, 7, 5], :2]  # the four top corners in order round the box
        poly = np.stack([size / 2 - top[:, 1] * scale, size / 2 - top[:, 0] * scale], 1).round().astype(np.int32)
        cv2.polylines(img, [poly], True, MOVING_BGR if moving else STATIC_BGR, 1)
    ego = np.array([[size / 2, size / 2 - 3.4 * scale], [size / 2 + 0.9 * scale, size / 2 + 0.7 * scale],
                    [size / 2 - 0.9 * scale, size / 2 + 0.7 * scale]]).round().astype(np.int32)
    cv2.fillPoly(img, [ego], EGO_BGR)
    return img


def _camera_grid(sf: SimFrame) -> np.ndarray:
    cams = {c.name: cv2.cvtColor(c.image, cv2.COLOR_RGB2BGR) for c in sf.frame.cameras}
    h, w = next(iter(cams.values())).shape[:2]
    blank = np.zeros((h, w, 3), np.uint8)
    if all(name in cams for row in CAMERA_GRID for name in row):
        rows = [[cams[n] for n in row] for row in CAMERA_GRID]
    else:
        names = list(cams)
        rows = [[cams[n] for n in names[i : i + 3]] for i in range(0, len(names), 3)]
        rows = [r + [blank] * (3 - len(r)) for r in rows]
    return np.concatenate([np.concatenate(r, axis=1) for r in rows], axis=0)


def contact_sheet(rows: list[tuple[TraversalPlan, SimFrame]], path: Path | str, scale: float = 1.0) -> np.ndarray:
    """Write (and return, BGR) the sheet: one row per (traversal, frame), camera grid plus bird's-eye view."""
    if not rows:
        raise ValueError("contact sheet needs at least one frame")
    blocks = []
    for plan, sf in rows:
        grid = _camera_grid(sf)
        bev = bird_eye(sf, grid.shape[0])
        body = np.concatenate([grid, bev], axis=1)
        if scale != 1.0:
            body = cv2.resize(body, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        caption = np.zeros((CAPTION_HEIGHT, body.shape[1], 3), np.uint8)
        x, y = sf.gt_pose[:2, 3]
        index = int(np.argmin(np.abs(plan.timestamps - sf.frame.timestamp)))
        text = (f"{plan.name}  {plan.condition.name}  {'reversed' if plan.reversed else 'forward'}  "
                f"frame {index}  x={x:.1f} y={y:.1f}  boxes={len(sf.frame.boxes)} "
                f"(moving {int(sf.frame.boxes.moving.sum())})  lidar={len(sf.frame.lidar)}")
        cv2.putText(caption, text, (6, CAPTION_HEIGHT - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (235, 235, 235), 1,
                    cv2.LINE_AA)
        blocks += [caption, body]
    sheet = np.concatenate(blocks, axis=0)
    if not cv2.imwrite(str(path), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"could not write {path}")
    return sheet
