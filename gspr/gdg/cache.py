"""Scene cache: voxelised windows on disk, the training and validation input of the descriptor.

Layout of a cache directory::

    cache.json      {"format": "gspr-scene-cache", "version": 1, "row_width": 59}
    pipeline.json   the PipelineRecord of the scenes (gspr.gdg.identity): pipeline name, the fingerprint of its
                    whole configuration, frames per window and the voxelisation's fingerprint
    index.jsonl     one line per put: {"key", "x", "y", "traversal", "points"}; a later line for a key wins
    rows/<key>.npy  (points, 59) float32 voxel rows, as :func:`gspr.gdg.voxelize.voxelize` returns them

Rows are written to a temporary name and renamed before their index line is appended, so a killed writer
never leaves an index line without its array.
"""

from __future__ import annotations

import json
import logging
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gspr.gdg.identity import PipelineRecord
from gspr.mgs.scene import ROW_WIDTH

log = logging.getLogger(__name__)

FORMAT = "gspr-scene-cache"
VERSION = 1
_KEY = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,199}$")


@dataclass(frozen=True)
class CacheEntry:
    key: str
    x: float  # window position (metres, in its dataset's global frame)
    y: float
    traversal: str  # which drive it came from ("<dataset>/<traversal>"); validation holds out whole traversals
    points: int  # rows stored

    @property
    def dataset(self) -> str:
        """The part of ``traversal`` before its first '/' ('' without one): positions compare only within one
        dataset; traversals named without a dataset share one frame."""
        return self.traversal.split("/", 1)[0] if "/" in self.traversal else ""


class SceneCache:
    """A directory of voxelised windows with their positions. Create it with :meth:`create`, read with :meth:`open`."""

    def __init__(self, root: Path, entries: dict[str, CacheEntry]):
        self.root = Path(root)
        self._entries = entries

    @staticmethod
    def create(root: str | Path) -> "SceneCache":
        """Open ``root`` for writing, creating an empty cache if there is none."""
        root = Path(root)
        if (root / "cache.json").exists():
            return SceneCache.open(root)
        (root / "rows").mkdir(parents=True, exist_ok=True)
        (root / "cache.json").write_text(json.dumps({"format": FORMAT, "version": VERSION, "row_width": ROW_WIDTH}))
        (root / "index.jsonl").touch()
        return SceneCache(root, {})

    @staticmethod
    def open(root: str | Path) -> "SceneCache":
        root = Path(root)
        try:
            header = json.loads((root / "cache.json").read_text())
        except FileNotFoundError:
            raise ValueError(f"cache: {root} has no cache.json (not a scene cache)") from None
        if header.get("format") != FORMAT or header.get("version") != VERSION:
            raise ValueError(f"cache: {root} is {header.get('format')} v{header.get('version')}, expected {FORMAT} v{VERSION}")
        entries: dict[str, CacheEntry] = {}
        for line in (root / "index.jsonl").read_text().splitlines():
            if line.strip():
                entry = CacheEntry(**json.loads(line))
                entries[entry.key] = entry
        return SceneCache(root, entries)

    @property
    def pipeline(self) -> PipelineRecord | None:
        """How the cached scenes were made (None for a cache nothing has claimed, or an old name-only marker)."""
        marker = self.root / "pipeline.json"
        if not marker.exists():
            return None
        held = json.loads(marker.read_text())
        return PipelineRecord.from_dict(held) if "pipeline_sha256" in held else None

    def claim(self, record: PipelineRecord) -> None:
        """Record which pipeline fills the cache; refuse another one, whose scenes would mix silently with these
        (entries are keyed by window only). Compares the whole configuration, not only its name."""
        marker = self.root / "pipeline.json"
        if marker.exists():
            held = json.loads(marker.read_text())
            name = held.get("name")
            if name != record.pipeline:
                raise ValueError(f"cache: {self.root} holds scenes of pipeline {name!r}, not {record.pipeline!r}; "
                                 "give each pipeline its own cache directory")
            if "pipeline_sha256" in held:
                differ = [k for k, v in record.to_dict().items() if k != "pipeline" and held.get(k) != v]
                if differ:
                    raise ValueError(f"cache: {self.root} holds scenes of pipeline {name!r} made with other "
                                     f"settings ({', '.join(differ)} differ); give them their own cache directory")
                return
            # a marker from before configurations were fingerprinted: the name matches, adopt the settings now
            log.warning("cache: %s recorded only its pipeline's name; recording its configuration now", self.root)
        tmp = marker.with_suffix(".tmp")
        tmp.write_text(json.dumps({"name": record.pipeline, **record.to_dict()}, indent=1) + "\n")
        os.replace(tmp, marker)

    def put(self, key: str, rows59: np.ndarray, xy: tuple[float, float], traversal: str) -> CacheEntry:
        """Store one window's voxel rows under ``key`` with its xy position and traversal name."""
        if not isinstance(key, str) or not _KEY.match(key):
            raise ValueError(f"key: {key!r} must match {_KEY.pattern}")
        rows = np.asarray(rows59, dtype=np.float32)
        if rows.ndim != 2 or rows.shape[1] != ROW_WIDTH or rows.shape[0] == 0:
            raise ValueError(f"rows59: expected (N >= 1, {ROW_WIDTH}), got {rows.shape}")
        if not np.all(np.isfinite(rows)):
            raise ValueError("rows59: contains non-finite values")
        x, y = (float(v) for v in xy)
        if not (np.isfinite(x) and np.isfinite(y)):
            raise ValueError(f"xy: must be finite, got {xy}")
        if not isinstance(traversal, str) or not traversal:
            raise ValueError("traversal: must be a non-empty string")
        final = self.root / "rows" / f"{key}.npy"
        tmp = final.with_suffix(".tmp.npy")
        np.save(tmp, rows)
        os.replace(tmp, final)
        entry = CacheEntry(key=key, x=x, y=y, traversal=traversal, points=int(rows.shape[0]))
        with open(self.root / "index.jsonl", "a") as f:
            f.write(json.dumps(asdict(entry)) + "\n")
        self._entries[key] = entry
        return entry

    def entries(self) -> list[CacheEntry]:
        """All entries, in key order (a stable order for seeded sampling)."""
        return [self._entries[k] for k in sorted(self._entries)]

    def load(self, key: str) -> np.ndarray:
        if key not in self._entries:
            raise KeyError(f"key: {key!r} is not in the cache at {self.root}")
        return np.load(self.root / "rows" / f"{key}.npy")

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: object) -> bool:
        return key in self._entries
