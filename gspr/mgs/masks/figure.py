"""A picture of the masks for people to check: per camera the image, its road / sky / still-object (static)
overlay and its moving-object (dynamic) overlay."""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

from gspr.data.semantics import Label
from gspr.data.window import SensorWindow
from gspr.mgs.masks.build import MaskConfig, build_masks
from gspr.mgs.masks.segmenter import Segmenter

#: overlay colours (RGB) and opacity
SKY_RGB = (70, 110, 255)
ROAD_RGB = (230, 40, 220)
STILL_RGB = (255, 150, 0)
DYNAMIC_RGB = (255, 255, 0)
ALPHA = 0.55


def render_mask_figure(window: SensorWindow, segmenter: Segmenter, camera_names: Sequence[str],
                       frame_index: int | None = None, panel_width: int = 400,
                       config: MaskConfig = MaskConfig()) -> np.ndarray:
    """(H, W, 3) uint8 RGB grid: one row per camera, columns image | static overlay | dynamic overlay."""
    f = window.current if frame_index is None else frame_index
    cams = window.frames[f].cameras
    by_name = {cam.name: c for c, cam in enumerate(cams)}
    missing = [n for n in camera_names if n not in by_name]
    if missing:
        raise ValueError(f"camera_names: {missing} not in frames[{f}] (has {sorted(by_name)})")
    labels = segmenter.segment_frame(window, f)
    rows = []
    for name in camera_names:
        c = by_name[name]
        cam, lab = cams[c], labels[c]
        masks = build_masks(window, f, c, lab, config=config)
        static = cam.image.copy()
        _tint(static, masks.static & (lab == Label.SKY), SKY_RGB)
        _tint(static, masks.static & (lab == Label.ROAD), ROAD_RGB)
        _tint(static, masks.static & ~np.isin(lab, [Label.SKY, Label.ROAD]), STILL_RGB)
        dynamic = cam.image.copy()
        _tint(dynamic, masks.dynamic, DYNAMIC_RGB)
        panels = [cam.image, static, dynamic]
        captions = [name, "static: sky / road / still objects", "dynamic: moving objects"]
        rows.append(np.concatenate([_panel(p, t, panel_width) for p, t in zip(panels, captions)], axis=1))
    return np.concatenate(rows, axis=0)


def _tint(image: np.ndarray, mask: np.ndarray, rgb: tuple[int, int, int]) -> None:
    image[mask] = (image[mask] * (1 - ALPHA) + np.array(rgb) * ALPHA).astype(np.uint8)


def _panel(image: np.ndarray, caption: str, width: int) -> np.ndarray:
    h = int(round(image.shape[0] * width / image.shape[1]))
    out = cv2.resize(image, (width, h), interpolation=cv2.INTER_AREA)
    cv2.putText(out, caption, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, caption, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out


__all__ = ["render_mask_figure"]
