from __future__ import annotations

import numpy as np
import torch
from typer.testing import CliRunner

from gspr.gdg.cache import SceneCache
from gspr.gdg.checkpoint import save_model
from gspr.gdg.cli import app
from gspr.gdg.model import GDGModel

from .conftest import TINY


def test_synth_cache_and_describe(tmp_path, world):
    runner = CliRunner()
    done = runner.invoke(app, ["synth-cache", str(tmp_path / "cache"), "--traversals", "2", "--windows", "4"])
    assert done.exit_code == 0, done.output
    cache = SceneCache.open(tmp_path / "cache")
    assert len(cache) == 8 and {e.traversal for e in cache.entries()} == {"t0", "t1"}
    assert cache.load(cache.entries()[0].key).shape == (4096, 59)

    torch.manual_seed(0)
    save_model(tmp_path / "m.pt", GDGModel(TINY))
    np.save(tmp_path / "rows.npy", world.scene_at(150.0, 150.0, 0.0, seed=0).rows())
    done = runner.invoke(app, ["describe", str(tmp_path / "rows.npy"), "--model", str(tmp_path / "m.pt"),
                               "--out", str(tmp_path / "d.npy")])
    assert done.exit_code == 0, done.output
    d = np.load(tmp_path / "d.npy")
    assert d.shape == (256,) and abs(np.linalg.norm(d) - 1) < 1e-5


def test_train_rejects_an_unknown_ablation(tmp_path):
    from typer.testing import CliRunner

    from gspr.cli import app

    result = CliRunner().invoke(app, ["train", str(tmp_path / "c"), str(tmp_path / "r"), "--ablate", "sh,colour"])
    assert result.exit_code == 2 and "ablate" in result.output and "colour" in result.output
    for option, value, named in (("--loss", "contrastive", "loss"), ("--temperature", "-1", "temperature"),
                                 ("--train-draws", "0", "train-draws")):
        args = ["train", str(tmp_path / "c"), str(tmp_path / "r"), "--loss", "infonce", option, value]
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 2 and named in result.output, result.output


def test_set_inference_changes_only_pool_draws(tmp_path):
    import dataclasses

    from gspr.gdg.checkpoint import load_model

    torch.manual_seed(0)
    save_model(tmp_path / "m.pt", GDGModel(TINY), meta={"epoch": 3})
    result = CliRunner().invoke(app, ["set-inference", str(tmp_path / "m.pt"), str(tmp_path / "m4.pt"), "--pool-draws", "4"])
    assert result.exit_code == 0, result.output
    before, after = load_model(tmp_path / "m.pt"), load_model(tmp_path / "m4.pt")
    assert after.config == dataclasses.replace(before.config, pool_draws=4)
    assert after.meta["epoch"] == 3 and after.meta["inference"] == {"pool_draws": 4, "was": 1}
    for name, tensor in before.state_dict().items():
        torch.testing.assert_close(after.state_dict()[name], tensor, rtol=0, atol=0)
