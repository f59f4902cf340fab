"""The shipped model file: weights plus the ``ModelConfig`` that built them, so a file is self-describing.

Format (a ``torch.save`` dict, loaded with ``weights_only=True``, so loading runs no pickled code)::

    {"format": "gspr-gdg-model", "version": 1, "config": ModelConfig.to_dict(), "dtype": "float16" | "float32",
     "state_dict": {...}, "meta": {..., "identity": ModelIdentity.to_dict()}}

``meta["identity"]`` (gspr.gdg.identity) records the pipeline the model was trained for and the resulting
model id; files written before it existed get the same id computed at load from the pipeline they are used
with (:func:`identity_of`).

Weights are stored in float16 by default (the ``gspr`` preset is 24.6 MB instead of 49 MB) and loaded back as
float32; descriptors from a float16 file differ from the float32 model's by about 1e-3.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import torch

from gspr.gdg.config import ModelConfig
from gspr.gdg.identity import ModelIdentity, PipelineRecord, model_identity, weights_sha256
from gspr.gdg.model import GDGModel

log = logging.getLogger(__name__)

FORMAT = "gspr-gdg-model"
VERSION = 1
_DTYPES = {"float16": torch.float16, "float32": torch.float32}


def save_model(
    path: str | Path,
    model: GDGModel,
    config: ModelConfig | None = None,
    meta: dict[str, Any] | None = None,
    dtype: str = "float16",
    pipeline: PipelineRecord | None = None,
) -> Path:
    """Write ``model`` to ``path`` (atomically); ``meta`` holds plain JSON-like facts (epoch, recall, data).

    ``pipeline`` (or, without it, the identity already in ``meta``) says which scenes the model is for; the
    file's identity is then recomputed for the weights and configuration written."""
    config = config or model.config
    if config != model.config:
        raise ValueError("config: differs from the configuration the model was built with")
    if dtype not in _DTYPES:
        raise ValueError(f"dtype: expected one of {sorted(_DTYPES)}, got {dtype!r}")
    state = {k: v.detach().to("cpu", _DTYPES[dtype]).clone() for k, v in model.state_dict().items()}
    meta = dict(meta or {})
    if pipeline is None and "identity" in meta:
        pipeline = _record(ModelIdentity.from_dict(meta["identity"]))
    if pipeline is not None:
        meta["identity"] = model_identity(weights_sha256(state), config, pipeline.pipeline,
                                          pipeline.pipeline_sha256, pipeline.window_size).to_dict()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(
        {"format": FORMAT, "version": VERSION, "config": config.to_dict(), "dtype": dtype, "state_dict": state,
         "meta": meta},
        tmp,
    )
    tmp.replace(path)
    return path


def load_model(path: str | Path, device: str | torch.device = "cpu") -> GDGModel:
    """Rebuild the model a file describes, in eval mode; its ``meta`` is set as ``model.meta`` and the digest of
    its stored weights as ``model.weights_sha256``."""
    try:
        blob = torch.load(Path(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ValueError(f"path: no model file at {path}") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise ValueError(f"path: {path} is not a {FORMAT} file")
    if blob.get("version") != VERSION:
        raise ValueError(f"path: {path} has format version {blob.get('version')}, expected {VERSION}")
    model = GDGModel(ModelConfig.from_dict(blob["config"]))
    model.load_state_dict({k: v.to(torch.float32) for k, v in blob["state_dict"].items()})
    model.meta = blob.get("meta", {})
    model.weights_sha256 = weights_sha256(blob["state_dict"])
    return model.to(device).eval()


def _record(identity: ModelIdentity) -> PipelineRecord:
    return PipelineRecord(identity.pipeline, identity.pipeline_sha256, identity.window_size)


def identity_of(model: GDGModel, pipeline: PipelineRecord | None = None) -> ModelIdentity:
    """The identity of a loaded model used with ``pipeline``.

    A file that records the pipeline it was trained for is refused with another pipeline preset; one that
    records none (older files, the shipped ones among them) gets its identity computed here, the same id that
    saving it with ``pipeline`` would have recorded. Without ``pipeline`` the file's own record is used.
    """
    recorded = model.meta.get("identity") if isinstance(getattr(model, "meta", None), dict) else None
    held = ModelIdentity.from_dict(recorded) if recorded else None
    if pipeline is None:
        if held is None:
            raise ValueError("model: its file records no pipeline; name the pipeline it is used with")
        pipeline = _record(held)
    if held is not None and held.pipeline != pipeline.pipeline:
        raise ValueError(f"model: trained on scenes of pipeline {held.pipeline!r} (model id {held.id}), not "
                         f"{pipeline.pipeline!r}; use the model trained for {pipeline.pipeline!r}")
    weights = getattr(model, "weights_sha256", None) or weights_sha256(
        {k: v for k, v in model.state_dict().items()})
    identity = model_identity(weights, model.config, pipeline.pipeline, pipeline.pipeline_sha256,
                              pipeline.window_size)
    if held is not None and held.id != identity.id:
        what = "weights" if held.weights_sha256 != identity.weights_sha256 else "pipeline or window settings"
        log.warning("model: recorded id %s, but its %s differ here: id %s", held.id, what, identity.id)
    return identity
