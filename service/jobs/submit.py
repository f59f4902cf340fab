"""Turning requests into durable jobs. Everything a job needs is committed before its id is returned.

- a query: the uploaded window is stored as a blob, then a ``query`` job reads it;
- an ingest window: blob plus an ``ingest`` job unique per (traversal, window index), so a re-sent window
  finds its job instead of making a second one (and different content for the same index is a conflict);
- a server-side dataset: one ``ingest`` job per window, pointing at the dataset (nothing copied), planned
  again on every request so that an interrupted or partly failed ingest resumes where it stopped.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from gspr.data.window import SensorWindow
from gspr_service.core.config import Settings
from gspr_service.core.errors import Conflict, InvalidInput
from gspr_service.store import idempotency
from gspr_service.store import jobs as jobq
from gspr_service.store.models import Job, Map, Traversal, WindowBlob
from gspr_service.store.vectors import pose_to_list


def _blob(session: Session, data: bytes, fmt: str, sha: str) -> WindowBlob:
    blob = WindowBlob(sha256=sha, format=fmt, data=data)
    session.add(blob)
    session.flush()
    return blob


@dataclass(frozen=True)
class WindowFacts:
    """What the job table keeps of an uploaded window (its blob keeps the rest), so that a batch can drop each
    window's decoded images as soon as it is validated: 40 windows of nine 1600x900 images are 1.5 GB decoded."""

    pose_kind: str
    pose: np.ndarray
    window_id: str | None
    timestamp: float

    @staticmethod
    def of(window: SensorWindow) -> "WindowFacts":
        return WindowFacts(window.pose_kind, np.asarray(window.pose), window.window_id,
                           float(window.current_frame.timestamp))


def submit_query(session: Session, settings: Settings, m: Map, data: bytes, fmt: str,
                 window: SensorWindow | WindowFacts, k: int, idempotency_ref: idempotency.Ref | None = None) -> Job:
    """The query's blob and job, and the link from its Idempotency-Key record to the job, in one transaction."""
    blob = _blob(session, data, fmt, hashlib.sha256(data).hexdigest())
    job = jobq.create_job(session, map_id=m.id, kind=jobq.QUERY, max_attempts=settings.max_attempts, blob_id=blob.id,
                          params={"k": k, "window_id": window.window_id})
    if idempotency_ref is not None:
        idempotency.link_job(session, idempotency_ref, job.id)
    session.commit()
    return job


def _window_job(session: Session, traversal_id: int, index: int) -> Job | None:
    return session.scalar(select(Job).where(Job.traversal_id == traversal_id, Job.window_index == index))


def accept_window(session: Session, settings: Settings, m: Map, t: Traversal, index: int, data: bytes, fmt: str,
                  window: SensorWindow | WindowFacts, field: str = "body") -> tuple[Job, bool]:
    """The ingest job of window ``index``: created, or the existing one when the same bytes came before."""
    if not isinstance(window, WindowFacts):
        window = WindowFacts.of(window)
    if window.pose_kind != "global":
        raise InvalidInput(f"{field}.pose_kind", "traversal windows must carry global poses (pose_kind 'global')")
    sha = hashlib.sha256(data).hexdigest()
    existing = _window_job(session, t.id, index)
    if existing is None:
        try:
            with session.begin_nested():
                blob = _blob(session, data, fmt, sha)
                job = jobq.create_job(
                    session, map_id=m.id, kind=jobq.INGEST, max_attempts=settings.max_attempts, blob_id=blob.id,
                    traversal_id=t.id, window_index=index,
                    params={"sha256": sha, "pose": pose_to_list(window.pose), "window_id": window.window_id,
                            "timestamp": window.timestamp},
                )
            return job, True
        except IntegrityError:  # the same window arrived concurrently
            existing = _window_job(session, t.id, index)
            if existing is None:
                raise
    if existing.params.get("sha256") != sha:
        raise Conflict(field, f"window {index} of traversal {t.name!r} was already received with different content")
    return existing, False


def _inside(path: Path, roots: list[Path]) -> bool:
    return any(path == r or r in path.parents for r in roots)


def plan_dataset(session: Session, settings: Settings, m: Map, t: Traversal) -> int:
    """Create the jobs of a server-side traversal's windows that do not have one yet; returns how many.

    The source is any recording gspr.recording reads (a gspr dataset, a nuScenes devkit tree, a KITTI odometry
    or LiDAR sequence) under the dataset roots; its traversal defaults to the one named like this traversal, or
    to the only one a recording holds."""
    from gspr.data.dataset import DatasetError
    from gspr.data.loaders import detect_format
    from gspr.recording import open_recording

    src = t.source or {}
    given = str(src["path"])
    # errors name the path as given, or a dataset file relative to the dataset: never a resolved server path
    try:
        path = Path(given).resolve()
    except (OSError, ValueError, RuntimeError) as exc:
        raise InvalidInput("source.path", f"is not a usable path ({type(exc).__name__})") from None
    if not _inside(path, settings.resolved_dataset_roots):
        raise InvalidInput("source.path", f"{given[:256]!r} is outside the dataset roots")
    try:
        detect_format(path)
    except (OSError, ValueError):
        raise InvalidInput("source.path", f"{given[:256]!r} is not a recording gspr reads (a gspr dataset, a "
                                          "nuScenes devkit tree, a KITTI odometry or LiDAR sequence)") from None
    try:
        recording = open_recording(path)
    except (OSError, ValueError, KeyError) as exc:  # DatasetError names the file relative to the dataset
        known = isinstance(exc, (DatasetError, FileNotFoundError, ValueError))
        message = str(exc).replace(str(path), given[:256]) if known else type(exc).__name__
        raise InvalidInput("source.path", message) from None
    tracks = recording.tracks
    name = src.get("traversal") or (t.name if t.name in tracks or len(tracks) != 1 else next(iter(tracks)))
    if name not in tracks:
        raise InvalidInput("source.traversal", f"{name!r} is not in {given[:256]!r} ({sorted(tracks)[:20]})")
    track = tracks[name]
    size = int(src.get("window_size", 3))
    centres = track.centres(size)
    have = set(session.scalars(select(Job.window_index).where(Job.traversal_id == t.id)).all())
    created = 0
    for index, centre in enumerate(centres):
        if index in have:
            continue
        ref = {"path": str(path), "traversal": name, "centre": centre, "size": size}
        jobq.create_job(
            session, map_id=m.id, kind=jobq.INGEST, max_attempts=settings.max_attempts, traversal_id=t.id,
            window_index=index,
            params={"source": ref, "sha256": hashlib.sha256(json.dumps(ref, sort_keys=True).encode()).hexdigest(),
                    # a gspr dataset's ground truth, a recording's own poses: the best a map can have
                    "pose": pose_to_list(np.asarray(track.pose(centre))), "timestamp": float(track.timestamp(centre)),
                    "window_id": track.describe(centre)[0]},
        )
        created += 1
    t.expected_windows = len(centres)
    return created
