"""A window's camera images as MGS training views: resized, masked and posed in the world frame.

The world frame is the current (middle) frame's ego frame, as in GSPR, so a camera of frame i sits at
``frame_to_current(i) @ cam_to_ego``. Masks are computed at the camera's resolution and resized by nearest
(centre) sampling; the image by area averaging, which is what a downscaled camera would have recorded.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from gspr.data.window import SensorWindow
from gspr.mgs.fit import TrainView
from gspr.mgs.masks import MaskConfig, Segmenter, build_masks
from gspr.mgs.projection import scale_intrinsics


def view_size(width: int, height: int, target_width: int) -> tuple[int, int]:
    """(width, height) of an image of ``width`` x ``height`` resized to ``target_width``, aspect kept."""
    return target_width, max(1, int(round(height * target_width / width)))


def build_views(window: SensorWindow, segmenter: Segmenter, width: int,
                mask_config: MaskConfig = MaskConfig()) -> list[TrainView]:
    """Every camera of every frame at ``width`` pixels across, frame-major then in camera order. Poses and
    intrinsics stay float64 (the fit casts them to its own precision)."""
    if not isinstance(width, (int, np.integer)) or width < 1:
        raise ValueError(f"width must be a positive integer, got {width!r}")
    views = []
    for i, frame in enumerate(window.frames):
        labels = segmenter.segment_frame(window, i)
        if len(labels) != len(frame.cameras):
            raise ValueError(f"segmenter returned {len(labels)} label images for frames[{i}], "
                             f"which has {len(frame.cameras)} cameras")
        to_world = window.frame_to_current(i)
        for c, cam in enumerate(frame.cameras):
            if width > cam.width:
                raise ValueError(f"width {width} exceeds frames[{i}].cameras[{c}] ({cam.name}) width {cam.width}")
            masks = build_masks(window, i, c, labels[c], config=mask_config)
            size = view_size(cam.width, cam.height, int(width))
            image = cv2.resize(cam.image, size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
            static = _resize_mask(masks.static, size)
            image[static] = 0.0
            views.append(TrainView(
                image=torch.from_numpy(image),
                dynamic_mask=torch.from_numpy(_resize_mask(masks.dynamic, size)),
                K=torch.from_numpy(scale_intrinsics(cam.K, (cam.width, cam.height), size)),
                world_to_cam=torch.from_numpy(np.linalg.inv(to_world @ cam.cam_to_ego)),
            ))
    return views


def _resize_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    return cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST_EXACT) > 0


__all__ = ["build_views", "view_size"]
