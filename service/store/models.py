"""SQLAlchemy models: the service's durable truth. API schemas live in ``service/api/schemas``.

Times are UNIX seconds (float) so that lease arithmetic is the same on SQLite and PostgreSQL.
"""

from __future__ import annotations

import time
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

#: SQLite only auto-increments an INTEGER PRIMARY KEY; PostgreSQL gets a BIGINT (place ids are index ids).
PlaceId = BigInteger().with_variant(Integer(), "sqlite")


class Base(DeclarativeBase):
    pass


def now() -> float:
    return time.time()


class Map(Base):
    __tablename__ = "maps"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    descriptor_dim: Mapped[int] = mapped_column(Integer)
    #: the model whose descriptors the map holds (gspr.gdg.identity); None until first bound
    model_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    description: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[float] = mapped_column(Float, default=now)


class Traversal(Base):
    """One drive through the mapped area: ``database`` drives become searchable places, ``query`` drives
    are kept with their ground-truth poses to evaluate recall."""

    __tablename__ = "traversals"
    __table_args__ = (UniqueConstraint("map_id", "name", name="uq_traversal_name"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    map_id: Mapped[int] = mapped_column(ForeignKey("maps.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(128))
    role: Mapped[str] = mapped_column(String(16))
    #: where the windows come from when ingested from a server-side dataset (path, traversal, window size).
    source: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    expected_windows: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created_at: Mapped[float] = mapped_column(Float, default=now)


class WindowBlob(Base):
    """An uploaded sensor window exactly as received, persisted before the job that reads it is announced."""

    __tablename__ = "window_blobs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    format: Mapped[str] = mapped_column(String(8))
    data: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[float] = mapped_column(Float, default=now)


class Job(Base):
    """The job table is the truth: executors only compute; leases decide who runs what."""

    __tablename__ = "jobs"
    __table_args__ = (
        UniqueConstraint("traversal_id", "window_index", name="uq_job_window"),
        Index("ix_jobs_status_lease", "status", "lease_expires_at"),
    )

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    map_id: Mapped[int] = mapped_column(ForeignKey("maps.id", ondelete="CASCADE"), index=True)
    kind: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(16), default="queued")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer)
    lease_token: Mapped[str | None] = mapped_column(String(32), nullable=True)
    lease_expires_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    stage: Mapped[str] = mapped_column(String(64), default="queued")
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    params: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    blob_id: Mapped[int | None] = mapped_column(ForeignKey("window_blobs.id", ondelete="SET NULL"), nullable=True)
    traversal_id: Mapped[int | None] = mapped_column(
        ForeignKey("traversals.id", ondelete="CASCADE"), nullable=True, index=True
    )
    window_index: Mapped[int | None] = mapped_column(Integer, nullable=True)
    result: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[float] = mapped_column(Float, default=now)
    updated_at: Mapped[float] = mapped_column(Float, default=now)
    finished_at: Mapped[float | None] = mapped_column(Float, nullable=True)


class Place(Base):
    """A described window of a traversal: pose, time and descriptor. Unique per (traversal, window index),
    so a result written twice is one row."""

    __tablename__ = "places"
    #: ix_places_map_xy: the places near a position (verification's neighbour search)
    __table_args__ = (UniqueConstraint("traversal_id", "window_index", name="uq_place_window"),
                      Index("ix_places_map_xy", "map_id", "x", "y"))

    id: Mapped[int] = mapped_column(PlaceId, primary_key=True, autoincrement=True)
    map_id: Mapped[int] = mapped_column(ForeignKey("maps.id", ondelete="CASCADE"), index=True)
    traversal_id: Mapped[int] = mapped_column(ForeignKey("traversals.id", ondelete="CASCADE"), index=True)
    window_index: Mapped[int] = mapped_column(Integer)
    window_id: Mapped[str | None] = mapped_column(String(256), nullable=True)
    timestamp: Mapped[float] = mapped_column(Float)
    #: the current frame's ego -> world transform, row-major 16 floats.
    pose: Mapped[list[float]] = mapped_column(JSON)
    x: Mapped[float] = mapped_column(Float)
    y: Mapped[float] = mapped_column(Float)
    z: Mapped[float] = mapped_column(Float)
    #: float32 little-endian bytes, L2-normalised.
    descriptor: Mapped[bytes] = mapped_column(LargeBinary)
    created_at: Mapped[float] = mapped_column(Float, default=now)


class IdempotencyKey(Base):
    """A POST remembered by (caller, Idempotency-Key): the request's hash and the response sent."""

    __tablename__ = "idempotency_keys"

    principal: Mapped[str] = mapped_column(String(64), primary_key=True)
    key: Mapped[str] = mapped_column(String(255), primary_key=True)
    request_hash: Mapped[str] = mapped_column(String(64))
    status: Mapped[str] = mapped_column(String(16))
    response_status: Mapped[int | None] = mapped_column(Integer, nullable=True)
    response_content_type: Mapped[str | None] = mapped_column(String(128), nullable=True)
    response_body: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True)
    #: the job the request created (a window query), so that a retry gets it even if no response was stored.
    job_id: Mapped[str | None] = mapped_column(String(32), nullable=True)
    created_at: Mapped[float] = mapped_column(Float, default=now, index=True)


class PlaceGeometry(Base):
    """A place's compact local map (gspr.verify.geometry's versioned encoding): written in the transaction that
    writes its place, deleted with it. Places without a row (maps older than this table) are ranked unverified."""

    __tablename__ = "place_geometry"

    place_id: Mapped[int] = mapped_column(PlaceId, ForeignKey("places.id", ondelete="CASCADE"), primary_key=True,
                                          autoincrement=False)
    version: Mapped[int] = mapped_column(Integer)
    data: Mapped[bytes] = mapped_column(LargeBinary)


class MapVerification(Base):
    """A map's verification thresholds (gspr.verify.VerifyThresholds), calibrated on validation data; a map
    without a row uses the service's defaults."""

    __tablename__ = "map_verification"

    map_id: Mapped[int] = mapped_column(ForeignKey("maps.id", ondelete="CASCADE"), primary_key=True,
                                        autoincrement=False)
    thresholds: Mapped[dict[str, Any]] = mapped_column(JSON)
    updated_at: Mapped[float] = mapped_column(Float, default=now)
