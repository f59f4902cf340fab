"""Semantic labels from an exported network (for example Mask2Former, as GSPR uses) run with onnxruntime.

The model takes an (N, 3, h, w) float image normalised as ``(pixel - mean) / std`` and returns per-class
logits (N, C, h', w') or class ids (N, h', w'). Its classes are mapped to ``gspr.data.semantics.Label`` through
``class_map``; the default is the Cityscapes 19-class training-id order that GSPR's Mask2Former predicts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import cv2
import numpy as np

from gspr.data.semantics import Label
from gspr.data.window import SensorWindow

#: Cityscapes training ids 0-18 -> our labels. Walls and fences are man-made structure; a rider is a person
#: (a moving cycle's box claims person pixels, as GSPR's cycle.with_rider does with rider and person).
CITYSCAPES_TO_LABEL: tuple[Label, ...] = (
    Label.ROAD,  # 0 road
    Label.SIDEWALK,  # 1 sidewalk
    Label.BUILDING,  # 2 building
    Label.BUILDING,  # 3 wall
    Label.BUILDING,  # 4 fence
    Label.POLE,  # 5 pole
    Label.SIGN,  # 6 traffic light
    Label.SIGN,  # 7 traffic sign
    Label.VEGETATION,  # 8 vegetation
    Label.TERRAIN,  # 9 terrain
    Label.SKY,  # 10 sky
    Label.PERSON,  # 11 person
    Label.PERSON,  # 12 rider
    Label.VEHICLE,  # 13 car
    Label.VEHICLE,  # 14 truck
    Label.VEHICLE,  # 15 bus
    Label.VEHICLE,  # 16 train
    Label.CYCLE,  # 17 motorcycle
    Label.CYCLE,  # 18 bicycle
)

#: ImageNet statistics in 0-255 RGB, as detectron2's Mask2Former configs normalise.
IMAGENET_MEAN = (123.675, 116.28, 103.53)
IMAGENET_STD = (58.395, 57.12, 57.375)


@dataclass(frozen=True)
class OnnxConfig:
    input_size: tuple[int, int] | None = None  # (width, height) fed to the model; None = the camera's own size
    mean: tuple[float, float, float] = IMAGENET_MEAN  # per RGB channel, in 0-255 units
    std: tuple[float, float, float] = IMAGENET_STD
    bgr: bool = False  # feed channels in BGR order (detectron2 models trained with INPUT.FORMAT "BGR")
    class_map: tuple[Label, ...] = CITYSCAPES_TO_LABEL  # model class id -> Label; ids beyond it -> UNKNOWN
    providers: tuple[str, ...] = ("CPUExecutionProvider",)

    def __post_init__(self) -> None:
        if len(self.mean) != 3 or len(self.std) != 3 or min(self.std) <= 0:
            raise ValueError("OnnxConfig.mean and std need 3 values each and std > 0")
        if self.input_size is not None and min(self.input_size) < 1:
            raise ValueError(f"OnnxConfig.input_size must be positive (width, height), got {self.input_size}")


class OnnxSegmenter:
    def __init__(self, model_path: str | Path, config: OnnxConfig = OnnxConfig()):
        import onnxruntime as ort

        path = Path(model_path)
        if not path.is_file():
            raise FileNotFoundError(f"model_path: no ONNX model at {path}")
        self.config = config
        self.session = ort.InferenceSession(str(path), providers=list(config.providers))
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4:
            raise ValueError(f"model_path: {path.name} must take one NCHW image input, has {[i.shape for i in inputs]}")
        self._input = inputs[0].name
        self._lookup = np.array([int(label) for label in config.class_map], dtype=np.uint8)

    def segment_frame(self, window: SensorWindow, frame_index: int) -> list[np.ndarray]:
        return [self.segment_image(cam.image) for cam in window.frames[frame_index].cameras]

    def segment_image(self, image: np.ndarray) -> np.ndarray:
        """(H, W) uint8 Label ids for one (H, W, 3) uint8 RGB image."""
        cfg = self.config
        h, w = image.shape[:2]
        x = image if cfg.input_size is None else cv2.resize(image, cfg.input_size, interpolation=cv2.INTER_LINEAR)
        x = (x.astype(np.float32) - np.float32(cfg.mean)) / np.float32(cfg.std)
        if cfg.bgr:
            x = x[..., ::-1]
        out = self.session.run(None, {self._input: np.ascontiguousarray(x.transpose(2, 0, 1)[None])})[0]
        ids = self._class_ids(out)
        ids = cv2.resize(ids, (w, h), interpolation=cv2.INTER_NEAREST_EXACT)
        labels = np.full(ids.shape, Label.UNKNOWN, dtype=np.uint8)
        known = ids < len(self._lookup)
        labels[known] = self._lookup[ids[known]]
        return labels

    def _class_ids(self, out: np.ndarray) -> np.ndarray:
        if out.ndim == 4:  # (1, C, h, w) logits
            return np.argmax(out[0], axis=0).astype(np.int32)
        if out.ndim == 3 and np.issubdtype(out.dtype, np.integer):  # (1, h, w) class ids
            return out[0].astype(np.int32)
        raise ValueError(f"model output must be (N, C, h, w) logits or (N, h, w) integer ids, got {out.shape} {out.dtype}")


__all__ = ["CITYSCAPES_TO_LABEL", "IMAGENET_MEAN", "IMAGENET_STD", "OnnxConfig", "OnnxSegmenter"]
