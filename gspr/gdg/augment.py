"""Rotation of voxel rows about the vertical axis: training augmentation and heading pooling.

A vehicle revisits a place facing any way (the reversed drives of the synthetic towns, junctions), but the
descriptor network sees absolute xyz through its positional MLP and direction-dependent 3D-GCN kernels, so it is
not yaw-invariant by construction. Two uses: a random yaw per training cloud (``TrainConfig.augment_yaw_deg``)
and the descriptor pooled over evenly spaced headings (``ModelConfig.headings``).

The rotation acts on the 59 raw values exactly as rotating the scene's Gaussians would (a voxel row is a mean
of Gaussians' rows and the action is linear): xyz turns, the quaternion is left-multiplied by the yaw
quaternion, log-scales and opacity are unchanged, and each SH band's (m, -m) pair turns by m times the angle.
Only the voxel partition is not redone, so a rotated cloud equals the voxelisation of the rotated scene up to
which Gaussians shared a cell.
"""

from __future__ import annotations

import torch
from torch import Tensor

from gspr.mgs.scene import ROW_WIDTH, SH_COEFFS

_QUAT, _SH = 6, 10
_SH_DEGREE = 3
#: (m, index of +m, index of -m) for every band l >= 1 of one colour channel (3D-GS order l^2 + l + m)
_SH_PAIRS = [(m, l * l + l + m, l * l + l - m) for l in range(1, _SH_DEGREE + 1) for m in range(1, l + 1)]


def rotate_rows_z(rows: Tensor, angle_rad: Tensor | float) -> Tensor:
    """(..., N, 59) voxel rows turned by ``angle_rad`` about +z (counter-clockwise seen from above); the angle is
    a scalar or one per cloud (shape ``rows.shape[:-2]``)."""
    if rows.ndim < 2 or rows.shape[-1] != ROW_WIDTH:
        raise ValueError(f"rows: expected (..., N, {ROW_WIDTH}), got {tuple(rows.shape)}")
    a = torch.as_tensor(angle_rad, dtype=rows.dtype, device=rows.device)
    a = a.reshape(*a.shape, 1).expand(*rows.shape[:-2], 1)  # one angle per cloud, broadcast over its rows
    c, s = torch.cos(a), torch.sin(a)
    out = rows.clone()
    x, y = rows[..., 0], rows[..., 1]
    out[..., 0], out[..., 1] = c * x - s * y, s * x + c * y
    # q' = (cos a/2, 0, 0, sin a/2) * q, quaternions stored (w, x, y, z)
    ch, sh = torch.cos(a / 2), torch.sin(a / 2)
    w, qx, qy, qz = (rows[..., _QUAT + i] for i in range(4))
    out[..., _QUAT], out[..., _QUAT + 1] = ch * w - sh * qz, ch * qx - sh * qy
    out[..., _QUAT + 2], out[..., _QUAT + 3] = ch * qy + sh * qx, ch * qz + sh * w
    # SH rows are channel-major (16 coefficients of R, then G, then B). A band's +m term goes as cos(m phi) and
    # its -m term as sin(m phi) with the same constant in 3D-GS's convention, so f(phi - a) mixes each pair.
    for m, pos, neg in _SH_PAIRS:
        cm, sm = torch.cos(m * a), torch.sin(m * a)
        for channel in range(3):
            p, n = _SH + channel * SH_COEFFS + pos, _SH + channel * SH_COEFFS + neg
            out[..., p] = cm * rows[..., p] - sm * rows[..., n]
            out[..., n] = sm * rows[..., p] + cm * rows[..., n]
    return out
