"""The project's own on-disk dataset: traversals of frames plus an index of poses.

Layout (written by ``gspr sim`` and by anyone converting a drive):

    DIR/dataset.json                  {"format": "gspr-dataset", "version": 1, "name", "meta",
                                       "traversals": [{"name", "frames", "meta"}]}
    DIR/<traversal>/frames/NNNNNN.msgpack   one Frame each (gspr.data.codec.encode_frame)
    DIR/<traversal>/index.csv         frame, timestamp, file, pose (16 values, the frame's ego_pose as
                                      recorded, e.g. GNSS with noise), gt_pose (16 values, ground truth)

Frames are stored once; windows are formed when reading, so a 3-frame window costs no extra disk.
Everything is written in a fixed order with exact float text, so the same input gives byte-identical files.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from gspr.data.codec import decode_frame, encode_frame
from gspr.data.window import Frame, SensorWindow
from gspr.data.windowing import iter_windows, window_centres

FORMAT_NAME = "gspr-dataset"
FORMAT_VERSION = 1
INDEX_HEADER = ["frame", "timestamp", "file", "pose", "gt_pose"]


def _pose_text(T: np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in np.asarray(T, dtype=np.float64).reshape(16))


def _pose_parse(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split()], dtype=np.float64).reshape(4, 4)


class TraversalWriter:
    def __init__(self, root: Path, name: str, meta: dict, on_close):
        self.root, self.name, self.meta = root, name, meta
        (root / "frames").mkdir(parents=True, exist_ok=True)
        self._rows: list[list[str]] = []
        self._on_close = on_close

    def add(self, frame: Frame, gt_pose: np.ndarray) -> int:
        i = len(self._rows)
        rel = f"frames/{i:06d}.msgpack"
        tmp = self.root / (rel + ".tmp")
        tmp.write_bytes(encode_frame(frame))
        tmp.replace(self.root / rel)
        self._rows.append([str(i), repr(float(frame.timestamp)), rel, _pose_text(frame.ego_pose), _pose_text(gt_pose)])
        return i

    def close(self) -> None:
        with open(self.root / "index.csv", "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(INDEX_HEADER)
            w.writerows(self._rows)
        self._on_close(self)


class DatasetWriter:
    def __init__(self, root: Path | str, name: str, meta: dict | None = None):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.name, self.meta = name, dict(meta or {})
        self._traversals: list[dict] = []

    def traversal(self, name: str, meta: dict | None = None) -> TraversalWriter:
        if not name or "/" in name or name.startswith("."):
            raise ValueError(f"traversal name {name!r} must be a plain directory name")
        return TraversalWriter(self.root / name, name, dict(meta or {}), self._closed)

    def _closed(self, t: TraversalWriter) -> None:
        self._traversals = [x for x in self._traversals if x["name"] != t.name]
        self._traversals.append({"name": t.name, "frames": len(t._rows), "meta": t.meta})
        self._write_manifest()

    def _write_manifest(self) -> None:
        doc = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "name": self.name,
            "meta": self.meta,
            "traversals": self._traversals,
        }
        tmp = self.root / "dataset.json.tmp"
        tmp.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
        tmp.replace(self.root / "dataset.json")

    def close(self) -> None:
        self._write_manifest()


@dataclass
class FrameRecord:
    index: int
    timestamp: float
    file: str
    pose: np.ndarray
    gt_pose: np.ndarray


@dataclass
class TraversalInfo:
    name: str
    meta: dict
    records: list[FrameRecord] = field(default_factory=list)

    @property
    def gt_xy(self) -> np.ndarray:
        return np.array([r.gt_pose[:2, 3] for r in self.records]).reshape(-1, 2)


class DatasetError(ValueError):
    """A dataset file that cannot be read as the format says; the message names the file relative to the
    dataset's root (it reaches API clients, who must not learn the server's paths)."""


def _plain_name(name: object) -> bool:
    return isinstance(name, str) and bool(name) and "/" not in name and "\\" not in name and "\0" not in name \
        and name not in (".", "..")


class Dataset:
    """Reader of the on-disk format; ``windows()`` yields validated-shape SensorWindows with global poses."""

    def __init__(self, root: Path | str):
        self.root = Path(root)
        manifest = self.root / "dataset.json"
        if not manifest.is_file():
            raise FileNotFoundError("not a gspr dataset (no dataset.json)")
        try:
            doc = json.loads(manifest.read_bytes())
        except (OSError, ValueError, RecursionError) as exc:
            raise DatasetError(f"dataset.json: is not readable JSON ({type(exc).__name__})") from None
        if not isinstance(doc, dict):
            raise DatasetError(f"dataset.json: expected a JSON object, got {type(doc).__name__}")
        if doc.get("format") != FORMAT_NAME or doc.get("version") != FORMAT_VERSION:
            raise DatasetError(f"dataset.json: unsupported format {doc.get('format')!r:.64} v{doc.get('version')!r:.16}")
        traversals = doc.get("traversals")
        if not isinstance(traversals, list) or not all(isinstance(t, dict) for t in traversals):
            raise DatasetError("dataset.json: 'traversals' must be a list of objects")
        self.name: str = str(doc.get("name", ""))
        self.meta: dict = doc.get("meta", {}) if isinstance(doc.get("meta"), dict) else {}
        self.traversals: dict[str, TraversalInfo] = {}
        for i, t in enumerate(traversals):
            name = t.get("name")
            if not _plain_name(name):
                raise DatasetError(f"dataset.json: traversals[{i}].name {name!r:.64} is not a plain directory name")
            meta = t.get("meta", {}) if isinstance(t.get("meta"), dict) else {}
            self.traversals[name] = TraversalInfo(name, meta, self._read_index(name))

    def _read_index(self, name: str) -> list[FrameRecord]:
        rel = f"{name}/index.csv"
        try:
            with open(self.root / name / "index.csv", newline="") as f:
                rows = list(csv.DictReader(f))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
            raise DatasetError(f"{rel}: cannot be read ({reason})") from None
        records = []
        for line, r in enumerate(rows, start=2):
            try:
                file = r["file"]
                if not file or Path(file).is_absolute() or ".." in Path(file).parts or "\0" in file:
                    raise DatasetError(f"{rel} line {line}: file {file!r:.64} must be a path inside the traversal")
                records.append(FrameRecord(int(r["frame"]), float(r["timestamp"]), file, _pose_parse(r["pose"]),
                                           _pose_parse(r["gt_pose"])))
            except DatasetError:
                raise
            except (KeyError, TypeError, ValueError, AttributeError) as exc:
                raise DatasetError(f"{rel} line {line}: {type(exc).__name__} ({str(exc)[:80]})") from None
        return records

    def load_frame(self, traversal: str, i: int) -> Frame:
        rec = self.traversals[traversal].records[i]
        rel = f"{traversal}/{rec.file}"
        try:
            data = (self.root / traversal / rec.file).read_bytes()
        except OSError as exc:
            raise DatasetError(f"{rel}: cannot be read ({exc.strerror or type(exc).__name__})") from None
        return decode_frame(data, path=rel)

    def window_centres(self, traversal: str, size: int = 3) -> list[int]:
        return window_centres(len(self.traversals[traversal].records), size)

    def window(self, traversal: str, centre: int, size: int = 3) -> SensorWindow:
        return next(self.windows(traversal, size, [centre]))

    def windows(self, traversal: str, size: int = 3, centres: list[int] | None = None) -> Iterator[SensorWindow]:
        def describe(c: int) -> tuple[str, dict[str, str]]:
            return f"{self.name}/{traversal}/{c:06d}", {"dataset": self.name, "traversal": traversal, "frame": str(c)}

        n = len(self.traversals[traversal].records)
        return iter_windows(lambda i: self.load_frame(traversal, i), n, size, describe, centres)
