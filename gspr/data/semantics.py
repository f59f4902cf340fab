"""Semantic classes shared by the simulator, the mask segmenters and client-supplied labels.

One small fixed vocabulary (a Cityscapes-like subset) so that labels from any source mean the same thing.
Per-pixel label images are uint8 arrays of these ids.
"""

from __future__ import annotations

from enum import IntEnum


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
