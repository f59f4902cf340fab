"""Lighting on voxel rows: per-cloud colour standardisation (a model input step) and lighting jitter (training).

A scene's Gaussians take their colours from the photometric fit, so the same street fitted at night, in rain
or in fog gives other colours: darker and warmer under headlights and street lamps, greyer and flatter in haze.
The held-out towns' night drives sit far outside the training conditions (mean fitted colour 0.12-0.15 per
channel against 0.27-0.57 for day, dusk and fog), and that is where the four-town descriptor (v2) missed
places Scan Context found. Two remedies, off by default (the shipped model was trained with the jitter;
standardisation cost recall; docs/evaluation.md, "Lighting"), each on the 59 raw values of a voxel row (the SH
block is channel-major, 16 coefficients of R, then G, then B; colour = 0.5 + C0 * DC, as in 3D-GS):

- :func:`standardize_colors` maps each cloud's DC colours, per channel, to a fixed mean and spread and scales
  the higher SH bands by the same factor. Any per-channel gain and offset of the colours (exposure, white
  balance, uniform haze) then leaves the rows unchanged (``ModelConfig.color_norm``).
- :func:`jitter_lighting` gives each training cloud a random lighting change: gamma, exposure, white balance,
  sometimes a headlight-like fall-off with distance, and haze (``TrainConfig.lighting``). It also covers what
  standardisation cannot, the non-uniform changes.

Voxel rows are means of Gaussians' rows. Standardisation is affine per channel, so it commutes with the means
(and with :func:`gspr.gdg.augment.rotate_rows_z`, which mixes SH terms only within a channel); the jitter's
gamma and fall-off are not, which is acceptable for an augmentation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from gspr.gdg.config import FEATURE_GROUPS
from gspr.mgs.raster.sh import SH_C0
from gspr.mgs.scene import ROW_WIDTH, SH_COEFFS

#: columns of the three DC terms (R, G, B), each the first of its channel's SH_COEFFS columns
DC_COLUMNS = [FEATURE_GROUPS["sh"][0] + c * SH_COEFFS for c in range(3)]
#: colour mean and spread a standardised cloud gets: about the training towns' day values, so the network
#: sees inputs of the usual size
STANDARD_MEAN, STANDARD_STD = 0.4, 0.2
#: smallest colour spread divided by (a cloud of one flat colour keeps its values instead of blowing up)
_MIN_STD = 1e-3


def _check(rows: Tensor) -> None:
    if rows.ndim < 2 or rows.shape[-1] != ROW_WIDTH:
        raise ValueError(f"rows: expected (..., N, {ROW_WIDTH}), got {tuple(rows.shape)}")


def _recolour(rows: Tensor, change: Callable[[int, Tensor], tuple[Tensor, Tensor]]) -> Tensor:
    """``rows`` with each channel's colours changed: ``change(channel, colour)`` gets the (..., N) DC colours and
    returns the new ones and the factor (broadcastable to them) that scales the channel's higher SH bands."""
    out = rows.clone()
    for channel, column in enumerate(DC_COLUMNS):
        colour, factor = change(channel, 0.5 + SH_C0 * rows[..., column])
        block = slice(column, column + SH_COEFFS)
        out[..., block] = rows[..., block] * factor.unsqueeze(-1)
        out[..., column] = (colour - 0.5) / SH_C0
    return out


def standardize_colors(rows: Tensor) -> Tensor:
    """(..., N, 59) rows with each cloud's colours standardised per channel over its N rows: DC colour mean
    ``STANDARD_MEAN`` and standard deviation ``STANDARD_STD``; the channel's higher bands scaled alike."""
    _check(rows)

    def standardise(_: int, colour: Tensor) -> tuple[Tensor, Tensor]:
        mean = colour.mean(dim=-1, keepdim=True)
        factor = STANDARD_STD / colour.std(dim=-1, keepdim=True, correction=0).clamp_min(_MIN_STD)
        return (colour - mean) * factor + STANDARD_MEAN, factor

    return _recolour(rows, standardise)


@dataclass(frozen=True)
class LightingJitter:
    """Ranges of the random lighting change of one training cloud (colours in [0, 1] display units).

    Order: gamma, then exposure x white balance x fall-off, then haze. The ranges span the simulator's
    conditions and beyond (night's exposure and headlights, fog's grey veil) without copying any one of them.
    """

    gamma: tuple[float, float] = (0.7, 1.5)  # c -> c ** gamma (tone curve)
    exposure: tuple[float, float] = (0.2, 1.5)  # global gain, drawn log-uniform
    white_balance: float = 0.2  # per-channel gain exp(U(-x, x))
    falloff_probability: float = 0.3  # share of clouds lit like headlights: gain 1 / (1 + (r / L)^2)
    falloff_m: tuple[float, float] = (8.0, 30.0)  # L, drawn uniform
    haze: tuple[float, float] = (0.0, 0.5)  # weight a of c -> (1 - a) c + a h
    haze_level: tuple[float, float] = (0.4, 0.8)  # grey level h of the haze

    def __post_init__(self) -> None:
        pairs = {"gamma": self.gamma, "exposure": self.exposure, "falloff_m": self.falloff_m,
                 "haze": self.haze, "haze_level": self.haze_level}
        for name, (lo, hi) in pairs.items():
            if not 0 <= lo <= hi:
                raise ValueError(f"LightingJitter.{name}: expected 0 <= low <= high, got ({lo}, {hi})")
        if self.gamma[0] <= 0 or self.exposure[0] <= 0 or self.falloff_m[0] <= 0:
            raise ValueError("LightingJitter.gamma, exposure and falloff_m must be positive")
        if self.haze[1] >= 1:
            raise ValueError(f"LightingJitter.haze: the weight must stay below 1, got {self.haze}")
        if not 0 <= self.falloff_probability <= 1 or self.white_balance < 0:
            raise ValueError("LightingJitter.falloff_probability must be in [0, 1] and white_balance >= 0")


def jitter_lighting(rows: Tensor, rng: np.random.Generator, jitter: LightingJitter = LightingJitter()) -> Tensor:
    """(B, N, 59) rows with one random lighting change per cloud drawn from ``rng``; only SH columns change.

    The higher SH bands (view-dependent colour) are scaled by the change's gain, as a gain would scale them.
    """
    _check(rows)
    if rows.ndim != 3:
        raise ValueError(f"rows: expected (B, N, {ROW_WIDTH}), got {tuple(rows.shape)}")
    b = rows.shape[0]

    def draw(shape, bounds, log: bool = False) -> Tensor:
        lo, hi = (np.log(bounds[0]), np.log(bounds[1])) if log else bounds
        values = rng.uniform(lo, hi, shape)
        return torch.from_numpy(np.exp(values) if log else values).to(rows)

    gamma = draw((b, 1), jitter.gamma)
    gain = draw((b, 1), jitter.exposure, log=True)
    balance = draw((b, 3), (-jitter.white_balance, jitter.white_balance)).exp()
    lit = torch.from_numpy(rng.random((b, 1)) < jitter.falloff_probability).to(rows)
    falloff_m = draw((b, 1), jitter.falloff_m)
    haze, level = draw((b, 1), jitter.haze), draw((b, 1), jitter.haze_level)

    radius = rows[..., :2].norm(dim=-1)  # (B, N): distance from the window's key frame
    falloff = lit / (1 + (radius / falloff_m) ** 2) + (1 - lit)

    def relight(channel: int, colour: Tensor) -> tuple[Tensor, Tensor]:
        scale = (1 - haze) * gain * balance[:, channel:channel + 1] * falloff  # (B, N)
        return scale * colour.clamp_min(0.0) ** gamma + haze * level, scale

    return _recolour(rows, relight)
