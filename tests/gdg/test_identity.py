"""Model identity: one id for weights + model/voxel settings + pipeline + window size, recorded or computed."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from gspr.gdg.cache import SceneCache
from gspr.gdg.checkpoint import identity_of, load_model, save_model
from gspr.gdg.config import PRESETS as MODEL_PRESETS
from gspr.gdg.identity import PipelineRecord, fingerprint
from gspr.gdg.model import GDGModel
from gspr.pipeline import DEFAULT_MODELS, PRESETS, Pipeline, without_strategies
from tests.gdg.conftest import TINY


def _model(seed: int = 0) -> GDGModel:
    torch.manual_seed(seed)
    return GDGModel(TINY)


def test_recorded_id_equals_the_id_computed_for_a_file_without_one(tmp_path):
    model = _model()
    record = PRESETS["fast-cpu"].record(3)
    bare = save_model(tmp_path / "bare.pt", model)
    tagged = save_model(tmp_path / "tagged.pt", model, pipeline=record)
    recorded = load_model(tagged).meta["identity"]
    assert "identity" not in load_model(bare).meta
    computed = identity_of(load_model(bare), record)
    assert computed.id == recorded["id"] == identity_of(load_model(tagged)).id
    assert computed.id.startswith("fast-cpu-") and len(computed.id) == len("fast-cpu-") + 16
    # float32 files hash other bytes: another id for numerically different weights
    assert identity_of(load_model(save_model(tmp_path / "f32.pt", model, dtype="float32")), record).id != computed.id


def test_every_part_of_the_identity_changes_the_id(tmp_path):
    record = PRESETS["fast-cpu"].record(3)
    base = identity_of(load_model(save_model(tmp_path / "a.pt", _model(0))), record).id
    other_weights = identity_of(load_model(save_model(tmp_path / "b.pt", _model(1))), record).id
    loaded = load_model(tmp_path / "a.pt")
    other_window = identity_of(loaded, PRESETS["fast-cpu"].record(1)).id
    other_pipeline = identity_of(loaded, PRESETS["lidar-only"].record(3)).id
    same_name_other_config = identity_of(loaded, dataclasses.replace(
        PRESETS["fast-cpu"], prior=dataclasses.replace(PRESETS["fast-cpu"].prior, voxel_m=0.2)).record(3)).id
    voxel = loaded.with_settings(voxel=dataclasses.replace(TINY.voxel, seed=1))
    other_voxel = identity_of(voxel, record).id
    pooled = identity_of(loaded.with_settings(pool_draws=2), record).id
    ids = [base, other_weights, other_window, other_pipeline, same_name_other_config, other_voxel, pooled]
    assert len(set(ids)) == len(ids)
    # speed-only settings keep it
    assert identity_of(loaded.with_settings(knn_workers=1, fused_conv=False), record).id == base


def test_a_model_recorded_for_one_pipeline_is_refused_with_another(tmp_path):
    path = save_model(tmp_path / "m.pt", _model(), pipeline=PRESETS["lidar-only"].record(3))
    with pytest.raises(ValueError, match="trained on scenes of pipeline 'lidar-only'.*not 'fast-cpu'"):
        identity_of(load_model(path), PRESETS["fast-cpu"].record(3))
    with pytest.raises(ValueError, match="trained on scenes of pipeline 'lidar-only'"):
        Pipeline.load("fast-cpu", path).model  # noqa: B018 - loading is the check
    # re-saving (as set-inference does) keeps the pipeline and recomputes the id for the new settings
    tuned = load_model(path).with_settings(pool_draws=3)
    again = load_model(save_model(tmp_path / "tuned.pt", tuned, meta=tuned.meta))
    assert again.meta["identity"]["pipeline"] == "lidar-only"
    assert again.meta["identity"]["id"] != load_model(path).meta["identity"]["id"]


def test_shipped_models_get_their_id_at_load_and_refuse_another_preset():
    ids = {name: Pipeline.load(name).model_id for name in DEFAULT_MODELS}
    assert ids["fast-cpu"].startswith("fast-cpu-") and ids["lidar-only"].startswith("lidar-only-")
    assert Pipeline.load("fast-cpu").identity == Pipeline.load("fast-cpu").identity  # deterministic
    # the shipped lidar-only file records its pipeline; the fast-cpu file gets its own computed at load
    with pytest.raises(ValueError, match="pipeline 'lidar-only' .*not 'fast-cpu'"):
        Pipeline.load("fast-cpu", DEFAULT_MODELS["lidar-only"]).model  # noqa: B018
    with pytest.raises(ValueError, match="shipped model of pipeline 'fast-cpu'"):
        Pipeline.load("lidar-only", DEFAULT_MODELS["fast-cpu"]).model  # noqa: B018


def test_cache_marker_fingerprints_the_whole_pipeline(tmp_path):
    cache = SceneCache.create(tmp_path / "c")
    base = PRESETS["fast-cpu"]
    record = dataclasses.replace(base.record(3), voxel_sha256=fingerprint(MODEL_PRESETS["fast-cpu"].voxel))
    cache.claim(record)
    cache.claim(record)  # the same pipeline again: fine
    assert SceneCache.open(tmp_path / "c").pipeline == record
    tweaked = dataclasses.replace(base, prior=dataclasses.replace(base.prior, near_radius_m=3.0))
    with pytest.raises(ValueError, match="other settings \\(pipeline_sha256 differ\\)"):
        cache.claim(dataclasses.replace(record, pipeline_sha256=tweaked.record(3).pipeline_sha256))
    with pytest.raises(ValueError, match="window_size differ"):
        cache.claim(dataclasses.replace(record, window_size=1))
    with pytest.raises(ValueError, match="holds scenes of pipeline 'fast-cpu', not 'lidar-only'"):
        cache.claim(PRESETS["lidar-only"].record(3))
    # a name-only marker from before: the same name is adopted with its full record, another name refused
    legacy = SceneCache.create(tmp_path / "old")
    (legacy.root / "pipeline.json").write_text(json.dumps({"name": "fast-cpu-no-dome"}))
    assert legacy.pipeline is None
    no_dome = without_strategies(base, ("dome",)).record(3)
    with pytest.raises(ValueError, match="not 'fast-cpu'"):
        legacy.claim(base.record(3))
    legacy.claim(no_dome)
    assert legacy.pipeline == no_dome


def test_pipeline_record_round_trips():
    r = PipelineRecord("x", "a" * 64, 3, "b" * 64)
    assert PipelineRecord.from_dict(r.to_dict()) == r
    with pytest.raises(ValueError, match="missing 'window_size'"):
        PipelineRecord.from_dict({"pipeline": "x", "pipeline_sha256": "y"})
