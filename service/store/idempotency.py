"""Remembered POST responses keyed by (caller, Idempotency-Key)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

from sqlalchemy import delete, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.store.models import IdempotencyKey

IN_PROGRESS, DONE = "in_progress", "done"
Outcome = Literal["new", "replay", "mismatch", "in_progress"]


@dataclass(frozen=True)
class Claim:
    outcome: Outcome
    status: int | None = None
    content_type: str | None = None
    body: bytes | None = None


def claim(session: Session, principal: str, key: str, request_hash: str, ttl_seconds: float) -> Claim:
    """Start a keyed request, or say how an earlier one with the same key ended."""
    now = time.time()
    session.execute(delete(IdempotencyKey).where(IdempotencyKey.created_at < now - ttl_seconds))
    row = session.get(IdempotencyKey, (principal, key))
    if row is None:
        try:
            with session.begin_nested():
                session.add(IdempotencyKey(principal=principal, key=key, request_hash=request_hash, status=IN_PROGRESS,
                                           created_at=now))
        except IntegrityError:
            session.commit()
            return claim(session, principal, key, request_hash, ttl_seconds)
        session.commit()
        return Claim("new")
    session.commit()
    if row.request_hash != request_hash:
        return Claim("mismatch")
    if row.status != DONE:
        return Claim("in_progress")
    return Claim("replay", row.response_status, row.response_content_type, row.response_body)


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

