"""Descriptor bytes <-> arrays, and poses <-> the stored row-major list: one definition for every module."""

from __future__ import annotations

import numpy as np

DESCRIPTOR_DTYPE = np.dtype("<f4")
#: a descriptor whose norm is below this cannot be normalised and is rejected.
MIN_NORM = 1e-12


def descriptor_to_bytes(v: np.ndarray) -> bytes:
    return np.ascontiguousarray(v, dtype=DESCRIPTOR_DTYPE).tobytes()


def descriptor_from_bytes(data: bytes) -> np.ndarray:
    return np.frombuffer(data, dtype=DESCRIPTOR_DTYPE).astype(np.float32)


def stack_descriptors(blobs: list[bytes], dim: int) -> np.ndarray:
    if not blobs:
        return np.zeros((0, dim), dtype=np.float32)
    return np.frombuffer(b"".join(blobs), dtype=DESCRIPTOR_DTYPE).reshape(len(blobs), dim).astype(np.float32)


def l2_normalised(v: np.ndarray) -> np.ndarray | None:
    """``v / |v|``, or None when v has no direction (zero or not finite)."""
    v = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < MIN_NORM:
        return None
    return (v / n).astype(np.float32)


def pose_to_list(T: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(T, dtype=np.float64).reshape(16)]


def pose_from_list(values: list[float]) -> np.ndarray:
    return np.asarray(values, dtype=np.float64).reshape(4, 4)
