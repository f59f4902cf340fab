"""Per-pixel semantics and the MGS static / dynamic masks built from them."""

from gspr.mgs.masks.boxes2d import ProjectedBox, project_boxes
from gspr.mgs.masks.build import NUSCENES_EGO_BODY, MaskConfig, Masks, build_masks
from gspr.mgs.masks.geometric import GeometricConfig, LidarGeometricSegmenter
from gspr.mgs.masks.segmenter import ClientLabels, Segmenter

__all__ = [
    "NUSCENES_EGO_BODY",
    "ClientLabels",
    "GeometricConfig",
    "LidarGeometricSegmenter",
    "MaskConfig",
    "Masks",
    "ProjectedBox",
    "Segmenter",
    "build_masks",
    "project_boxes",
]
