"""Real spherical harmonics colour evaluation in the 3D-GS convention (degrees 0-3)."""

from __future__ import annotations

import torch
from torch import Tensor

#: SH basis constants of the 3D-GS CUDA rasteriser (real SH, its sign convention).
SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
    -0.4570457994644658, 1.445305721320277, -0.5900435899266435,
)
MAX_DEGREE = 3


def sh_basis(dirs: Tensor, degree: int) -> Tensor:
    """(N, 3) unit directions -> (N, (degree + 1)^2) basis values."""
    x, y, z = dirs.unbind(-1)
    out = [torch.full_like(x, SH_C0)]
    if degree >= 1:
        out += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out += [
            SH_C2[0] * xy, SH_C2[1] * yz, SH_C2[2] * (2 * zz - xx - yy), SH_C2[3] * xz, SH_C2[4] * (xx - yy),
        ]
    if degree >= 3:
        out += [
            SH_C3[0] * y * (3 * xx - yy), SH_C3[1] * xy * z, SH_C3[2] * y * (4 * zz - xx - yy),
            SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy), SH_C3[4] * x * (4 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy), SH_C3[6] * x * (xx - 3 * yy),
        ]
    return torch.stack(out, dim=-1)


def sh_to_rgb(sh: Tensor, dirs: Tensor | None, degree: int) -> Tensor:
    """RGB of (N, d, 3) SH coefficients seen along (N, 3) unit view directions (Gaussian minus camera centre).

    As in 3D-GS: rgb = sum_k sh_k Y_k(dir) + 0.5, clamped at 0. ``dirs`` may be None at degree 0, where the colour
    does not depend on the view.
    """
    if not 0 <= degree <= MAX_DEGREE:
        raise ValueError(f"degree must be in [0, {MAX_DEGREE}], got {degree}")
    if sh.ndim != 3 or sh.shape[2] != 3:
        raise ValueError(f"sh must be (N, d, 3), got {tuple(sh.shape)}")
    n_basis = (degree + 1) ** 2
    if sh.shape[1] < n_basis:
        raise ValueError(f"sh has {sh.shape[1]} coefficients per channel, degree {degree} needs {n_basis}")
    if degree == 0:
        return torch.clamp_min(SH_C0 * sh[:, 0] + 0.5, 0.0)
    if dirs is None or dirs.shape != (sh.shape[0], 3):
        raise ValueError(f"dirs must be (N, 3) = ({sh.shape[0]}, 3) for degree {degree}")
    basis = sh_basis(dirs, degree)
    return torch.clamp_min(torch.einsum("nk,nkc->nc", basis, sh[:, :n_basis]) + 0.5, 0.0)
