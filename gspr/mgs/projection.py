"""Pinhole projection shared by the MGS prior, the masks and the training views.

Pixel convention (OpenCV): pixel (row r, column c) covers [c - 0.5, c + 0.5) x [r - 0.5, r + 0.5), so its centre
is at integer coordinates. Resizing keeps a pixel's relative position (u + 0.5) / W; ``scale_intrinsics`` follows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) float64 points mapped by the 4x4 transform ``T``.

    Written out per row rather than as a matrix product: an (N, 3) x (3, 3) product goes through BLAS,
    whose threads slowed it several-fold on a busy machine.
    """
    p = np.asarray(points)
    out = np.empty((p.shape[0], 3), dtype=np.float64)
    for r in range(3):
        out[:, r] = p[:, 0] * T[r, 0] + p[:, 1] * T[r, 1] + p[:, 2] * T[r, 2] + T[r, 3]
    return out


def scale_intrinsics(K: np.ndarray, src_size: tuple[int, int], dst_size: tuple[int, int]) -> np.ndarray:
    """K for an image resized from ``src_size`` to ``dst_size`` (both (width, height))."""
    sx = dst_size[0] / src_size[0]
    sy = dst_size[1] / src_size[1]
    K2 = np.array(K, dtype=np.float64, copy=True)
    K2[0, 0] *= sx
    K2[0, 1] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K2


def horizontal_fov_deg(K: np.ndarray, width: int) -> float:
    """Full horizontal field of view of a pinhole camera, from the principal point to both image edges."""
    left = np.arctan2(K[0, 2] + 0.5, K[0, 0])
    right = np.arctan2(width - 0.5 - K[0, 2], K[0, 0])
    return float(np.degrees(left + right))


@dataclass
class Projection:
    """Points seen from one camera. Derived quantities are computed on demand: a window projects ~10^5
    points into every camera several times, and most callers need only the pixels of the visible ones."""

    cam: np.ndarray  # (N, 3) float64 points in the camera frame
    u: np.ndarray  # (N,) float64 pixel column (meaningless where not in front)
    v: np.ndarray  # (N,) float64 pixel row
    in_image: np.ndarray  # (N,) bool: in front (depth > min_depth) and inside the image area

    @property
    def uv(self) -> np.ndarray:
        return np.stack([self.u, self.v], axis=1)

    @property
    def depth(self) -> np.ndarray:
        """z in the camera frame (along the optical axis)."""
        return self.cam[:, 2]

    @property
    def range(self) -> np.ndarray:
        """Distance from the optical centre."""
        return np.sqrt(np.einsum("ij,ij->i", self.cam, self.cam))

    @property
    def azimuth_deg(self) -> np.ndarray:
        """atan2(x_c, z_c): the angle off the optical axis in the camera's x-z plane."""
        return np.degrees(np.arctan2(self.cam[:, 0], self.cam[:, 2]))

    def within_azimuth(self, limit_deg: float) -> np.ndarray:
        """(N,) bool |atan2(x_c, z_c)| < limit, without the arctangent (limit below 90 deg)."""
        return (self.cam[:, 2] > 0) & (np.abs(self.cam[:, 0]) < self.cam[:, 2] * np.tan(np.radians(limit_deg)))


@dataclass
class PinholeView:
    """An image with its intrinsics and its pose, ready to project world points."""

    image: np.ndarray  # (H, W, 3) uint8 or float
    K: np.ndarray  # (3, 3) at this image's resolution
    world_to_cam: np.ndarray  # (4, 4)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return int(self.image.shape[1]), int(self.image.shape[0])

    def project(self, points_world: np.ndarray, min_depth: float) -> Projection:
        pc = transform_points(self.world_to_cam, points_world)
        z = pc[:, 2]
        front = z > min_depth
        inv_z = 1.0 / np.where(front, z, 1.0)
        K = self.K
        u = (K[0, 0] * pc[:, 0] + K[0, 1] * pc[:, 1]) * inv_z + K[0, 2]
        v = K[1, 1] * pc[:, 1] * inv_z + K[1, 2]
        w, h = self.size
        inside = front & (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)
        return Projection(pc, u, v, inside)


def pixel_index(uv: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) int64 of the pixels containing ``uv`` (nearest pixel centre), clipped to the image."""
    w, h = size
    cols = np.clip(np.floor(uv[:, 0] + 0.5).astype(np.int64), 0, w - 1)
    rows = np.clip(np.floor(uv[:, 1] + 0.5).astype(np.int64), 0, h - 1)
    return rows, cols


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, C) float64 bilinear samples of ``image`` at ``uv``; coordinates are clamped to the pixel centres."""
    h, w = image.shape[:2]
    u = np.clip(uv[:, 0], 0.0, w - 1.0)
    v = np.clip(uv[:, 1], 0.0, h - 1.0)
    u0 = np.minimum(np.floor(u).astype(np.int64), w - 2) if w > 1 else np.zeros(len(u), np.int64)
    v0 = np.minimum(np.floor(v).astype(np.int64), h - 2) if h > 1 else np.zeros(len(v), np.int64)
    u1 = np.minimum(u0 + 1, w - 1)
    v1 = np.minimum(v0 + 1, h - 1)
    fu = (u - u0)[:, None]
    fv = (v - v0)[:, None]
    img = image.reshape(h, w, -1)

    def at(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return img[rows, cols].astype(np.float64)

    top = at(v0, u0) * (1 - fu) + at(v0, u1) * fu
    bottom = at(v1, u0) * (1 - fu) + at(v1, u1) * fu
    return top * (1 - fv) + bottom * fv

__all__ = [
    "PinholeView",
    "Projection",
    "horizontal_fov_deg",
    "pixel_index",
    "sample_bilinear",
    "scale_intrinsics",
    "transform_points",
]
