"""GaussianScene: the output of MGS fitting and the input of the descriptor.

Parameters are stored raw, as 3D Gaussian Splatting optimises and saves them (log-scales, unnormalised
quaternions, SH coefficients, opacity logits), because GSPR's descriptor consumes them raw (no activation,
no normalisation of its 59 per-Gaussian values).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: SH coefficients per colour channel at degree 3 (the 3D-GS default; only the DC term moves in 400 iterations).
SH_COEFFS = 16
#: width of one descriptor input row: xyz 3 + log-scale 3 + quaternion 4 + SH 48 + opacity 1.
ROW_WIDTH = 59


@dataclass
class GaussianScene:
    means: np.ndarray  # (N, 3) float32, current-frame ego coordinates
    log_scales: np.ndarray  # (N, 3) float32
    quats: np.ndarray  # (N, 4) float32, (w, x, y, z), unnormalised
    sh: np.ndarray  # (N, 16, 3) float32, sh[:, 0] is the DC term
    opacity_logits: np.ndarray  # (N,) float32

    def __len__(self) -> int:
        return int(self.means.shape[0])

    def rows(self) -> np.ndarray:
        """(N, 59) float32 rows in GSPR's order: xyz, log-scale, quaternion, SH per colour channel
        (DC then the 15 higher-order terms), opacity logit."""
        sh_per_channel = np.transpose(self.sh, (0, 2, 1)).reshape(len(self), 3 * SH_COEFFS)
        return np.concatenate(
            [self.means, self.log_scales, self.quats, sh_per_channel, self.opacity_logits[:, None]], axis=1
        ).astype(np.float32)

    @staticmethod
    def from_rows(rows: np.ndarray) -> "GaussianScene":
        rows = np.asarray(rows, dtype=np.float32)
        if rows.ndim != 2 or rows.shape[1] != ROW_WIDTH:
            raise ValueError(f"rows must be (N, {ROW_WIDTH}), got {rows.shape}")
        sh = rows[:, 10:58].reshape(-1, 3, SH_COEFFS).transpose(0, 2, 1)
        return GaussianScene(rows[:, :3].copy(), rows[:, 3:6].copy(), rows[:, 6:10].copy(), sh.copy(), rows[:, 58].copy())
