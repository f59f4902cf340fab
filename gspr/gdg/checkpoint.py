"""The shipped model file: weights plus the ``ModelConfig`` that built them, so a file is self-describing.

Format (a ``torch.save`` dict, loaded with ``weights_only=True``, so loading runs no pickled code)::

    {"format": "gspr-gdg-model", "version": 1, "config": ModelConfig.to_dict(), "dtype": "float16" | "float32",
     "state_dict": {...}, "meta": {...}}

Weights are stored in float16 by default (the ``gspr`` preset is 24.6 MB instead of 49 MB) and loaded back as
float32; descriptors from a float16 file differ from the float32 model's by about 1e-3.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from gspr.gdg.config import ModelConfig
from gspr.gdg.model import GDGModel

FORMAT = "gspr-gdg-model"
VERSION = 1
_DTYPES = {"float16": torch.float16, "float32": torch.float32}


def save_model(
    path: str | Path,
    model: GDGModel,
    config: ModelConfig | None = None,
    meta: dict[str, Any] | None = None,
    dtype: str = "float16",
) -> Path:
    """Write ``model`` to ``path`` (atomically); ``meta`` holds plain JSON-like facts (epoch, recall, data)."""
    config = config or model.config
    if config != model.config:
        raise ValueError("config: differs from the configuration the model was built with")
    if dtype not in _DTYPES:
        raise ValueError(f"dtype: expected one of {sorted(_DTYPES)}, got {dtype!r}")
    state = {k: v.detach().to("cpu", _DTYPES[dtype]).clone() for k, v in model.state_dict().items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(
        {"format": FORMAT, "version": VERSION, "config": config.to_dict(), "dtype": dtype, "state_dict": state,
         "meta": dict(meta or {})},
        tmp,
    )
    tmp.replace(path)
    return path


def load_model(path: str | Path, device: str | torch.device = "cpu") -> GDGModel:
    """Rebuild the model a file describes, in eval mode; its ``meta`` is set as ``model.meta``."""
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
    return model.to(device).eval()
