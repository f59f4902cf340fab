"""Where per-pixel semantics come from: the ``Segmenter`` protocol and the client-supplied labels.

GSPR reads Mask2Former's Cityscapes labels (Swin-S, 19 classes). Here any source that yields
``gspr.data.semantics.Label`` ids per pixel will do: labels the client uploads, the training-free LiDAR
segmenter (``geometric``), or an exported network run with onnxruntime (``onnx_model``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from gspr.data.window import SensorWindow


@runtime_checkable
class Segmenter(Protocol):
    def segment_frame(self, window: SensorWindow, frame_index: int) -> list[np.ndarray]:
        """One (H, W) uint8 image of ``Label`` ids per camera of frame ``frame_index``, in camera order."""
        ...


class ClientLabels:
    """The labels the client attached to each camera (``Camera.labels``)."""

    def segment_frame(self, window: SensorWindow, frame_index: int) -> list[np.ndarray]:
        out = []
        for c, cam in enumerate(window.frames[frame_index].cameras):
            field = f"frames[{frame_index}].cameras[{c}].labels"
            if cam.labels is None:
                raise ValueError(f"{field}: camera {cam.name} has no client labels; upload them or use another segmenter")
            if cam.labels.shape != (cam.height, cam.width):
                raise ValueError(f"{field}: camera {cam.name} labels have shape {cam.labels.shape}, "
                                 f"expected {(cam.height, cam.width)}")
            out.append(np.asarray(cam.labels, dtype=np.uint8))
        return out


__all__ = ["ClientLabels", "Segmenter"]
