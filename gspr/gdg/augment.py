"""Training-time augmentation of voxel rows: rotation about the vertical axis.

A vehicle revisits a place facing any way (the reversed drives of the synthetic towns, junctions), but the
descriptor network sees absolute xyz through its positional MLP and direction-dependent 3D-GCN kernels, so it is
not yaw-invariant by construction. Rotating each training cloud by its own random yaw teaches the invariance
from data instead of needing revisits at every heading. The paper trains without it (METHOD.md 2 lists none).

The rotation acts on the 59 raw values exactly as rotating the scene's Gaussians would (a voxel row is a mean
of Gaussians' rows and the action is linear): xyz turns, the quaternion is left-multiplied by the yaw
quaternion, log-scales and opacity are unchanged, and each SH band's (m, -m) pair turns by m times the angle.
Only the voxel partition is not redone, so a rotated cloud equals the voxelisation of the rotated scene up to
which Gaussians shared a cell.
"""

from __future__ import annotations

import numpy as np

from gspr.mgs.scene import ROW_WIDTH, SH_COEFFS

_XYZ, _QUAT, _SH = slice(0, 3), slice(6, 10), slice(10, 10 + 3 * SH_COEFFS)
_SH_DEGREE = 3


def _sh_pairs() -> list[tuple[int, int, int]]:
    """(m, index of +m, index of -m) for every band l >= 1 of one colour channel (3D-GS order l^2 + l + m)."""
    return [(m, l * l + l + m, l * l + l - m) for l in range(1, _SH_DEGREE + 1) for m in range(1, l + 1)]


def rotate_rows_z(rows: np.ndarray, angle_rad: float) -> np.ndarray:
    """(N, 59) voxel rows of a scene rotated by ``angle_rad`` about +z (counter-clockwise seen from above)."""
    rows = np.asarray(rows, dtype=np.float32)
    if rows.ndim != 2 or rows.shape[1] != ROW_WIDTH:
        raise ValueError(f"rows: expected (N, {ROW_WIDTH}), got {rows.shape}")
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    out = rows.copy()
    x, y = rows[:, 0], rows[:, 1]
    out[:, 0], out[:, 1] = c * x - s * y, s * x + c * y
    # q' = (cos a/2, 0, 0, sin a/2) * q, quaternions stored (w, x, y, z)
    ch, sh = np.cos(angle_rad / 2), np.sin(angle_rad / 2)
    w, qx, qy, qz = (rows[:, _QUAT.start + i] for i in range(4))
    out[:, _QUAT] = np.stack([ch * w - sh * qz, ch * qx - sh * qy, ch * qy + sh * qx, ch * qz + sh * w], axis=1)
    # SH rows are channel-major (16 coefficients of R, then G, then B). A band's +m term goes as cos(m phi) and
    # its -m term as sin(m phi) with the same constant in 3D-GS's convention, so f(phi - a) mixes each pair.
    sh = rows[:, _SH].reshape(-1, 3, SH_COEFFS)
    sh_out = out[:, _SH].reshape(-1, 3, SH_COEFFS)
    for m, pos, neg in _sh_pairs():
        cm, sm = np.cos(m * angle_rad), np.sin(m * angle_rad)
        sh_out[:, :, pos] = cm * sh[:, :, pos] - sm * sh[:, :, neg]
        sh_out[:, :, neg] = sm * sh[:, :, pos] + cm * sh[:, :, neg]
    out[:, _SH] = sh_out.reshape(-1, 3 * SH_COEFFS)
    return out
