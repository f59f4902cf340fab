from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from gspr.gdg.augment import rotate_rows_z
from gspr.gdg.checkpoint import load_model, save_model
from gspr.gdg.config import ModelConfig, preset
from gspr.gdg.describe import describe_scene
from gspr.gdg.model import GDGModel, pc_normalize

from .conftest import TINY


def tiny_rows(b: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(b, TINY.points, 59)).astype(np.float32)
    rows[..., :3] *= 20.0
    return rows


def test_output_shape_unit_norm_and_deterministic():
    torch.manual_seed(0)
    model = GDGModel(TINY)
    rows = tiny_rows(3)
    a, b = model.describe(rows), model.describe(rows)
    assert a.shape == (3, 256) and a.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, rtol=1e-5)
    np.testing.assert_array_equal(a, b)
    assert model.training  # describe restores the mode it found


def test_descriptor_independent_of_batch_company():
    torch.manual_seed(0)
    model = GDGModel(TINY)
    rows = tiny_rows(3)
    alone = model.describe(rows[1:2])[0]
    np.testing.assert_allclose(model.describe(rows)[1], alone, atol=1e-5)
    np.testing.assert_allclose(model.describe(rows[::-1].copy())[1], alone, atol=1e-5)


def test_heading_pooling_makes_a_reversed_cloud_look_the_same():
    torch.manual_seed(0)
    plain = GDGModel(TINY)
    pooled = plain.with_settings(headings=2)  # same weights: pooling adds none
    rows = torch.from_numpy(tiny_rows(2, seed=5))
    back = rotate_rows_z(rows, torch.pi)
    a, b = pooled.describe(rows), pooled.describe(back)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(a, b, atol=3e-3)  # turning twice by pi is the identity up to float rounding
    # without pooling the turned cloud lands elsewhere; with it the two headings' descriptors are summed
    turned_gap = np.linalg.norm(plain.describe(rows) - plain.describe(back), axis=1)
    assert turned_gap.min() > 20 * np.abs(a - b).max()
    both = plain.describe(rows) + plain.describe(back)
    np.testing.assert_allclose(a, both / np.linalg.norm(both, axis=1, keepdims=True), atol=1e-4)
    with pytest.raises(ValueError, match="headings"):
        dataclasses.replace(TINY, headings=0)


def test_pool_draws_average_the_pooling_subsets():
    torch.manual_seed(0)
    one = GDGModel(TINY).eval()
    three = one.with_settings(pool_draws=3)
    rows = torch.from_numpy(tiny_rows(2, seed=9))
    with torch.no_grad():
        singles = [one._embed(rows, None, d) for d in range(8)]
        np.testing.assert_allclose(one.describe(rows), singles[0].numpy(), atol=1e-6)  # draw 0 is the 1-draw descriptor
        expected = torch.nn.functional.normalize(sum(singles[:3]), dim=1)
    np.testing.assert_allclose(three.describe(rows), expected.numpy(), atol=1e-5)
    # averaging shrinks the dependence on the subset: two disjoint 4-draw means sit closer than two single draws
    mean_a = torch.nn.functional.normalize(sum(singles[:4]), dim=1)
    mean_b = torch.nn.functional.normalize(sum(singles[4:]), dim=1)
    single_gap = np.mean([(singles[i] - singles[j]).norm(dim=1).mean().item() for i in range(8) for j in range(i)])
    assert (mean_a - mean_b).norm(dim=1).mean().item() < single_gap
    # training ignores the setting: one draw from the generator
    three.train()
    out = three(rows, torch.Generator().manual_seed(1))
    one.train()
    torch.testing.assert_close(out, one(rows, torch.Generator().manual_seed(1)))
    with pytest.raises(ValueError, match="pool_draws"):
        dataclasses.replace(TINY, pool_draws=0)


def test_feature_ablation_withholds_its_columns():
    torch.manual_seed(0)
    rows = tiny_rows(2, seed=7)
    other_sh = rows.copy()
    other_sh[..., 10:58] = np.random.default_rng(8).normal(size=other_sh[..., 10:58].shape)
    full = GDGModel(TINY)
    no_sh = full.with_settings(ablate=("sh",))
    assert np.abs(full.describe(rows) - full.describe(other_sh)).max() > 1e-3  # SH matters to the full model...
    np.testing.assert_array_equal(no_sh.describe(rows), no_sh.describe(other_sh))  # ...and not at all without it

    no_position = GDGModel(dataclasses.replace(TINY, ablate=("position", "opacity")))
    no_position.train()
    no_position(torch.from_numpy(rows), torch.Generator().manual_seed(0)).sum().backward()
    assert all(p.grad is None for p in no_position.position.parameters())
    assert all(p.grad is not None for p in no_position.conv1.parameters())
    with pytest.raises(ValueError, match="ablate"):
        dataclasses.replace(TINY, ablate=("colour",))


def test_training_mode_pooling_is_random_and_generator_seeded():
    torch.manual_seed(0)
    model = GDGModel(TINY).train()
    rows = torch.from_numpy(tiny_rows(1))
    with torch.no_grad():
        a = model(rows, torch.Generator().manual_seed(1))
        b = model(rows, torch.Generator().manual_seed(1))
        c = model(rows, torch.Generator().manual_seed(2))
    torch.testing.assert_close(a, b)
    assert (a - c).abs().max() > 1e-4


def test_fused_and_reference_models_agree():
    torch.manual_seed(0)
    fused = GDGModel(TINY)
    ref = GDGModel(dataclasses.replace(TINY, fused_conv=False))
    ref.load_state_dict(fused.state_dict())
    rows = tiny_rows(2)
    np.testing.assert_allclose(fused.describe(rows), ref.describe(rows), atol=1e-5)


def test_gspr_duplicates_rows():
    cfg = dataclasses.replace(TINY, points=128, copies=2)
    torch.manual_seed(0)
    model = GDGModel(cfg)
    assert model.describe(tiny_rows(1)[:, :128]).shape == (1, 256)
    with pytest.raises(ValueError, match="rows"):
        model.describe(tiny_rows(1))  # 256 rows where the model takes 128


def test_paper_parameter_count():
    model = GDGModel(preset("gspr"))
    n = model.parameter_count()
    assert abs(n - 12.3e6) / 12.3e6 < 0.005, n  # GSPR's network: about 12.3 M
    assert model.vlad.projection.numel() == 32768 * 256  # 8.39 M in the projection
    assert GDGModel(preset("gspr-l")).parameter_count() == n  # GSPR-L differs only in its input rows


def test_pc_normalize():
    xyz = torch.tensor([[[0.0, 0, 0], [2, 0, 0], [1, 3, 0]]])
    out = pc_normalize(xyz)
    torch.testing.assert_close(out.mean(dim=1), torch.zeros(1, 3))
    assert out.norm(dim=-1).max().item() == pytest.approx(1.0)


def test_config_validation():
    with pytest.raises(ValueError, match="neighbours"):
        ModelConfig(points=256, copies=1, neighbours=25)
    with pytest.raises(ValueError, match="preset"):
        preset("huge")


def test_model_file_round_trip(tmp_path):
    torch.manual_seed(0)
    model = GDGModel(TINY)
    rows = tiny_rows(2)
    path = save_model(tmp_path / "m.pt", model, meta={"epoch": 3}, dtype="float32")
    loaded = load_model(path)
    assert loaded.config == TINY and loaded.meta == {"epoch": 3}
    np.testing.assert_array_equal(loaded.describe(rows), model.describe(rows))
    half = load_model(save_model(tmp_path / "h.pt", model))
    assert np.abs(half.describe(rows) - model.describe(rows)).max() < 1e-2
    with pytest.raises(ValueError, match="not a"):
        torch.save({"x": 1}, tmp_path / "bad.pt")
        load_model(tmp_path / "bad.pt")


def test_shipped_gspr_file_under_30_mb(tmp_path):
    path = save_model(tmp_path / "gspr.pt", GDGModel(preset("gspr")))
    assert path.stat().st_size <= 30 * 2**20
    assert load_model(path).config == preset("gspr")


def test_describe_scene(world):
    torch.manual_seed(0)
    model = GDGModel(TINY)
    scene = world.scene_at(150.0, 150.0, 0.0, seed=0)
    d = describe_scene(scene, model)
    assert d.shape == (256,) and abs(np.linalg.norm(d) - 1) < 1e-5
    np.testing.assert_array_equal(d, describe_scene(scene, model))
