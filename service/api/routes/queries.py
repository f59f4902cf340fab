"""Place queries: a sensor window (asynchronous job) or a descriptor computed on board (synchronous)."""

from __future__ import annotations

import base64
import binascii
from typing import Annotated

import numpy as np
from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from gspr_service.api.deps import BodyDep, ClientDep, MapDep, ReadSessionDep, SessionDep, StateDep
from gspr_service.api.errors import ApiError
from gspr_service.api.middleware import IDEMPOTENCY_STATE, IDEMPOTENT_JOB_STATE
from gspr_service.api.routes.jobs import WaitParam, job_out, wait_for
from gspr_service.api.schemas.errors import error_responses
from gspr_service.api.schemas.jobs import K_MAX, DescriptorQuery, DescriptorQueryResult, JobOut, PlaceHit
from gspr_service.api.schemas.window import window_request_body
from gspr_service.api.windows import decode_body
from gspr_service.core.errors import InvalidInput
from gspr_service.jobs.submit import WindowFacts, submit_query
from gspr_service.jobs.verification import verify_hits
from gspr_service.store.jobs import FINISHED
from gspr_service.store.model_binding import check_model, require_model
from gspr_service.store.search import top_k
from gspr_service.store.vectors import l2_normalised

router = APIRouter(prefix="/v1/maps/{map}", tags=["queries"])

KParam = Annotated[int | None, Query(ge=1, le=K_MAX, description="places to return; default the server's "
                                                                  "default_k (10)")]


def _k(state, k: int | None, field: str = "query.k") -> int:
    k = state.settings.default_k if k is None else k
    if k > state.settings.max_k:
        raise InvalidInput(field, f"must be at most {state.settings.max_k}")
    return k


@router.post(
    "/queries", status_code=202, response_model=JobOut,
    summary="Where am I? Upload a sensor window; get a job URL (or, with wait, the top-k places)",
    openapi_extra=window_request_body(description="the query window; poses relative to its current frame"),
    responses={200: {"model": JobOut, "description": "Finished within `wait`: the job with its result"},
               **error_responses(401, 404, 409, 413, 415, 422, 503)},
)
async def post_query(request: Request, _: ClientDep, m: MapDep, body: BodyDep, state: StateDep,
                     session: SessionDep, k: KParam = None, wait: WaitParam = 0.0) -> JSONResponse:
    if state.pipeline_error is not None:
        raise ApiError(503, f"the descriptor pipeline is unavailable ({state.pipeline_error}); "
                            "use queries:descriptor", "model")
    kk = _k(state, k)
    # a retry of a keyed request whose job exists answers with that job (gspr_service.api.middleware)
    resumed: str | None = getattr(request.state, IDEMPOTENT_JOB_STATE, None)
    ref = getattr(request.state, IDEMPOTENCY_STATE, None)

    def persist() -> str:
        # validated, then only its facts kept: the decoded arrays go before the blob is written
        window = WindowFacts.of(decode_body(body.data, body.format))
        require_model(session, m, state.model_id)  # committed with the query job
        return submit_query(session, state.settings, m, body.data, body.format, window, kk, ref).id

    job_id = resumed or await run_in_threadpool(persist)
    if ref is not None:
        setattr(request.state, IDEMPOTENT_JOB_STATE, job_id)  # the key follows the job until it finishes
    found = await wait_for(state, job_id, wait)
    if found is None:
        raise ApiError(404, f"map {m.name!r} was deleted while the query was submitted", "map")
    job, name = found
    out = job_out(request, job, name)
    status = 200 if job.status in FINISHED else 202
    return JSONResponse(out.model_dump(), status_code=status, headers={"Location": out.url})


@router.post(
    "/queries:descriptor", response_model=DescriptorQueryResult,
    summary="Top-k places for a descriptor computed on board (synchronous fast path)",
    responses=error_responses(401, 404, 409, 413, 422),
)
def post_descriptor_query(body: DescriptorQuery, _: ClientDep, m: MapDep, state: StateDep,
                          session: ReadSessionDep) -> DescriptorQueryResult:
    if len(body.descriptor) != m.descriptor_dim:
        raise InvalidInput("body.descriptor", f"has {len(body.descriptor)} values; map {m.name!r} stores {m.descriptor_dim}")
    if body.model_id is None and m.model_id is not None:
        raise InvalidInput("body.model_id", f"is required: map {m.name!r} holds descriptors of model {m.model_id}, "
                                            "and only the model id says a descriptor is comparable with them")
    check_model(m, body.model_id, "body.model_id")
    unit = l2_normalised(np.asarray(body.descriptor))
    if unit is None:
        raise InvalidInput("body.descriptor", "must be finite and non-zero")
    hits = top_k(session, state.indexes, m, unit[None], _k(state, body.k, "body.k"))[0]
    if body.geometry is None or state.settings.verify_k == 0 or not hits:
        return DescriptorQueryResult(places=[PlaceHit(**h.as_dict()) for h in hits])
    from gspr.verify.geometry import GeometryDecodeError, decode_geometry

    try:
        blob = base64.b64decode(body.geometry, validate=True)
    except binascii.Error:
        raise InvalidInput("body.geometry", "must be base64") from None
    try:
        decode_geometry(blob)
    except GeometryDecodeError as e:
        raise InvalidInput("body.geometry", str(e)) from None
    places, match, reason = verify_hits(session, m.id, [h.as_dict() for h in hits], blob, None,
                                        state.settings.verify_k, unit, state.settings.verify_neighbours)
    return DescriptorQueryResult(places=[PlaceHit(**p) for p in places], match=match, match_reason=reason)
