"""Remembered POST responses keyed by (caller, Idempotency-Key)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

from sqlalchemy import delete, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from gspr_service.store.models import IdempotencyKey

IN_PROGRESS, DONE = "in_progress", "done"
#: new: run the request; replay: send the stored response; mismatch: the key came with another request;
#: in_progress: another request with the key runs; resume: it created job ``job_id``, answer with that job.
Outcome = Literal["new", "replay", "mismatch", "in_progress", "resume"]


@dataclass(frozen=True)
class Ref:
    """The record of a keyed request, as a route sees it."""

    principal: str
    key: str


@dataclass(frozen=True)
class Claim:
    outcome: Outcome
    status: int | None = None
    content_type: str | None = None
    body: bytes | None = None
    job_id: str | None = None


def claim(session: Session, principal: str, key: str, request_hash: str, ttl_seconds: float,
          stale_seconds: float = float("inf")) -> Claim:
    """Start a keyed request, or say how an earlier one with the same key ended. A record still in progress
    after ``stale_seconds`` without a job belongs to a request whose server died: this request takes it over."""
    now = time.time()
    session.execute(delete(IdempotencyKey).where(IdempotencyKey.created_at < now - ttl_seconds))
    row = session.get(IdempotencyKey, (principal, key))
    if row is not None and row.status != DONE and row.job_id is None and row.request_hash == request_hash \
            and row.created_at < now - stale_seconds:
        won = session.execute(
            update(IdempotencyKey)
            .where(IdempotencyKey.principal == principal, IdempotencyKey.key == key,
                   IdempotencyKey.created_at == row.created_at, IdempotencyKey.status != DONE)
            .values(created_at=now)
        ).rowcount
        session.commit()
        return Claim("new") if won else claim(session, principal, key, request_hash, ttl_seconds, stale_seconds)
    if row is None:
        try:
            with session.begin_nested():
                session.add(IdempotencyKey(principal=principal, key=key, request_hash=request_hash, status=IN_PROGRESS,
                                           created_at=now))
        except IntegrityError:
            session.commit()
            return claim(session, principal, key, request_hash, ttl_seconds, stale_seconds)
        session.commit()
        return Claim("new")
    session.commit()
    if row.request_hash != request_hash:
        return Claim("mismatch")
    if row.status != DONE:
        return Claim("in_progress") if row.job_id is None else Claim("resume", job_id=row.job_id)
    return Claim("replay", row.response_status, row.response_content_type, row.response_body)


def link_job(session: Session, ref: Ref, job_id: str) -> None:
    """Tie the keyed request to the job it created, in the job's transaction (the caller commits): from then on
    a retry gets the job, whatever happens to the request."""
    session.execute(
        update(IdempotencyKey)
        .where(IdempotencyKey.principal == ref.principal, IdempotencyKey.key == ref.key)
        .values(job_id=job_id)
    )


def store_response(session: Session, principal: str, key: str, status: int, content_type: str | None, body: bytes) -> None:
    session.execute(
        update(IdempotencyKey)
        .where(IdempotencyKey.principal == principal, IdempotencyKey.key == key)
        .values(status=DONE, response_status=status, response_content_type=content_type, response_body=body)
    )
    session.commit()


def release(session: Session, principal: str, key: str) -> None:
    """Forget a key whose request failed on the server's side, so that the client may retry it."""
    session.execute(delete(IdempotencyKey).where(IdempotencyKey.principal == principal, IdempotencyKey.key == key))
    session.commit()

