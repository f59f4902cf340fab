"""Static and dynamic masks of one camera image, chosen by GSPR's rule (class inside the projected box).

- **static**: road and sky pixels, plus the pixels of still objects. They are blacked out in the training image
  (the renderer learns black there, so no Gaussian is pulled into the sky, onto the road or onto a parked car,
  all of which the prior erased or never had).
- **dynamic**: the pixels of moving objects, and optionally the ego car's own body. They are detached from the
  loss (zero photometric error), because what they show is not in the static scene.

An object's pixels are those of a class the object's box can claim, inside the box's projected 2D box. A pixel
claimed both by a still and by a moving object goes to the dynamic mask: detaching is the weaker intervention.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from gspr.data.semantics import STATIC_BACKGROUND, Label, box_semantic_class
from gspr.data.window import Boxes, SensorWindow
from gspr.mgs.masks.boxes2d import project_boxes

#: the nuScenes CAM_BACK view of the ego car's rear (the paper's ``datasets/CAM_BACK.png``), traced on the
#: real keyframe as (x / W, y / H) with a few pixels of margin.
NUSCENES_EGO_BODY: dict[str, tuple[tuple[float, float], ...]] = {
    "CAM_BACK": (
        (0.1062, 1.0000), (0.1250, 0.9878), (0.1875, 0.9767), (0.2500, 0.9667), (0.3125, 0.9589),
        (0.3750, 0.9522), (0.4375, 0.9489), (0.5000, 0.9467), (0.5625, 0.9478), (0.6250, 0.9500),
        (0.6875, 0.9544), (0.7500, 0.9611), (0.8125, 0.9689), (0.8750, 0.9789), (0.9375, 0.9900),
        (0.9563, 1.0000),
    ),
}


def _still_claims() -> dict[Label, tuple[Label, ...]]:
    # paper: parked/stopped vehicles claim vehicle pixels, standing/sitting people person pixels, cycles
    # without rider cycle pixels
    return {Label.VEHICLE: (Label.VEHICLE,), Label.PERSON: (Label.PERSON,), Label.CYCLE: (Label.CYCLE,)}


def _moving_claims() -> dict[Label, tuple[Label, ...]]:
    # paper: a cycle with rider also claims the rider (Cityscapes rider and person pixels)
    return {Label.VEHICLE: (Label.VEHICLE,), Label.PERSON: (Label.PERSON,), Label.CYCLE: (Label.CYCLE, Label.PERSON)}


@dataclass(frozen=True)
class MaskConfig:
    background: tuple[Label, ...] = STATIC_BACKGROUND  # paper: road and sky are blacked out
    #: the two mask strategies, both on in the paper; switched off only for its ablations. static_mask False:
    #: nothing is blacked out; dynamic_mask False: moving objects' pixels are fitted like any other
    static_mask: bool = True
    dynamic_mask: bool = True
    still_claims: dict[Label, tuple[Label, ...]] = field(default_factory=_still_claims)
    moving_claims: dict[Label, tuple[Label, ...]] = field(default_factory=_moving_claims)
    near_m: float = 0.1  # boxes are clipped at this depth before projection
    #: camera name -> ego-body polygon in (x / W, y / H); those pixels are detached. Off by default; the paper
    #: applies ``NUSCENES_EGO_BODY`` to nuScenes CAM_BACK.
    ego_body: dict[str, tuple[tuple[float, float], ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, poly in self.ego_body.items():
            if len(poly) < 3 or any(len(p) != 2 for p in poly):
                raise ValueError(f"MaskConfig.ego_body[{name!r}] must be a polygon of at least 3 (x, y) points")


@dataclass
class Masks:
    static: np.ndarray  # (H, W) bool, True = black out in the training image
    dynamic: np.ndarray  # (H, W) bool, True = detach from the loss


def build_masks(window: SensorWindow, frame_index: int, camera_index: int, labels: np.ndarray,
                boxes: Boxes | None = None, config: MaskConfig = MaskConfig()) -> Masks:
    """Masks for one camera from its ``Label`` image and the frame's boxes (``boxes`` overrides them, e.g.
    with a detector's; they are in the frame's ego frame)."""
    frame = window.frames[frame_index]
    cam = frame.cameras[camera_index]
    h, w = cam.height, cam.width
    if labels.shape != (h, w):
        raise ValueError(f"labels for frames[{frame_index}].cameras[{camera_index}] ({cam.name}) have shape "
                         f"{labels.shape}, expected {(h, w)}")
    boxes = frame.boxes if boxes is None else boxes
    static = np.isin(labels, np.array(config.background, dtype=np.uint8))
    still = np.zeros((h, w), dtype=bool)
    dynamic = np.zeros((h, w), dtype=bool)
    for pb in project_boxes(boxes, np.linalg.inv(cam.cam_to_ego), cam.K, (w, h), config.near_m):
        cls = box_semantic_class(boxes.label[pb.index])
        if cls is None:
            continue
        moving = bool(boxes.moving[pb.index])
        claims = (config.moving_claims if moving else config.still_claims).get(cls, (cls,))
        x0, y0, x1, y1 = pb.rect
        hit = np.isin(labels[y0:y1, x0:x1], np.array(claims, dtype=np.uint8))
        target = dynamic if moving else still
        target[y0:y1, x0:x1] |= hit
    polygon = config.ego_body.get(cam.name)
    if polygon is not None:
        body = np.zeros((h, w), dtype=np.uint8)
        cv2.fillPoly(body, [np.round(np.asarray(polygon) * [w, h]).astype(np.int32)], 1)
        dynamic |= body > 0
    static = (static | still) if config.static_mask else np.zeros((h, w), dtype=bool)
    if not config.dynamic_mask:
        return Masks(static=static, dynamic=np.zeros((h, w), dtype=bool))
    return Masks(static=static & ~dynamic, dynamic=dynamic)


__all__ = ["MaskConfig", "Masks", "NUSCENES_EGO_BODY", "build_masks"]
