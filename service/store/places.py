"""Maps, traversals and places: the rows behind the map API. Writes are idempotent per window."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from sqlalchemy import delete, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from gspr_service.core.errors import Conflict
from gspr_service.store.indexes import DATABASE_ROLE
from gspr_service.store.models import Job, Map, MapVerification, Place, PlaceGeometry, Traversal, WindowBlob
from gspr_service.store.vectors import descriptor_to_bytes, pose_to_list


@dataclass(frozen=True)
class NewPlace:
    window_index: int
    window_id: str | None
    timestamp: float
    pose: np.ndarray  # (4, 4) ego -> world
    descriptor: np.ndarray  # (dim,) float32, L2-normalised
    #: the place's local map (gspr.verify.geometry encoding), stored with it; None: ranked unverified
    geometry: bytes | None = None


def get_map(session: Session, name: str) -> Map | None:
    return session.scalar(select(Map).where(Map.name == name))


def get_traversal(session: Session, map_id: int, name: str) -> Traversal | None:
    return session.scalar(select(Traversal).where(Traversal.map_id == map_id, Traversal.name == name))


def place_at(session: Session, traversal_id: int, window_index: int) -> Place | None:
    return session.scalar(
        select(Place).where(Place.traversal_id == traversal_id, Place.window_index == window_index)
    )


def _place_row(m: Map, t: Traversal, new: NewPlace) -> Place:
    pose = np.asarray(new.pose, dtype=np.float64)
    return Place(
        map_id=m.id,
        traversal_id=t.id,
        window_index=new.window_index,
        window_id=new.window_id,
        timestamp=float(new.timestamp),
        pose=pose_to_list(pose),
        x=float(pose[0, 3]),
        y=float(pose[1, 3]),
        z=float(pose[2, 3]),
        descriptor=descriptor_to_bytes(new.descriptor),
    )


def insert_place_once(session: Session, m: Map, t: Traversal, new: NewPlace) -> tuple[Place, bool]:
    """The place of (traversal, window index): inserted when new, else the existing row (first write wins).

    Returns ``(place, created)``. A concurrent insert of the same window loses on the unique constraint and
    returns the winner's row, so a result written twice is still one row.
    """
    existing = place_at(session, t.id, new.window_index)
    if existing is not None:
        return existing, False
    place = _place_row(m, t, new)
    try:
        with session.begin_nested():
            session.add(place)
            _add_geometry(session, [(place, new)])
    except IntegrityError:
        winner = place_at(session, t.id, new.window_index)
        if winner is None:
            raise
        return winner, False
    return place, True


def _add_geometry(session: Session, pairs: list[tuple[Place, NewPlace]]) -> None:
    """Geometry rows of freshly added places, in the same transaction (so a place never lacks its row)."""
    if not any(new.geometry is not None for _, new in pairs):
        return
    session.flush()
    session.add_all([PlaceGeometry(place_id=p.id, version=_encoding_version(new.geometry), data=bytes(new.geometry))
                     for p, new in pairs if new.geometry is not None])


def _encoding_version(blob: bytes) -> int:
    """The version byte of the geometry header (its 5th byte); the blob itself is checked when it is read."""
    return int(blob[4]) if len(blob) > 4 else 0


def place_geometries(session: Session, place_ids: list[int]) -> dict[int, bytes]:
    """Stored geometry blobs of these places (places without one are absent)."""
    if not place_ids:
        return {}
    rows = session.execute(select(PlaceGeometry.place_id, PlaceGeometry.data)
                           .where(PlaceGeometry.place_id.in_(place_ids))).all()
    return {int(i): bytes(d) for i, d in rows}


def places_near(session: Session, map_id: int, x: float, y: float, radius_m: float,
                limit: int = 64) -> list[tuple[Place, str, bytes | None]]:
    """(place, traversal name, geometry blob or None) of the map's database places within ``radius_m`` of (x, y)
    on the ground, nearest first, at most ``limit``. Geometry is read for those ``limit`` only, so a dense map
    costs one small row per place in the box, not its blob."""
    rows = session.execute(
        select(Place, Traversal.name)
        .join(Traversal, Traversal.id == Place.traversal_id)
        .where(Place.map_id == map_id, Traversal.role == DATABASE_ROLE,
               Place.x.between(x - radius_m, x + radius_m), Place.y.between(y - radius_m, y + radius_m))
    ).all()
    near = sorted(((float(np.hypot(p.x - x, p.y - y)), p.id, p, name) for p, name in rows), key=lambda t: t[:2])
    near = [t for t in near if t[0] <= radius_m][:limit]
    geometry = place_geometries(session, [pid for _, pid, _, _ in near])
    return [(p, name, geometry.get(pid)) for _, pid, p, name in near]


def map_thresholds(session: Session, map_id: int) -> dict | None:
    row = session.get(MapVerification, map_id)
    return dict(row.thresholds) if row is not None else None


def set_map_thresholds(session: Session, map_id: int, thresholds: dict) -> None:
    row = session.get(MapVerification, map_id)
    if row is None:
        session.add(MapVerification(map_id=map_id, thresholds=dict(thresholds)))
    else:
        row.thresholds = dict(thresholds)
        row.updated_at = time.time()


def traversal_place_ids(session: Session, traversal_id: int) -> np.ndarray:
    return np.array(session.scalars(select(Place.id).where(Place.traversal_id == traversal_id)).all(), dtype=np.int64)


def count_places(session: Session, traversal_id: int) -> int:
    return int(session.scalar(select(func.count()).select_from(Place).where(Place.traversal_id == traversal_id)) or 0)


def delete_traversal_rows(session: Session, t: Traversal) -> None:
    """Remove a traversal with its places, jobs and the blobs only those jobs used."""
    blob_ids = select(Job.blob_id).where(Job.traversal_id == t.id, Job.blob_id.is_not(None))
    blobs = list(session.scalars(blob_ids).all())
    session.execute(delete(PlaceGeometry).where(PlaceGeometry.place_id.in_(
        select(Place.id).where(Place.traversal_id == t.id))))
    session.execute(delete(Place).where(Place.traversal_id == t.id))
    session.execute(delete(Job).where(Job.traversal_id == t.id))
    if blobs:
        session.execute(delete(WindowBlob).where(WindowBlob.id.in_(blobs)))
    session.delete(t)


def delete_map_rows(session: Session, m: Map) -> None:
    for t in session.scalars(select(Traversal).where(Traversal.map_id == m.id)).all():
        delete_traversal_rows(session, t)
    query_blobs = list(session.scalars(select(Job.blob_id).where(Job.map_id == m.id, Job.blob_id.is_not(None))).all())
    session.execute(delete(Job).where(Job.map_id == m.id))
    session.execute(delete(MapVerification).where(MapVerification.map_id == m.id))
    if query_blobs:
        session.execute(delete(WindowBlob).where(WindowBlob.id.in_(query_blobs)))
    session.delete(m)


def map_counts(session: Session, map_id: int) -> tuple[int, int]:
    """(traversals, places) of a map."""
    n_t = session.scalar(select(func.count()).select_from(Traversal).where(Traversal.map_id == map_id)) or 0
    n_p = session.scalar(select(func.count()).select_from(Place).where(Place.map_id == map_id)) or 0
    return int(n_t), int(n_p)


@dataclass(frozen=True)
class TraversalSummary:
    counts: dict[str, int]
    places: int
    next_index: int
    failed: list[tuple[int, str | None]]


#: failed windows listed in a traversal summary at most.
MAX_FAILED_LISTED = 20


def traversal_summary(session: Session, t: Traversal) -> TraversalSummary:
    counts = dict(session.execute(
        select(Job.status, func.count()).where(Job.traversal_id == t.id).group_by(Job.status)
    ).all())
    indices = session.scalars(select(Job.window_index).where(Job.traversal_id == t.id).order_by(Job.window_index)).all()
    next_index = 0
    for i in indices:
        if i != next_index:
            break
        next_index += 1
    failed = session.execute(
        select(Job.window_index, Job.error).where(Job.traversal_id == t.id, Job.status == "failed")
        .order_by(Job.window_index).limit(MAX_FAILED_LISTED)
    ).all()
    return TraversalSummary({k: int(v) for k, v in counts.items()}, count_places(session, t.id), next_index,
                            [(int(i), e) for i, e in failed])


def add_described_places(session: Session, m: Map, t: Traversal, places: list[NewPlace],
                         _retry: bool = True) -> tuple[list[Place], int]:
    """Places whose descriptors were computed elsewhere: inserted once per window index.

    Returns (created places, unchanged count). Re-sending a window with the same descriptor and pose is a
    no-op; a different one is a Conflict naming ``body.places.<i>``. The batch is one multi-row insert; if a
    concurrent writer got there first, the batch is checked again against what it wrote.
    """
    stored = {
        p.window_index: p
        for p in session.scalars(
            select(Place).where(Place.traversal_id == t.id, Place.window_index.in_({n.window_index for n in places}))
        )
    }
    created: list[Place] = []
    created_news: list[NewPlace] = []
    unchanged = 0
    for i, new in enumerate(places):
        have = stored.get(new.window_index)
        if have is None:
            have = stored[new.window_index] = _place_row(m, t, new)
            created.append(have)
            created_news.append(new)
            continue
        same = have.descriptor == descriptor_to_bytes(new.descriptor) and np.allclose(
            np.asarray(have.pose), np.asarray(new.pose, dtype=np.float64).reshape(16), atol=1e-9)
        if not same:
            raise Conflict(f"body.places.{i}", f"window {new.window_index} of traversal {t.name!r} is stored with "
                                               "a different descriptor or pose")
        unchanged += 1
    try:
        with session.begin_nested():
            session.add_all(created)
            _add_geometry(session, [(p, new) for p, new in zip(created, created_news, strict=True)])
    except IntegrityError:
        if not _retry:
            raise
        for p in created:
            if p in session:
                session.expunge(p)
        return add_described_places(session, m, t, places, _retry=False)
    return created, unchanged
