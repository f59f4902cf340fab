"""One whole evaluation on a tiny simulated town: sim -> MGS (fast-cpu) -> shipped descriptor -> split ->
AR@N report. The town is driven twice (the second time at dusk); the learned method must find the place far
more often than chance, i.e. than picking a database window at random."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gspr.eval.run import EvalRunConfig, evaluate_dataset
from gspr.pipeline import DEFAULT_MODEL

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def tiny_town(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "town"
    cmd = [sys.executable, "-m", "gspr.sim", "--out", str(out), "--seed", "11", "--town", "small", "--traversals", "2",
           "--frames", "14", "--width", "160", "--height", "90", "--conditions", "day_clear,dusk", "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return out


def chance_recall_at_1(query_xy: np.ndarray, db_xy: np.ndarray, radius: float = 9.0) -> float:
    """Expected AR@1 (percent) of a method that returns a random database window."""
    d = np.linalg.norm(query_xy[:, None] - db_xy[None], axis=2)
    return 100.0 * float((d <= radius).mean(axis=1).mean())


@pytest.mark.long  # 2-2.5 min on two cores (it fits the shipped gspr model's scenes): .ci/run runs it with -m long
def test_tiny_town_recall_far_above_chance(tiny_town, tmp_path):
    assert DEFAULT_MODEL.is_file(), "the shipped model is missing"
    config = EvalRunConfig(methods=("gspr", "scancontext", "panorama"), models={"gspr": DEFAULT_MODEL}, workers=2)
    run = evaluate_dataset(tiny_town, tmp_path / "report", tmp_path / "cache", config, "pytest")
    assert run.split.num_queries >= 3 and run.split.num_database >= 8
    chance = chance_recall_at_1(run.split.query_xy, run.split.database_xy)
    # rows in --methods order; the learned row's name also says what its model adds ("gspr with relighting")
    recall = {m.name.split()[0]: m.recall.recall_at(1, 9.0) for m in run.result.methods}
    print(f"chance AR@1 {chance:.1f} %, measured {recall}, {run.split.num_queries} queries, "
          f"{run.split.num_database} database windows")
    assert recall["gspr"] >= max(2.5 * chance, 50.0)
    assert recall["panorama"] > chance  # the image-only baseline, training-free: weaker, but not blind
    report = json.loads(run.files.json.read_text())
    assert [m["name"].split()[0] for m in report["methods"]] == ["gspr", "scancontext", "panorama"]
    assert run.files.table.read_text().count("|") > 10 and run.files.hit_map.stat().st_size > 0
    # descriptors are cached: a second run fits nothing and gives the same numbers
    again = evaluate_dataset(tiny_town, tmp_path / "report2", tmp_path / "cache", config, "pytest")
    assert again.seconds["gspr"] < run.seconds["gspr"]
    assert again.result.methods[0].recall.recall_at(1, 9.0) == recall["gspr"]


def test_gspr_l_ships_no_model_and_says_which_option_gives_one(tiny_town, tmp_path):
    with pytest.raises(ValueError, match="methods: gspr-l needs a model \\(--gspr-l-model\\)"):
        evaluate_dataset(tiny_town, tmp_path / "r", tmp_path / "c", EvalRunConfig(methods=("gspr-l",)), "pytest")


def test_an_mgs_ablation_row_fits_its_own_scenes(tiny_town, tmp_path):
    from gspr.pipeline import DEFAULT_MODELS

    config = EvalRunConfig(methods=("lidar-only",), models={"lidar-only": DEFAULT_MODELS["lidar-only"]},
                           without=("dome",), workers=1)
    run = evaluate_dataset(tiny_town, tmp_path / "r", tmp_path / "c", config, "pytest")
    # the shipped lidar-only model was trained with relit clouds, which its row name says too
    assert [m.name for m in run.result.methods] == ["lidar-only with relighting without dome"]
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["lidar-only-no-dome"]
    assert json.loads((tmp_path / "c" / "lidar-only-no-dome" / "pipeline.json").read_text())["name"] == (
        "lidar-only-no-dome")


def test_an_unknown_mgs_ablation_is_refused_by_name():
    with pytest.raises(ValueError, match="without: unknown MGS strategy \\['sky'\\]"):
        EvalRunConfig(without=("dome", "sky"))


def test_row_names_say_what_a_model_adds_and_withholds():
    import dataclasses

    from gspr.eval.run import _row_name
    from gspr.gdg.config import preset
    from gspr.gdg.model import GDGModel

    plain = GDGModel(dataclasses.replace(preset("fast-cpu"), ablate=("sh",)))
    assert _row_name("gspr", plain, EvalRunConfig()) == "gspr without sh"
    relit = GDGModel(dataclasses.replace(preset("fast-cpu"), color_norm=True))
    relit.meta = {"train_config": {"lighting": {"gamma": [0.7, 1.5]}}}
    assert _row_name("gspr", relit, EvalRunConfig(without=("dome",))) == "gspr with colour-norm+relighting without dome"
    relit.meta = {"train_config": {"lighting": None}}
    assert _row_name("gspr", relit, EvalRunConfig()) == "gspr with colour-norm"
    relit.meta = {"train_config": {"lighting": {"gamma": [0.7, 1.5]}, "opacity": {"probability": 0.5}}}
    assert _row_name("gspr", relit, EvalRunConfig()) == "gspr with colour-norm+relighting+opacity-jitter"
