"""Opacity jitter on voxel rows (training): a random strength of the photometric fit's opacity change.

Every Gaussian starts at opacity 0.1 (``gspr.mgs.fit.INIT_OPACITY``) and the 400-iteration fit moves it. How
far depends on the drive's conditions: in the training towns' day, dusk and fog the fitted scenes end with a
mean opacity logit 0.2-0.6 above the start, but in rain it stays at the start (``bench/scene_conditions.py``,
docs/evaluation.md), so a rain query reaches the network with opacities it never saw in training.
:func:`jitter_opacity` gives each training cloud a random strength ``lam`` of that change,
``o -> o0 + lam * (o - o0)`` on the opacity logit column with ``o0`` the start: 1 keeps the fit, 0 is the
prior alone, below 0 reverses it. The map is affine, so it commutes with the voxel means, as if the fit itself
had moved the Gaussians' opacities less.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from gspr.gdg.config import FEATURE_GROUPS
from gspr.mgs.fit import INIT_OPACITY
from gspr.mgs.scene import ROW_WIDTH

OPACITY_COLUMN = FEATURE_GROUPS["opacity"][0]
#: the logit every Gaussian starts the fit at
START_LOGIT = float(np.log(INIT_OPACITY / (1 - INIT_OPACITY)))


@dataclass(frozen=True)
class OpacityJitter:
    """Share of training clouds jittered and the range of ``lam``, drawn uniform per cloud."""

    probability: float = 0.5
    strength: tuple[float, float] = (-0.25, 1.0)

    def __post_init__(self) -> None:
        if not 0 <= self.probability <= 1:
            raise ValueError(f"OpacityJitter.probability must be in [0, 1], got {self.probability}")
        lo, hi = self.strength
        if not lo <= hi:
            raise ValueError(f"OpacityJitter.strength: expected low <= high, got {self.strength}")


def jitter_opacity(rows: Tensor, rng: np.random.Generator, jitter: OpacityJitter = OpacityJitter()) -> Tensor:
    """(B, N, 59) rows with the opacity change of a random share of the clouds scaled by a random ``lam``;
    only the opacity column changes."""
    if rows.ndim != 3 or rows.shape[-1] != ROW_WIDTH:
        raise ValueError(f"rows: expected (B, N, {ROW_WIDTH}), got {tuple(rows.shape)}")
    b = rows.shape[0]
    chosen = rng.random(b) < jitter.probability
    lam = np.where(chosen, rng.uniform(*jitter.strength, b), 1.0)
    lam_t = torch.from_numpy(lam).to(rows).unsqueeze(-1)  # (B, 1), broadcast over a cloud's rows
    out = rows.clone()
    out[..., OPACITY_COLUMN] = START_LOGIT + lam_t * (rows[..., OPACITY_COLUMN] - START_LOGIT)
    return out
