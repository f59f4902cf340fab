from __future__ import annotations

import dataclasses
import re
import json

import numpy as np
import pytest
import torch

from gspr.gdg.cache import SceneCache
from gspr.gdg.checkpoint import load_model
from gspr.gdg.loss import tuple_loss
from gspr.gdg.opacity import OpacityJitter
from gspr.gdg.photometric import LightingJitter
from gspr.gdg.synthetic import loop_poses
from gspr.gdg.train import TrainConfig, Trainer, train, validation_recall
from gspr.gdg.tuples import TupleConfig, TupleSampler
from gspr.gdg.voxelize import voxelize

from .conftest import SMALL_VOXELS, TINY

MODEL = dataclasses.replace(TINY, voxel=SMALL_VOXELS)


@pytest.fixture(scope="module")
def cache_dir(world, tmp_path_factory):
    """Three drives around one loop (two for training, one held out), 16 windows each."""
    root = tmp_path_factory.mktemp("cache")
    cache = SceneCache.create(root)
    for t, (phase, lateral) in enumerate([(0.0, 0.0), (0.2, 1.5), (0.1, 3.0)]):
        for i, (x, y, yaw) in enumerate(loop_poses(16, (150.0, 150.0), 30.0, phase, lateral)):
            rows = voxelize(world.scene_at(x, y, yaw, seed=100 * t + i, ), SMALL_VOXELS).rows
            cache.put(f"drive{t}-{i:02d}", rows, (x, y), f"drive{t}")
    return root


def test_cache_round_trip(tmp_path):
    cache = SceneCache.create(tmp_path / "c")
    rows = np.random.default_rng(0).normal(size=(10, 59)).astype(np.float32)
    cache.put("a-1", rows, (1.0, 2.0), "t0")
    cache.put("a-1", rows * 2, (3.0, 4.0), "t1")  # a later put replaces
    again = SceneCache.open(tmp_path / "c")
    assert len(again) == 1 and "a-1" in again
    entry = again.entries()[0]
    assert (entry.x, entry.y, entry.traversal, entry.points) == (3.0, 4.0, "t1", 10)
    np.testing.assert_array_equal(again.load("a-1"), rows * 2)
    with pytest.raises(ValueError, match="key"):
        cache.put("../evil", rows, (0, 0), "t0")
    with pytest.raises(ValueError, match="rows59"):
        cache.put("b", rows[:, :58], (0, 0), "t0")
    with pytest.raises(ValueError, match="traversal"):
        cache.put("b", rows, (0, 0), "")
    with pytest.raises(ValueError, match="not a scene cache"):
        SceneCache.open(tmp_path / "nothing")


def test_tuple_sampler_radii():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 100, size=(200, 2))
    sampler = TupleSampler(xy, TupleConfig())
    for q in sampler.queries[:20]:
        picks = sampler.sample(int(q), rng)
        assert picks.shape == (9,) and picks[0] == q
        d = np.linalg.norm(xy[picks[1:]] - xy[q], axis=1)
        assert np.all(d[:2] <= 9.0) and np.all(picks[1:3] != q)
        assert np.all(d[2:] > 18.0)


def test_datasets_never_pair(tmp_path):
    """Two towns whose windows share coordinates: positives stay inside a town, the other town only gives negatives."""
    cache = SceneCache.create(tmp_path / "c")
    rows = np.zeros((MODEL.points, 59), np.float32)
    for town in ("town-a", "town-b"):
        for i in range(12):
            cache.put(f"{town}-{i}", rows, (4.0 * i, 0.0), f"{town}/drive0")
    trainer = Trainer(cache, tmp_path / "run", TrainConfig(val_traversals=("town-b/drive0",), progress=False), MODEL)
    assert {e.dataset for e in trainer.train_entries} == {"town-a"}
    sampler = trainer.sampler
    rng = np.random.default_rng(0)
    for q in sampler.queries:
        picks = sampler.sample(int(q), rng)
        np.testing.assert_array_less(np.abs(sampler.xy[picks[1:3], 0] - sampler.xy[q, 0]), 9.0 + 1e-9)
    # validation: town-b's windows have no true place in town-a although their coordinates coincide
    assert np.isnan(trainer.validate()[1])


def _traversal_cache(root, traversals: tuple[str, ...]) -> SceneCache:
    """Six blank windows 4 m apart on each named traversal ("dataset/drive"): a cache for split logic only."""
    cache = SceneCache.create(root)
    rows = np.zeros((MODEL.points, 59), np.float32)
    for name in traversals:
        for i in range(6):
            cache.put(f"{name.replace('/', '-')}-{i}", rows, (4.0 * i, 0.0), name)
    return cache


def test_datasets_setting_keeps_only_those_towns(tmp_path):
    """A run names its towns, so fitting another town into the cache later does not change what it trains on."""
    cache = _traversal_cache(tmp_path / "c", ("a/t0", "a/t1", "b/t0", "b/t1", "c/t0"))
    config = TrainConfig(datasets=("a", "b"), val_traversals=("b/t1",), progress=False)
    trainer = Trainer(cache, tmp_path / "r", config, MODEL)
    assert sorted({e.traversal for e in trainer.train_entries}) == ["a/t0", "a/t1", "b/t0"]
    assert trainer.validation.datasets == ["a", "b"]
    with pytest.raises(ValueError, match=r"datasets: \['d'\]"):
        Trainer(cache, tmp_path / "r", dataclasses.replace(config, datasets=("a", "d")), MODEL)


def test_validation_database_is_each_datasets_first_traversal(tmp_path):
    cache = _traversal_cache(tmp_path / "c", ("a/t0", "a/t1", "a/t2", "b/t5", "b/t6"))
    config = TrainConfig(val_traversals=("a/t2",), progress=False)
    first = Trainer(cache, tmp_path / "r", config, MODEL).validation.database()
    assert sorted({e.traversal for e in first}) == ["a/t0", "b/t5"]
    every = Trainer(cache, tmp_path / "r", dataclasses.replace(config, val_database="all"), MODEL).validation.database()
    assert sorted({e.traversal for e in every}) == ["a/t0", "a/t1", "b/t5", "b/t6"]
    with pytest.raises(ValueError, match="val_database"):
        TrainConfig(val_database="some")


def test_validation_recall_hand_case():
    db_xy = np.array([[0.0, 0], [100, 0], [200, 0]])
    db = np.eye(3, 4)
    q_xy = np.array([[1.0, 0], [199, 0], [500, 0]])  # the last has no truth within 9 m and is left out
    q = np.array([[0.9, 0.1, 0, 0], [0, 1.0, 0.5, 0], [0, 0, 0, 1]])  # right, then wrong-first
    r = validation_recall(q, db, q_xy, db_xy, 9.0, (1, 2))
    assert r == {1: 50.0, 2: 100.0}


def fixed_tuple_loss(trainer: Trainer, count: int = 8) -> float:
    """Mean loss over fixed tuples and fixed pooling draws: comparable before and after training."""
    losses = []
    with torch.no_grad():
        trainer.model.train()
        for k in range(count):
            q = int(trainer.sampler.queries[k % trainer.sampler.queries.size])
            picks = trainer.sampler.sample(q, np.random.default_rng(k))
            rows = trainer._rows([trainer.train_entries[i] for i in picks])
            losses.append(tuple_loss(trainer.model(rows, torch.Generator().manual_seed(k)), 2).item())
    return float(np.mean(losses))


def test_training_reduces_loss(cache_dir, tmp_path):
    config = TrainConfig(epochs=1, learning_rate=5e-4, tuples_per_epoch=16, progress=False)
    trainer = Trainer(SceneCache.open(cache_dir), tmp_path / "run", config, MODEL)
    before = fixed_tuple_loss(trainer)
    result = trainer.run()
    after = fixed_tuple_loss(trainer)
    print(f"fixed-tuple loss before {before:.4f} after {after:.4f}")
    assert result.finished and after < before - 0.02, (before, after)
    history = json.loads((tmp_path / "run" / "history.json").read_text())
    assert set(history["epochs"][0]["recall"]) == {"1", "5", "10"}
    assert (tmp_path / "run" / "curves.png").stat().st_size > 1000
    assert load_model(tmp_path / "run" / "model.pt").meta["epoch"] == 1


def test_resume_continues_exactly(cache_dir, tmp_path):
    # with yaw and lighting augmentation on: their draws must be replayed exactly after a resume too
    config = TrainConfig(epochs=2, learning_rate=1e-4, tuples_per_epoch=4, checkpoint_every=3, progress=False,
                         augment_yaw_deg=180.0, lighting=LightingJitter())
    whole = train(cache_dir, tmp_path / "whole", config, MODEL)
    assert whole.finished and whole.epoch == 2

    cut = train(cache_dir, tmp_path / "cut", config, MODEL, stop_after_steps=5)  # "killed" in epoch 2
    assert not cut.finished and (cut.epoch, cut.step) == (1, 1)
    state = torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=True)
    assert (state["epoch"], state["step"]) == (1, 1)
    assert state["optimizer"]["state"][0]["step"].item() == 5  # Adam has taken exactly 5 steps
    assert state["scheduler"]["last_epoch"] == 1

    resumed = train(cache_dir, tmp_path / "cut", config, MODEL)
    assert resumed.finished
    assert [l for _, l in resumed.history["step_loss"]] == pytest.approx([l for _, l in whole.history["step_loss"]], abs=1e-6)
    a = torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=True)
    for k in a["model"]:
        torch.testing.assert_close(b["model"][k], a["model"][k], rtol=1e-5, atol=1e-6)
    assert b["optimizer"]["state"][0]["step"].item() == 8

    plain = train(cache_dir, tmp_path / "plain", dataclasses.replace(config, augment_yaw_deg=0.0), MODEL)
    assert plain.history["step_loss"][0][1] != pytest.approx(whole.history["step_loss"][0][1], abs=1e-6)


def test_lighting_jitter_relights_training_clouds_and_leaves_their_yaws(cache_dir, tmp_path):
    cache = SceneCache.open(cache_dir)
    config = TrainConfig(tuples_per_epoch=2, progress=False, augment_yaw_deg=180.0)
    plain = Trainer(cache, tmp_path / "a", config, MODEL)
    lit = Trainer(cache, tmp_path / "b", dataclasses.replace(config, lighting=LightingJitter()), MODEL)
    entries = plain.train_entries[:3]
    a, b = plain._rows(entries, np.random.default_rng(1)), lit._rows(entries, np.random.default_rng(1))
    sh = slice(10, 58)
    torch.testing.assert_close(b[..., :10], a[..., :10], rtol=0, atol=0)  # same turns: geometry identical
    torch.testing.assert_close(b[..., 58], a[..., 58], rtol=0, atol=0)
    assert (b[..., sh] - a[..., sh]).abs().amax() > 0.05
    torch.testing.assert_close(lit._rows(entries), plain._rows(entries), rtol=0, atol=0)  # no rng: no change


def test_opacity_jitter_changes_only_opacity_and_leaves_earlier_draws(cache_dir, tmp_path):
    cache = SceneCache.open(cache_dir)
    config = TrainConfig(tuples_per_epoch=2, progress=False, augment_yaw_deg=180.0, lighting=LightingJitter())
    lit = Trainer(cache, tmp_path / "a", config, MODEL)
    both = Trainer(cache, tmp_path / "b", dataclasses.replace(config, opacity=OpacityJitter(probability=1.0)), MODEL)
    entries = lit.train_entries[:3]
    a, b = lit._rows(entries, np.random.default_rng(1)), both._rows(entries, np.random.default_rng(1))
    torch.testing.assert_close(b[..., :58], a[..., :58], rtol=0, atol=0)  # same turns and relighting
    assert (b[..., 58] - a[..., 58]).abs().amax() > 0.01


def test_position_noise_moves_only_positions_by_its_std_after_earlier_draws(cache_dir, tmp_path):
    cache = SceneCache.open(cache_dir)
    config = TrainConfig(tuples_per_epoch=2, progress=False, augment_yaw_deg=180.0, opacity=OpacityJitter())
    plain = Trainer(cache, tmp_path / "a", config, MODEL)
    noisy = Trainer(cache, tmp_path / "b", dataclasses.replace(config, position_noise_m=0.03), MODEL)
    entries = plain.train_entries[:3]
    a, b = plain._rows(entries, np.random.default_rng(1)), noisy._rows(entries, np.random.default_rng(1))
    torch.testing.assert_close(b[..., 3:], a[..., 3:], rtol=0, atol=0)  # same turns and opacities
    std = float((b[..., :3] - a[..., :3]).std())
    assert 0.027 < std < 0.033, std
    with pytest.raises(ValueError, match="position_noise_m"):
        TrainConfig(position_noise_m=-0.1)


def test_resume_refuses_other_settings(cache_dir, tmp_path):
    config = TrainConfig(epochs=1, tuples_per_epoch=2, progress=False)
    train(cache_dir, tmp_path / "r", config, MODEL, stop_after_steps=1)
    with pytest.raises(ValueError, match="learning_rate"):
        train(cache_dir, tmp_path / "r", dataclasses.replace(config, learning_rate=1.0), MODEL)
    with pytest.raises(ValueError, match="model configuration"):
        train(cache_dir, tmp_path / "r", config, dataclasses.replace(MODEL, clusters=4))


def test_a_checkpoint_older_than_a_setting_resumes_under_its_default(cache_dir, tmp_path):
    config = TrainConfig(epochs=1, tuples_per_epoch=2, progress=False)
    train(cache_dir, tmp_path / "r", config, MODEL, stop_after_steps=1)
    path = tmp_path / "r" / "checkpoint.pt"
    state = torch.load(path, weights_only=True)
    del state["train_config"]["datasets"]  # as written before the setting existed
    torch.save(state, path)
    assert train(cache_dir, tmp_path / "r", config, MODEL).epoch == 1
    torch.save(state, path)
    with pytest.raises(ValueError, match=r"differs in training settings \[.datasets.\]"):  # not the default
        # '' is the dataset of the fixture's traversals (named without one): the same windows, another setting
        train(cache_dir, tmp_path / "r", dataclasses.replace(config, datasets=("",)), MODEL)


def test_the_configured_loss_is_the_one_trained(cache_dir, tmp_path):
    """At a temperature far above every distance InfoNCE is log(1 + negatives) whatever the tuple: the step's loss
    says the setting reached the loss; the triplet of the same step is something else."""
    steps = {}
    for loss in ("infonce", "triplet"):
        config = TrainConfig(epochs=1, tuples_per_epoch=1, loss=loss, temperature=1e6, progress=False)
        steps[loss] = Trainer(SceneCache.open(cache_dir), tmp_path / loss, config, MODEL).train_step()
    assert steps["infonce"] == pytest.approx(np.log(7), abs=1e-4)
    assert steps["triplet"] != pytest.approx(np.log(7), abs=1e-2)


def test_bad_training_input(cache_dir, tmp_path):
    with pytest.raises(ValueError, match="augment_yaw_deg"):
        TrainConfig(augment_yaw_deg=270.0)
    with pytest.raises(ValueError, match="loss"):
        TrainConfig(loss="contrastive")
    for bad in (0.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="temperature must be positive and finite"):
            TrainConfig(loss="infonce", temperature=bad)
    with pytest.raises(ValueError, match="val_traversals"):
        Trainer(SceneCache.open(cache_dir), tmp_path, TrainConfig(val_traversals=("nope",)), MODEL)
    with pytest.raises(ValueError, match="fewer than"):
        Trainer(SceneCache.open(cache_dir), tmp_path, TrainConfig(), dataclasses.replace(MODEL, points=2048,
                voxel=dataclasses.replace(SMALL_VOXELS, sample_size=2048, target_voxels=4096)))


def test_validate_command_scores_a_model_file_like_training_does(cache_dir, tmp_path):
    from typer.testing import CliRunner

    from gspr.gdg.cli import app

    config = TrainConfig(epochs=1, tuples_per_epoch=2, progress=False, keep_epoch_models=True)
    result = train(cache_dir, tmp_path / "run", config, MODEL)
    kept, last = load_model(tmp_path / "run" / "model-ep1.pt"), load_model(tmp_path / "run" / "model.pt")
    assert kept.meta["epoch"] == last.meta["epoch"] == 1
    for name, tensor in last.state_dict().items():
        torch.testing.assert_close(kept.state_dict()[name], tensor)
    expected = result.history["epochs"][-1]["recall"]
    out = CliRunner().invoke(app, ["validate", str(tmp_path / "run" / "model.pt"), str(cache_dir),
                                   "--val-traversal", "drive2"])
    assert out.exit_code == 0, out.output
    # the fp16 model file rounds the weights, so allow one query's worth of difference
    got = {n: float(v) for n, v in re.findall(r"AR@(\d+) ([0-9.]+)", out.output)}
    assert set(got) == {"1", "5", "10"}
    for n, v in expected.items():
        assert abs(got[n] - v) <= 100.0 / 10 + 1e-6
    bad = CliRunner().invoke(app, ["validate", str(tmp_path / "run" / "model.pt"), str(cache_dir),
                                   "--val-traversal", "nope"])
    assert bad.exit_code == 2 and "val_traversals" in bad.output


def test_training_descriptors_average_draws_each_with_its_own_rows(world):
    """``draws`` > 1 in training mode: the forward takes the whole voxel sample, as inference under the cell order
    does, and averages draws that each keep their own random rows; the gradient reaches the weights through all
    of them. One draw still takes only the first ``points`` rows."""
    from gspr.gdg.config import cell_settings
    from gspr.gdg.model import GDGModel

    config = cell_settings(MODEL, 1.0)
    assert config.input_rows > config.points
    torch.manual_seed(0)
    model = GDGModel(config).train()
    rows = torch.from_numpy(np.stack([voxelize(world.scene_at(x, 0.0, 0.0, seed=i), config.voxel).rows
                                      for i, x in enumerate((0.0, 30.0))]))

    def describe(draws: int, seed: int = 1) -> torch.Tensor:
        n = config.input_rows if draws > 1 else config.points
        return model(rows[:, :n], torch.Generator().manual_seed(seed), draws)

    one, four = describe(1), describe(4)
    assert four.shape == one.shape and torch.allclose(four.norm(dim=1), torch.ones(2), atol=1e-5)
    assert not torch.allclose(one, four, atol=1e-3)
    assert torch.equal(describe(4), four), "the draws come from the generator: the same seed, the same descriptor"
    four.sum().backward()
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)
    with pytest.raises(ValueError, match="rows: expected"):
        model(rows[:, :config.points + 1], torch.Generator().manual_seed(1), 4)
    with pytest.raises(ValueError, match="rows: expected"):  # one draw reads only the first points rows
        model(rows, torch.Generator().manual_seed(1), 1)
    with pytest.raises(ValueError, match="train_draws"):
        TrainConfig(train_draws=0)


def test_a_trainer_with_several_draws_reads_the_whole_sample(tmp_path, world):
    from gspr.gdg.config import cell_settings

    config = cell_settings(MODEL, 1.0)
    cache = SceneCache.create(tmp_path / "cache")
    for t in range(2):
        for i in range(6):
            cache.put(f"d{t}-{i}", voxelize(world.scene_at(4.0 * i, 3.0 * t, 0.0, seed=10 * t + i), config.voxel).rows,
                      (4.0 * i, 3.0 * t + 40.0 * (i >= 3)), f"town/drive{t}")
    trainer = Trainer(SceneCache.open(tmp_path / "cache"), tmp_path / "run",
                      TrainConfig(epochs=1, tuples_per_epoch=1, train_draws=3, progress=False), config)
    assert trainer._rows(trainer.train_entries[:2]).shape[1] == config.input_rows
    assert np.isfinite(trainer.train_step())
