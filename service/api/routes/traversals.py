"""Admin: ingest drives as traversals of a map, watch their progress, list and delete them.

Three ways in, all idempotent per window index and resumable:
- ``POST .../traversals`` with a ``source``: a gspr dataset on the server's disk;
- ``PUT .../windows/{index}`` one window, or ``POST .../windows?start=i`` an array of windows;
- ``POST .../places``: windows already described elsewhere (descriptor, pose, timestamp).
"""

from __future__ import annotations

import json
from typing import Annotated

import msgpack
import numpy as np
from fastapi import APIRouter, Path, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from sqlalchemy import select

from gspr.data.codec import unpack
from gspr.data.errors import WindowValidationError
from gspr.data.window import SensorWindow, is_rigid
from gspr_service.api.deps import AdminDep, BodyDep, MapDep, SessionDep, StateDep
from gspr_service.api.errors import ApiError
from gspr_service.api.schemas.errors import error_responses
from gspr_service.api.schemas.maps import (
    MAX_WINDOW_INDEX,
    NAME_PATTERN,
    DatasetSource,
    FailedWindow,
    PlaceBatchAccepted,
    PlaceDescriptorBatch,
    TraversalCreate,
    TraversalList,
    TraversalOut,
    WindowAccepted,
    WindowBatchAccepted,
    WindowCounts,
)
from gspr_service.api.schemas.window import window_request_body
from gspr_service.api.windows import decode_body
from gspr_service.core.errors import Conflict, InvalidInput
from gspr_service.jobs.submit import WindowFacts, accept_window, plan_dataset
from gspr_service.state import ServiceState
from gspr_service.store.jobs import requeue_failed
from gspr_service.store.indexes import DATABASE_ROLE
from gspr_service.store.model_binding import check_server_model, require_model
from gspr_service.store.models import Map, Traversal
from gspr_service.store.places import (
    NewPlace,
    add_described_places,
    delete_traversal_rows,
    get_traversal,
    traversal_place_ids,
    traversal_summary,
)
from gspr_service.store.vectors import descriptor_from_bytes, l2_normalised, pose_from_list

router = APIRouter(prefix="/v1/admin/maps/{map}/traversals", tags=["admin: traversals"])

AUTH = (401, 403)
TraversalName = Annotated[str, Path(alias="traversal", pattern=NAME_PATTERN, description="traversal name")]
#: windows accepted in one batch request at most (the body limit applies as well).
MAX_BATCH_WINDOWS = 1000


def traversal_url(request: Request, m: Map, t: Traversal) -> str:
    return str(request.url_for("get_traversal_route", map=m.name, traversal=t.name))


def traversal_out(session, t: Traversal) -> TraversalOut:
    s = traversal_summary(session, t)
    known = max(t.expected_windows or 0, sum(s.counts.values()), s.places)
    return TraversalOut(
        name=t.name, role=t.role, source=None if t.source is None else DatasetSource(**t.source),
        expected_windows=t.expected_windows, windows=WindowCounts(**s.counts), places=s.places,
        progress=(s.places / known) if known else 0.0, next_index=s.next_index,
        failed_windows=[FailedWindow(window_index=i, error=e) for i, e in s.failed], created_at=t.created_at,
    )


def traversal_or_404(session, m: Map, name: str) -> Traversal:
    t = get_traversal(session, m.id, name)
    if t is None:
        raise ApiError(404, f"map {m.name!r} has no traversal {name!r}", "traversal")
    return t


@router.post(
    "", status_code=201, response_model=TraversalOut,
    summary="Create a traversal (from a server-side dataset or for uploads); re-posting resumes it",
    responses={200: {"model": TraversalOut, "description": "The traversal existed: resumed (missing and failed "
                                                           "windows queued again)"},
               **error_responses(*AUTH, 404, 409, 413, 422)},
)
def create_traversal(body: TraversalCreate, _: AdminDep, m: MapDep, state: StateDep, session: SessionDep) -> JSONResponse:
    source = None if body.source is None else body.source.model_dump()
    t = get_traversal(session, m.id, body.name)
    status = 200
    if t is None:
        t = Traversal(map_id=m.id, name=body.name, role=body.role, source=source)
        session.add(t)
        session.flush()
        status = 201
    elif t.role != body.role or t.source != source:
        raise ApiError(409, f"traversal {body.name!r} exists with another role or source", "name")
    if t.source is not None:
        require_model(session, m, state.model_id)
        plan_dataset(session, state.settings, m, t)
    requeue_failed(session, t.id, state.settings.max_attempts)
    session.commit()
    return JSONResponse(traversal_out(session, t).model_dump(), status_code=status)


@router.get("", response_model=TraversalList, summary="List a map's traversals",
            responses=error_responses(*AUTH, 404, 422))
def list_traversals(_: AdminDep, m: MapDep, session: SessionDep) -> TraversalList:
    ts = session.scalars(select(Traversal).where(Traversal.map_id == m.id).order_by(Traversal.name)).all()
    return TraversalList(traversals=[traversal_out(session, t) for t in ts])


@router.get("/{traversal}", response_model=TraversalOut, summary="A traversal's ingest progress",
            responses=error_responses(*AUTH, 404, 422))
def get_traversal_route(_: AdminDep, m: MapDep, name: TraversalName, session: SessionDep) -> TraversalOut:
    return traversal_out(session, traversal_or_404(session, m, name))


@router.delete("/{traversal}", status_code=204, summary="Delete a traversal with its places and jobs",
               responses=error_responses(*AUTH, 404, 422))
def delete_traversal(_: AdminDep, m: MapDep, name: TraversalName, state: StateDep, session: SessionDep) -> Response:
    t = traversal_or_404(session, m, name)
    ids = traversal_place_ids(session, t.id)
    searchable = t.role == DATABASE_ROLE
    delete_traversal_rows(session, t)
    session.commit()
    if searchable and len(ids):
        state.indexes.remove(m.id, m.descriptor_dim, ids)
    return Response(status_code=204)


# ---------------------------------------------------------------------------------------- uploads


def _refuse_dataset_traversal(t: Traversal) -> None:
    """A dataset traversal's windows come from its source; an upload beside them would add a second place for
    some window or places the source never had."""
    if t.source is not None:
        raise Conflict("traversal", f"traversal {t.name!r} is ingested from the dataset {t.source.get('path')!r}; "
                                    "upload into a traversal created without a source")


def _accept(state: ServiceState, session, m: Map, t: Traversal, index: int, data: bytes, fmt: str,
            window: SensorWindow | WindowFacts, field: str) -> WindowAccepted:
    _refuse_dataset_traversal(t)
    require_model(session, m, state.model_id)
    job, created = accept_window(session, state.settings, m, t, index, data, fmt, window, field)
    return WindowAccepted(window_index=index, job_id=job.id, status=job.status, created=created)


@router.put(
    "/{traversal}/windows/{index}", status_code=202, response_model=WindowAccepted,
    summary="Upload window `index` of a traversal (global poses); re-sending the same bytes is a no-op",
    openapi_extra=window_request_body(),
    responses={200: {"model": WindowAccepted, "description": "Already received with the same content"},
               **error_responses(*AUTH, 404, 409, 413, 415, 422, 503)},
)
async def put_window(_: AdminDep, m: MapDep, name: TraversalName, body: BodyDep, state: StateDep,
                     session: SessionDep, index: Annotated[int, Path(ge=0, le=MAX_WINDOW_INDEX)]) -> JSONResponse:
    def work() -> WindowAccepted:
        # decoded before the session's first statement: on SQLite that statement takes the write lock, which
        # every other writer (client queries included) would wait on while images decode
        window = decode_body(body.data, body.format)
        t = traversal_or_404(session, m, name)
        out = _accept(state, session, m, t, index, body.data, body.format, window, "body")
        session.commit()
        return out

    out = await run_in_threadpool(work)
    return JSONResponse(out.model_dump(), status_code=202 if out.created else 200)


def _split_batch(data: bytes, fmt: str) -> list[bytes]:
    items = unpack(data, fmt)  # type: ignore[arg-type]
    if not isinstance(items, list):
        raise WindowValidationError("body", "expected an array of windows")
    if len(items) > MAX_BATCH_WINDOWS:
        raise WindowValidationError("body", f"has {len(items)} windows, more than {MAX_BATCH_WINDOWS}")
    if fmt == "msgpack":
        return [msgpack.packb(w, use_bin_type=True) for w in items]
    return [json.dumps(w, separators=(",", ":")).encode() for w in items]


@router.post(
    "/{traversal}/windows", status_code=202, response_model=WindowBatchAccepted,
    summary="Upload consecutive windows start, start+1, ... of a traversal in one request",
    openapi_extra=window_request_body(array=True),
    responses=error_responses(*AUTH, 404, 409, 413, 415, 422, 503),
)
async def post_windows(request: Request, _: AdminDep, m: MapDep, name: TraversalName, body: BodyDep,
                       state: StateDep, session: SessionDep,
                       start: Annotated[int, Query(ge=0, le=MAX_WINDOW_INDEX, description="window index of the first element")] = 0,
                       ) -> WindowBatchAccepted:
    def work() -> WindowBatchAccepted:
        parts = _split_batch(body.data, body.format)
        windows = []
        for i, part in enumerate(parts):  # every window decoded before the write transaction begins
            try:
                windows.append(WindowFacts.of(decode_body(part, body.format)))  # the decoded images go
            except WindowValidationError as exc:
                raise WindowValidationError(f"body[{i}].{exc.field}", exc.message) from None
        t = traversal_or_404(session, m, name)
        accepted = [_accept(state, session, m, t, start + i, part, body.format, window, f"body[{i}]")
                    for i, (part, window) in enumerate(zip(parts, windows))]
        session.commit()
        return WindowBatchAccepted(windows=accepted, traversal_url=traversal_url(request, m, t))

    return await run_in_threadpool(work)


@router.post(
    "/{traversal}/places", response_model=PlaceBatchAccepted,
    summary="Add places described elsewhere (descriptor, pose, timestamp per window index)",
    responses=error_responses(*AUTH, 404, 409, 413, 422),
)
def post_places(body: PlaceDescriptorBatch, _: AdminDep, m: MapDep, name: TraversalName, state: StateDep,
                session: SessionDep) -> PlaceBatchAccepted:
    t = traversal_or_404(session, m, name)
    _refuse_dataset_traversal(t)
    if m.model_id is None and m.descriptor_dim == state.settings.descriptor_dim:
        check_server_model(state.model_id, body.model_id, "body.model_id")
    require_model(session, m, body.model_id, "body.model_id")
    news = []
    for i, p in enumerate(body.places):
        if len(p.descriptor) != m.descriptor_dim:
            raise InvalidInput(f"body.places.{i}.descriptor", f"has {len(p.descriptor)} values; map {m.name!r} "
                                                         f"stores {m.descriptor_dim}")
        unit = l2_normalised(p.descriptor)
        if unit is None:
            raise InvalidInput(f"body.places.{i}.descriptor", "must be finite and non-zero")
        pose = pose_from_list(p.pose)
        if not is_rigid(pose):
            raise InvalidInput(f"body.places.{i}.pose", "is not a finite rigid transform (orthonormal rotation, "
                                                        "last row 0 0 0 1)")
        news.append(NewPlace(p.window_index, p.window_id, p.timestamp, pose, unit))
    created, unchanged = add_described_places(session, m, t, news)
    session.commit()
    if created and t.role == DATABASE_ROLE:
        state.indexes.add(m.id, m.descriptor_dim, np.array([c.id for c in created]),
                          np.stack([descriptor_from_bytes(c.descriptor) for c in created]))
    return PlaceBatchAccepted(created=len(created), unchanged=unchanged)

