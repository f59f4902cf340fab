"""Opacity jitter: only the opacity column changes, by one strength per cloud, and the prior's start is fixed."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gspr.gdg.opacity import OPACITY_COLUMN, START_LOGIT, OpacityJitter, jitter_opacity
from gspr.mgs.fit import init_scene
from gspr.mgs.scene import ROW_WIDTH


def _rows(batch: int = 6, n: int = 128, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(batch, n, ROW_WIDTH))
    rows[..., OPACITY_COLUMN] = START_LOGIT + rng.uniform(0.0, 1.5, (batch, n))  # fitted above the start
    return torch.from_numpy(rows).double()


def test_start_logit_is_the_fits_initial_opacity():
    points = np.random.default_rng(0).normal(size=(20, 3))
    scene = init_scene(points, np.full_like(points, 0.5))
    np.testing.assert_allclose(scene.opacity_logits, START_LOGIT, atol=1e-6)


def test_each_cloud_gets_one_strength_in_range_and_other_columns_stay():
    rows = _rows()
    out = jitter_opacity(rows, np.random.default_rng(3), OpacityJitter(probability=1.0, strength=(-0.25, 1.0)))
    torch.testing.assert_close(out[..., :OPACITY_COLUMN], rows[..., :OPACITY_COLUMN], rtol=0, atol=0)
    lam = (out[..., OPACITY_COLUMN] - START_LOGIT) / (rows[..., OPACITY_COLUMN] - START_LOGIT)  # (B, N)
    torch.testing.assert_close(lam, lam[:, :1].expand_as(lam))  # one strength per cloud
    assert ((lam[:, 0] >= -0.25) & (lam[:, 0] <= 1.0)).all()
    assert lam[:, 0].std() > 0.1  # drawn, not fixed


def test_strength_zero_is_the_prior_and_one_or_no_draw_keeps_the_fit():
    rows = _rows()
    prior = jitter_opacity(rows, np.random.default_rng(0), OpacityJitter(probability=1.0, strength=(0.0, 0.0)))
    torch.testing.assert_close(prior[..., OPACITY_COLUMN], torch.full_like(prior[..., OPACITY_COLUMN], START_LOGIT))
    for jitter in (OpacityJitter(probability=1.0, strength=(1.0, 1.0)), OpacityJitter(probability=0.0)):
        torch.testing.assert_close(jitter_opacity(rows, np.random.default_rng(0), jitter), rows, rtol=0, atol=0)


def test_probability_sets_the_share_of_clouds_changed():
    rows = _rows(batch=400, n=4)
    out = jitter_opacity(rows, np.random.default_rng(1), OpacityJitter(probability=0.5))
    changed = (out[..., OPACITY_COLUMN] != rows[..., OPACITY_COLUMN]).any(dim=-1).double().mean()
    assert 0.4 < changed < 0.6


def test_jitter_commutes_with_voxel_means():
    # the change is affine per cloud, so jittering a voxel's mean equals the mean of its jittered members
    rows = _rows(batch=3, n=64)
    jitter = OpacityJitter(probability=1.0)
    means = rows.reshape(3, 16, 4, ROW_WIDTH).mean(dim=2)
    a = jitter_opacity(means, np.random.default_rng(5), jitter)
    b = jitter_opacity(rows, np.random.default_rng(5), jitter).reshape(3, 16, 4, ROW_WIDTH).mean(dim=2)
    torch.testing.assert_close(a, b)


@pytest.mark.parametrize("bad", [dict(probability=1.5), dict(probability=-0.1), dict(strength=(1.0, 0.5))])
def test_bad_settings_are_refused(bad):
    with pytest.raises(ValueError, match="OpacityJitter"):
        OpacityJitter(**bad)


def test_rows_of_the_wrong_shape_are_refused():
    with pytest.raises(ValueError, match="rows"):
        jitter_opacity(torch.zeros(5, ROW_WIDTH), np.random.default_rng(0))
