"""Model identity: one short id for everything that decides what a descriptor means.

Two descriptors are comparable only when the same weights saw scenes made the same way: the model's weights
and configuration (voxelisation included), the MGS pipeline configuration that fitted the scenes, and the
frames per window. The id hashes exactly these, so a map, a scene cache and a client can say which model
their descriptors belong to, and a mismatch is caught where descriptors meet instead of scoring silently low.

Settings that change only how fast a value is computed (threads, kernel choice, chunk sizes) are left out,
so tuning them keeps the id.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping

if TYPE_CHECKING:
    import torch

#: configuration fields that only affect speed, never the values computed (left out of every fingerprint)
EXECUTION_ONLY = frozenset({"threads", "knn_workers", "fused_conv", "conv_chunk_elements", "backend"})
#: hex digits of the id after the pipeline name (64 bits: collisions are not a concern for a registry of models)
ID_HEX = 16


def canonical(value: Any) -> Any:
    """A JSON-ready form of a configuration value: dataclasses as dicts without execution-only fields, enums
    by name, tuples as lists, dict keys as sorted strings."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: canonical(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.name not in EXECUTION_ONLY}
    if isinstance(value, enum.Enum):
        return value.name
    if isinstance(value, Mapping):
        return {_key(k): canonical(v) for k, v in sorted(value.items(), key=lambda kv: _key(kv[0]))
                if _key(k) not in EXECUTION_ONLY}
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"cannot fingerprint a {type(value).__name__}")


def _key(k: Any) -> str:
    return k.name if isinstance(k, enum.Enum) else str(k)


def fingerprint(value: Any) -> str:
    """sha256 of a configuration's canonical JSON (dataclass, dict or plain value)."""
    text = json.dumps(canonical(value), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def weights_sha256(state_dict: Mapping[str, "torch.Tensor"]) -> str:
    """sha256 over the tensors as stored (name, dtype, shape and bytes, in name order). Computed from the same
    stored tensors at save and at load, so both give the same digest."""
    import torch  # here, so that reading a cache marker or an id does not load torch

    h = hashlib.sha256()
    for name in sorted(state_dict):
        t = state_dict[name].detach().to("cpu").contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


@dataclass(frozen=True)
class PipelineRecord:
    """How a set of scenes was made: the pipeline preset, its configuration's fingerprint, frames per window,
    and the voxelisation's fingerprint. A scene cache records it; a model trained on the cache inherits it."""

    pipeline: str
    pipeline_sha256: str
    window_size: int
    voxel_sha256: str = ""  # the voxelisation the rows were cut with ("" where unknown)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(data: Mapping[str, Any]) -> "PipelineRecord":
        try:
            return PipelineRecord(str(data["pipeline"]), str(data["pipeline_sha256"]), int(data["window_size"]),
                                  str(data.get("voxel_sha256", "")))
        except KeyError as exc:
            raise ValueError(f"pipeline record: missing {exc.args[0]!r}") from None


@dataclass(frozen=True)
class ModelIdentity:
    """What a model file's descriptors mean. ``id`` reads ``<pipeline>-<16 hex>`` so that an error naming two
    ids also says which pipelines they came from."""

    id: str
    weights_sha256: str
    model_sha256: str  # fingerprint of the ModelConfig (network and voxel settings)
    pipeline: str  # the MGS pipeline preset the model was trained on
    pipeline_sha256: str  # fingerprint of that pipeline's whole configuration
    window_size: int  # frames per window

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(data: Mapping[str, Any]) -> "ModelIdentity":
        names = {f.name for f in dataclasses.fields(ModelIdentity)}
        missing = names - set(data)
        if missing:
            raise ValueError(f"identity: missing {sorted(missing)}")
        return ModelIdentity(**{k: data[k] for k in names})


def model_identity(weights: str, model_config: Any, pipeline: str, pipeline_sha256: str,
                   window_size: int) -> ModelIdentity:
    """The identity of weights (their :func:`weights_sha256`) under a model configuration, used with the named
    pipeline (its :func:`fingerprint`) on windows of ``window_size`` frames."""
    if window_size < 1:
        raise ValueError(f"window_size: must be >= 1, got {window_size}")
    model_sha = fingerprint(model_config)
    parts = {"weights": weights, "model": model_sha, "pipeline": pipeline, "pipeline_sha256": pipeline_sha256,
             "window_size": int(window_size)}
    digest = hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()
    return ModelIdentity(f"{pipeline}-{digest[:ID_HEX]}", weights, model_sha, pipeline, pipeline_sha256,
                         int(window_size))
