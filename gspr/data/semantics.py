"""Semantic classes shared by the simulator, the mask segmenters and client-supplied labels.

One small fixed vocabulary (a Cityscapes-like subset) so that labels from any source mean the same thing.
Per-pixel label images are uint8 arrays of these ids; datasets' per-point LiDAR classes map onto them.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class Label(IntEnum):
    UNKNOWN = 0
    SKY = 1
    ROAD = 2
    SIDEWALK = 3
    BUILDING = 4
    VEGETATION = 5
    TERRAIN = 6
    POLE = 7
    SIGN = 8
    VEHICLE = 9
    PERSON = 10
    CYCLE = 11


#: classes whose pixels the MGS static mask blacks out (GSPR: road and sky).
STATIC_BACKGROUND = (Label.SKY, Label.ROAD)
#: classes that an object box can claim (a box's pixels are these classes inside its projected 2D box).
OBJECT_CLASSES = (Label.VEHICLE, Label.PERSON, Label.CYCLE)

#: box label (free text from a dataset) -> the semantic class its pixels carry.
BOX_CLASS_PREFIXES: dict[str, Label] = {
    "vehicle.bicycle": Label.CYCLE,
    "vehicle.motorcycle": Label.CYCLE,
    "vehicle": Label.VEHICLE,
    "car": Label.VEHICLE,
    "truck": Label.VEHICLE,
    "bus": Label.VEHICLE,
    "trailer": Label.VEHICLE,
    "construction_vehicle": Label.VEHICLE,
    "van": Label.VEHICLE,
    "tram": Label.VEHICLE,
    "human": Label.PERSON,
    "pedestrian": Label.PERSON,
    "person": Label.PERSON,
    "bicycle": Label.CYCLE,
    "motorcycle": Label.CYCLE,
    "cyclist": Label.CYCLE,
    "cycle": Label.CYCLE,
}


def box_semantic_class(box_label: str) -> Label | None:
    """The semantic class an object box's pixels carry, or None for non-object boxes (barriers, cones...)."""
    name = box_label.lower()
    for prefix, label in BOX_CLASS_PREFIXES.items():
        if name == prefix or name.startswith(prefix + "."):
            return label
    return None


# --------------------------------------------------------------------------------------- per-point LiDAR labels


@dataclass(frozen=True)
class LidarLabelSet:
    """A dataset's per-point LiDAR classes mapped onto :class:`Label`, with the ids that mark moving objects."""

    name: str
    to_label: dict[int, Label]  # raw id -> gspr class; ids not listed are UNKNOWN
    moving_ids: frozenset[int]
    id_mask: int = 0xFFFFFFFF  # SemanticKITTI keeps the instance id in the upper 16 bits

    def to_gspr(self, raw: np.ndarray) -> np.ndarray:
        """(N,) raw ids -> (N,) uint8 gspr classes."""
        ids = raw.astype(np.int64) & self.id_mask
        table = np.zeros(int(max(ids.max(initial=0), max(self.to_label, default=0))) + 1, dtype=np.uint8)
        for raw_id, label in self.to_label.items():
            table[raw_id] = int(label)
        return table[ids]

    def is_moving(self, raw: np.ndarray) -> np.ndarray:
        return np.isin(raw.astype(np.int64) & self.id_mask, list(self.moving_ids))


#: nuScenes-lidarseg's 32 classes (0 noise ... 31 vehicle.ego), as the files of shared/data/real_nuscenes_lidar hold
#: them (driveable surface, id 24, lies at the road height there), with SegNet4D's moving objects as ids 32 and up.
NUSCENES_LIDARSEG = LidarLabelSet(
    "nuscenes-lidarseg",
    {**{i: Label.PERSON for i in range(2, 9)}, 14: Label.CYCLE, 21: Label.CYCLE,
     **{i: Label.VEHICLE for i in (15, 16, 17, 18, 19, 20, 22, 23)},
     24: Label.ROAD, 25: Label.TERRAIN, 26: Label.SIDEWALK, 27: Label.TERRAIN, 28: Label.BUILDING,
     30: Label.VEGETATION},
    frozenset(range(32, 256)),
)

#: SemanticKITTI's classes (lower 16 bits of a uint32 label; 252-259 are the moving ones).
SEMANTIC_KITTI = LidarLabelSet(
    "semantic-kitti",
    {10: Label.VEHICLE, 13: Label.VEHICLE, 16: Label.VEHICLE, 18: Label.VEHICLE, 20: Label.VEHICLE,
     11: Label.CYCLE, 15: Label.CYCLE, 31: Label.CYCLE, 32: Label.CYCLE, 30: Label.PERSON,
     40: Label.ROAD, 44: Label.ROAD, 60: Label.ROAD, 48: Label.SIDEWALK, 49: Label.TERRAIN, 72: Label.TERRAIN,
     50: Label.BUILDING, 51: Label.BUILDING, 52: Label.BUILDING, 70: Label.VEGETATION, 71: Label.VEGETATION,
     80: Label.POLE, 81: Label.SIGN,
     252: Label.VEHICLE, 256: Label.VEHICLE, 257: Label.VEHICLE, 258: Label.VEHICLE, 259: Label.VEHICLE,
     253: Label.CYCLE, 255: Label.CYCLE, 254: Label.PERSON},
    frozenset(range(252, 260)),
    id_mask=0xFFFF,
)


def lidar_label_set(dtype: np.dtype) -> LidarLabelSet:
    """The label set of a ``.label`` file by its element type: uint8 nuScenes-lidarseg, uint32 SemanticKITTI."""
    return NUSCENES_LIDARSEG if np.dtype(dtype) == np.uint8 else SEMANTIC_KITTI
