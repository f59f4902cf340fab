"""Yaw augmentation acts on voxel rows exactly as rotating the scene's Gaussians would."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gspr.gdg.augment import rotate_rows_z
from gspr.mgs.raster.sh import sh_basis
from gspr.mgs.scene import ROW_WIDTH, GaussianScene


def _rows(n: int = 64, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, ROW_WIDTH)).astype(np.float32)


def _turn(rows: np.ndarray, angle: float) -> np.ndarray:
    return rotate_rows_z(torch.from_numpy(rows).double(), angle).float().numpy()


def _rot_z(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


@pytest.mark.parametrize("angle", [0.3, np.pi, -2.0])
def test_rotation_matches_turning_the_gaussians(angle: float) -> None:
    rows = _rows()
    before, after = GaussianScene.from_rows(rows), GaussianScene.from_rows(_turn(rows, angle))
    r = _rot_z(angle)
    np.testing.assert_allclose(after.means, before.means @ r.T, atol=1e-5)
    np.testing.assert_array_equal(after.log_scales, before.log_scales)
    np.testing.assert_array_equal(after.opacity_logits, before.opacity_logits)
    for q0, q1 in zip(before.quats, after.quats):
        np.testing.assert_allclose(_quat_matrix(q1), r @ _quat_matrix(q0), atol=1e-5)
    # colour seen along R d after the turn equals the colour seen along d before it
    dirs = np.random.default_rng(1).normal(size=(len(rows), 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    basis_before = sh_basis(torch.from_numpy(dirs), 3).numpy()
    basis_after = sh_basis(torch.from_numpy(dirs @ r.T), 3).numpy()
    colour_before = np.einsum("nk,nkc->nc", basis_before, before.sh)
    colour_after = np.einsum("nk,nkc->nc", basis_after, after.sh)
    np.testing.assert_allclose(colour_after, colour_before, atol=1e-4)
    assert not np.allclose(after.sh[:, 1:], before.sh[:, 1:])  # the higher bands did turn


def test_rotations_compose_and_invert() -> None:
    rows = _rows(seed=2)
    np.testing.assert_allclose(_turn(_turn(rows, 0.7), -0.7), rows, atol=1e-5)
    np.testing.assert_allclose(_turn(_turn(rows, 0.4), 0.9), _turn(rows, 1.3), atol=1e-5)
    np.testing.assert_allclose(_turn(rows, 2 * np.pi)[:, :6], rows[:, :6], atol=1e-5)


def test_one_angle_per_cloud() -> None:
    batch = torch.from_numpy(np.stack([_rows(seed=3), _rows(seed=4)]))
    angles = torch.tensor([0.5, -1.5])
    turned = rotate_rows_z(batch, angles)
    for b in range(2):
        torch.testing.assert_close(turned[b], rotate_rows_z(batch[b], float(angles[b])))


def test_rejects_wrong_width() -> None:
    with pytest.raises(ValueError, match="rows"):
        rotate_rows_z(torch.zeros(3, 58), 0.1)
