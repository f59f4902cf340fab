"""Colour standardisation removes per-channel gain and offset; lighting jitter changes only colours, as drawn."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from gspr.gdg.augment import rotate_rows_z
from gspr.gdg.model import GDGModel
from gspr.gdg.photometric import (DC_COLUMNS, STANDARD_MEAN, STANDARD_STD, LightingJitter, jitter_lighting,
                                  standardize_colors)
from gspr.mgs.raster.sh import SH_C0
from gspr.mgs.scene import ROW_WIDTH, SH_COEFFS
from .conftest import TINY

SH_COLUMNS = slice(10, 10 + 3 * SH_COEFFS)


def _rows(batch: int = 2, n: int = 256, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(batch, n, ROW_WIDTH))
    rows[..., :2] *= 20.0  # metres around the key frame
    return torch.from_numpy(rows).double()


def _colours(rows: torch.Tensor) -> torch.Tensor:
    return 0.5 + SH_C0 * rows[..., DC_COLUMNS]


def _relit(rows: torch.Tensor, gain: list[float], offset: list[float]) -> torch.Tensor:
    """Each channel's colour c -> gain * c + offset, its higher SH bands times gain."""
    out = rows.clone()
    for ch, column in enumerate(DC_COLUMNS):
        block = slice(10 + ch * SH_COEFFS, 10 + (ch + 1) * SH_COEFFS)
        out[..., block] = rows[..., block] * gain[ch]
        out[..., column] = (gain[ch] * (0.5 + SH_C0 * rows[..., column]) + offset[ch] - 0.5) / SH_C0
    return out


def test_standardised_colours_have_the_fixed_mean_and_spread():
    colours = _colours(standardize_colors(_rows()))
    assert torch.allclose(colours.mean(dim=1), torch.full((2, 3), STANDARD_MEAN, dtype=torch.double))
    assert torch.allclose(colours.std(dim=1, correction=0), torch.full((2, 3), STANDARD_STD, dtype=torch.double))


def test_standardisation_removes_a_per_channel_gain_and_offset():
    rows = _rows()
    relit = _relit(rows, gain=[0.2, 0.3, 0.15], offset=[0.05, -0.02, 0.1])  # a dark, blue-tinted night
    assert not torch.allclose(rows, relit)
    assert torch.allclose(standardize_colors(relit), standardize_colors(rows), atol=1e-10)


def test_standardisation_leaves_geometry_alone_and_commutes_with_a_turn():
    rows = _rows()
    out = standardize_colors(rows)
    untouched = [c for c in range(ROW_WIDTH) if not 10 <= c < 10 + 3 * SH_COEFFS]
    assert torch.equal(out[..., untouched], rows[..., untouched])
    assert torch.allclose(standardize_colors(rotate_rows_z(rows, 1.1)), rotate_rows_z(out, 1.1), atol=1e-10)


def test_a_flat_colour_cloud_stays_finite():
    rows = _rows()
    rows[..., DC_COLUMNS] = 0.3
    out = standardize_colors(rows)
    assert torch.isfinite(out).all()
    assert torch.allclose(_colours(out), torch.full_like(_colours(out), STANDARD_MEAN))


def test_colour_standardising_model_gives_a_relit_cloud_the_same_descriptor():
    rows = _rows(seed=3).float()
    relit = _relit(rows.double(), gain=[0.25, 0.25, 0.2], offset=[0.02, 0.02, 0.05]).float()
    torch.manual_seed(0)
    plain = GDGModel(dataclasses.replace(TINY, pool_draws=2))
    normed = plain.with_settings(color_norm=True)
    assert np.abs(plain.describe(rows) - plain.describe(relit)).max() > 1e-3  # the relighting matters...
    np.testing.assert_allclose(normed.describe(rows), normed.describe(relit), atol=1e-5)  # ...unless standardised


def _plain_jitter(**changes) -> LightingJitter:
    """A jitter that does nothing unless ``changes`` say so."""
    base = dict(gamma=(1.0, 1.0), exposure=(1.0, 1.0), white_balance=0.0, falloff_probability=0.0,
                haze=(0.0, 0.0))
    return LightingJitter(**{**base, **changes})


def test_jitter_is_reproducible_and_changes_only_colours():
    rows = _rows()
    a = jitter_lighting(rows, np.random.default_rng(5))
    assert torch.equal(a, jitter_lighting(rows, np.random.default_rng(5)))
    assert not torch.allclose(a, jitter_lighting(rows, np.random.default_rng(6)))
    untouched = [c for c in range(ROW_WIDTH) if not 10 <= c < 10 + 3 * SH_COEFFS]
    assert torch.equal(a[..., untouched], rows[..., untouched])
    assert not torch.allclose(a[..., SH_COLUMNS], rows[..., SH_COLUMNS])


def test_jitter_exposure_and_haze_act_as_drawn():
    rows = _rows()
    rows[..., DC_COLUMNS] = rows[..., DC_COLUMNS].clamp(-1.7, 1.7)  # colours within [0, 1]: gamma 1 is exact
    identity = jitter_lighting(rows, np.random.default_rng(0), _plain_jitter())
    assert torch.allclose(identity, rows)
    dark = jitter_lighting(rows, np.random.default_rng(0), _plain_jitter(exposure=(0.25, 0.25)))
    assert torch.allclose(_colours(dark), 0.25 * _colours(rows))
    assert torch.allclose(dark[..., 11:26], 0.25 * rows[..., 11:26])  # red's higher bands scale alike
    hazy = jitter_lighting(rows, np.random.default_rng(0), _plain_jitter(haze=(0.5, 0.5), haze_level=(0.6, 0.6)))
    assert torch.allclose(_colours(hazy), 0.5 * _colours(rows) + 0.3)


def test_jitter_falloff_darkens_far_rows_more():
    rows = _rows()
    rows[..., DC_COLUMNS] = 1.0  # one colour everywhere
    lit = jitter_lighting(rows, np.random.default_rng(0), _plain_jitter(falloff_probability=1.0,
                                                                        falloff_m=(10.0, 10.0)))
    radius = rows[..., :2].norm(dim=-1)
    colour = _colours(lit)[..., 0]
    near, far = colour[radius < 5], colour[radius > 30]
    assert near.min() > far.max()
    assert torch.allclose(colour, _colours(rows)[..., 0] / (1 + (radius / 10.0) ** 2))


@pytest.mark.parametrize("bad", [dict(gamma=(0.0, 1.0)), dict(exposure=(2.0, 1.0)), dict(haze=(0.0, 1.0)),
                                 dict(falloff_probability=1.5), dict(white_balance=-0.1)])
def test_bad_jitter_ranges_are_named(bad):
    field = next(iter(bad))
    with pytest.raises(ValueError, match=field):
        LightingJitter(**bad)


def test_wrong_row_width_is_refused():
    with pytest.raises(ValueError, match="rows"):
        standardize_colors(torch.zeros(2, 8, 12))
    with pytest.raises(ValueError, match="rows"):
        jitter_lighting(torch.zeros(8, ROW_WIDTH), np.random.default_rng(0))
