"""The job queue on the ``jobs`` table: create, lease, heartbeat, progress, complete once, fail.

Every state change is a conditional UPDATE (compare-and-swap on status, attempts or lease token), so any
number of dispatchers on one database agree on who runs what, and a result is accepted exactly once.
"""

from __future__ import annotations

import secrets
import time
from dataclasses import dataclass
from typing import Any

from sqlalchemy import delete, or_, select, update
from sqlalchemy.orm import Session

from gspr_service.store.models import Job, WindowBlob

QUEUED, RUNNING, SUCCEEDED, FAILED = "queued", "running", "succeeded", "failed"
#: job kinds: describe an uploaded query window and search; describe a traversal window into a place.
QUERY, INGEST = "query", "ingest"
FINISHED = (SUCCEEDED, FAILED)


def new_job_id() -> str:
    return secrets.token_hex(16)


@dataclass(frozen=True)
class Lease:
    job_id: str
    token: str
    attempt: int
    expires_at: float


def create_job(
    session: Session,
    *,
    map_id: int,
    kind: str,
    max_attempts: int,
    params: dict[str, Any],
    blob_id: int | None = None,
    traversal_id: int | None = None,
    window_index: int | None = None,
) -> Job:
    job = Job(
        id=new_job_id(),
        map_id=map_id,
        kind=kind,
        status=QUEUED,
        attempts=0,
        max_attempts=max_attempts,
        progress=0.0,
        stage="queued",
        params=params,
        blob_id=blob_id,
        traversal_id=traversal_id,
        window_index=window_index,
    )
    session.add(job)
    session.flush()
    return job


def lease_jobs(session: Session, limit: int, lease_seconds: float, now: float | None = None) -> list[Lease]:
    """Lease up to ``limit`` runnable jobs: queued ones, and running ones whose lease expired.

    A job whose lease expired after ``max_attempts`` attempts is failed instead (its worker keeps dying).
    Commits each claim separately so that a competing dispatcher sees it at once.
    """
    if limit <= 0:
        return []
    now = time.time() if now is None else now
    runnable = or_(Job.status == QUEUED, (Job.status == RUNNING) & (Job.lease_expires_at < now))
    candidates = session.execute(
        select(Job.id, Job.attempts, Job.max_attempts, Job.status).where(runnable).order_by(Job.created_at).limit(limit * 2)
    ).all()
    leases: list[Lease] = []
    for job_id, attempts, max_attempts, status in candidates:
        if len(leases) >= limit:
            break
        same = (Job.id == job_id) & (Job.attempts == attempts) & runnable
        if attempts >= max_attempts:
            abandoned = session.execute(
                update(Job)
                .where(same)
                .values(
                    status=FAILED,
                    error=f"abandoned: the worker was lost on all {attempts} attempts (lease expired)",
                    lease_token=None,
                    finished_at=now,
                    updated_at=now,
                )
            ).rowcount
            if abandoned:
                delete_query_blob(session, job_id)
            session.commit()
            continue
        token = secrets.token_hex(16)
        expires = now + lease_seconds
        won = session.execute(
            update(Job)
            .where(same)
            .values(
                status=RUNNING,
                attempts=attempts + 1,
                lease_token=token,
                lease_expires_at=expires,
                stage="leased",
                updated_at=now,
            )
        ).rowcount
        session.commit()
        if won:
            leases.append(Lease(job_id, token, attempts + 1, expires))
    session.commit()  # end the read transaction too (on SQLite it holds the write lock)
    return leases


def renew_lease(session: Session, lease: Lease, lease_seconds: float, now: float | None = None) -> bool:
    now = time.time() if now is None else now
    n = session.execute(
        update(Job)
        .where(Job.id == lease.job_id, Job.lease_token == lease.token, Job.status == RUNNING)
        .values(lease_expires_at=now + lease_seconds, updated_at=now)
    ).rowcount
    return bool(n)


def record_progress(session: Session, job_id: str, token: str, progress: float, stage: str) -> bool:
    n = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.lease_token == token, Job.status == RUNNING)
        .values(progress=max(0.0, min(1.0, float(progress))), stage=stage[:64], updated_at=time.time())
    ).rowcount
    return bool(n)


def complete_job(session: Session, job_id: str, result: dict[str, Any], now: float | None = None) -> bool:
    """Mark the job succeeded with ``result`` unless an earlier attempt already did; True when this call won.

    Any attempt's result is accepted while the job is running, including one whose lease expired meanwhile:
    it is as valid as the re-run's, and the first to arrive wins.
    """
    now = time.time() if now is None else now
    n = session.execute(
        update(Job)
        .where(Job.id == job_id, Job.status == RUNNING)
        .values(
            status=SUCCEEDED, result=result, progress=1.0, stage="done", lease_token=None, finished_at=now, updated_at=now
        )
    ).rowcount
    return bool(n)


def fail_job(session: Session, lease: Lease, error: str, now: float | None = None) -> bool:
    """Fail the job for good (the pipeline rejected its input); only the current lease holder may."""
    now = time.time() if now is None else now
    n = session.execute(
        update(Job)
        .where(Job.id == lease.job_id, Job.lease_token == lease.token, Job.status == RUNNING)
        .values(status=FAILED, error=error[:4000], stage="failed", lease_token=None, finished_at=now, updated_at=now)
    ).rowcount
    return bool(n)


def delete_query_blob(session: Session, job_id: str) -> bool:
    """Delete a finished query job's uploaded window (the job keeps its result); the space is reclaimed by the
    store's periodic vacuum."""
    blob_id = session.scalar(select(Job.blob_id).where(Job.id == job_id, Job.kind == QUERY))
    if blob_id is None:
        return False
    session.execute(update(Job).where(Job.id == job_id).values(blob_id=None))
    return bool(session.execute(delete(WindowBlob).where(WindowBlob.id == blob_id)).rowcount)


def requeue_failed(session: Session, traversal_id: int, max_attempts: int) -> int:
    """Give the failed windows of a traversal a fresh set of attempts (resuming an ingest)."""
    return session.execute(
        update(Job)
        .where(Job.traversal_id == traversal_id, Job.status == FAILED)
        .values(status=QUEUED, attempts=0, max_attempts=max_attempts, error=None, stage="queued", progress=0.0,
                updated_at=time.time())
    ).rowcount
