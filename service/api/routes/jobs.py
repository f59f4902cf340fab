"""Jobs: status, progress and, when done, the result; ``wait`` blocks until then (bounded)."""

from __future__ import annotations

import asyncio
import time
from typing import Annotated

from fastapi import APIRouter, Path, Query, Request
from fastapi.concurrency import run_in_threadpool
from sqlalchemy import Select, select

from gspr_service.api.deps import ClientDep, StateDep
from gspr_service.api.errors import ApiError
from gspr_service.api.schemas.errors import error_responses
from gspr_service.api.schemas.jobs import JobOut, JobResult
from gspr_service.state import ServiceState
from gspr_service.store.jobs import FINISHED
from gspr_service.store.models import Job, Map

router = APIRouter(prefix="/v1/jobs", tags=["queries"])

#: how often a waiting request re-reads the job row (s); each read is a short transaction.
WAIT_POLL_SECONDS = 0.1

WaitParam = Annotated[float, Query(ge=0, description="seconds to wait for the job to finish (bounded by the "
                                                       "server's max_wait_seconds)")]


def job_out(request: Request, job: Job, map_name: str) -> JobOut:
    return JobOut(
        id=job.id, url=str(request.url_for("get_job", job_id=job.id)), kind=job.kind, map=map_name,
        status=job.status, progress=job.progress, stage=job.stage, attempts=job.attempts, error=job.error,
        created_at=job.created_at, finished_at=job.finished_at,
        result=None if job.result is None else JobResult(**job.result),
    )


def _read(state: ServiceState, job_id: str) -> tuple[Job, str] | None:
    with state.read_sessions() as s:
        row = s.execute(select_job(job_id)).first()
        return None if row is None else (row[0], row[1])


def select_job(job_id: str) -> Select:
    return select(Job, Map.name).join(Map, Map.id == Job.map_id).where(Job.id == job_id)


async def wait_for(state: ServiceState, job_id: str, seconds: float) -> tuple[Job, str] | None:
    """The job row once finished or after ``seconds`` (capped by settings), whichever is first."""
    deadline = time.monotonic() + min(seconds, state.settings.max_wait_seconds)
    while True:
        found = await run_in_threadpool(_read, state, job_id)
        if found is None or found[0].status in FINISHED or time.monotonic() >= deadline:
            return found
        await asyncio.sleep(WAIT_POLL_SECONDS)


@router.get("/{job_id}", response_model=JobOut, summary="A job's status, progress and result",
            responses=error_responses(401, 404, 422))
async def get_job(request: Request, _: ClientDep, state: StateDep,
                  job_id: Annotated[str, Path(pattern=r"^[0-9a-f]{32}$")], wait: WaitParam = 0.0) -> JobOut:
    found = await wait_for(state, job_id, wait)
    if found is None:
        raise ApiError(404, f"no job {job_id}", "job_id")
    return job_out(request, *found)
