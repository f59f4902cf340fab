"""Liveness, readiness and Prometheus metrics (no API key: probes and scrapers do not carry one)."""

from __future__ import annotations

import hmac
import time
from typing import Annotated

from fastapi import APIRouter, Response, Security
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from sqlalchemy import func, select

from gspr_service.api.deps import StateDep, api_key_header
from gspr_service.api.errors import ApiError
from gspr_service.api.schemas.errors import error_responses
from gspr_service.api.schemas.health import Check, Liveness, Readiness
from gspr_service.store.db import ping
from gspr_service.store.models import Job, Map

router = APIRouter(tags=["health"])

#: the dispatcher ticks every poll_seconds; no tick for this long means it is stuck (a tick that waits on
#: a busy database or a starting Ray queue actor can take seconds).
DISPATCHER_STALL_SECONDS = 30.0


@router.get("/healthz", response_model=Liveness, summary="Liveness: the process serves requests")
def healthz() -> Liveness:
    return Liveness(status="ok")


@router.get(
    "/readyz",
    response_model=Readiness,
    summary="Readiness: database, index, model, API keys and executor",
    responses={503: {"model": Readiness, "description": "Not ready; the failing checks say why"}},
)
def readyz(state: StateDep) -> JSONResponse:
    checks: dict[str, Check] = {}
    try:
        ping(state.engine)
        checks["database"] = Check(ok=True, detail=state.engine.dialect.name)
    except Exception as exc:  # noqa: BLE001 - any database failure means not ready
        checks["database"] = Check(ok=False, detail=f"{type(exc).__name__}: {exc}")
    checks["index"] = Check(ok=state.indexes.loaded, detail=f"{state.indexes.kind}" + ("" if state.indexes.loaded else ", not loaded"))
    checks["model"] = Check(ok=state.pipeline_error is None,
                            detail=state.pipeline_error or
                            f"{state.work_name}, preset {state.settings.pipeline_preset}"
                            + (f", model {state.model_id}" if state.model_id else ""))
    # without keys every authenticated route answers 401: the server cannot serve anyone yet
    has_keys = bool(state.settings.client_keys or state.settings.admin_keys)
    checks["keys"] = Check(ok=has_keys, detail=f"{len(state.settings.client_keys)} client, "
                           f"{len(state.settings.admin_keys)} admin" if has_keys else
                           "no API keys configured (set GSPR_CLIENT_KEYS and GSPR_ADMIN_KEYS): every request "
                           "would be refused")
    stalled = time.time() - state.dispatcher.last_tick > DISPATCHER_STALL_SECONDS
    ok = state.executor.healthy() and state.dispatcher.alive() and not stalled
    checks["executor"] = Check(ok=ok, detail=f"{state.executor.name} x{state.executor.capacity}" +
                               ("" if ok else ", dispatcher stopped or stalled"))
    ready = all(c.ok for c in checks.values())
    body = Readiness(ready=ready, checks=checks)
    return JSONResponse(body.model_dump(), status_code=200 if ready else 503)


@router.get("/metrics", summary="Prometheus metrics", response_class=Response,
            responses={200: {"content": {CONTENT_TYPE_LATEST: {"schema": {"type": "string"}}},
                             "description": "Prometheus text exposition"},
                       **error_responses(401)})
def metrics(state: StateDep, key: Annotated[str | None, Security(api_key_header)] = None) -> Response:
    """Open unless the server sets ``metrics_key``: then that key or an admin key (map names are in the labels)."""
    required = state.settings.metrics_key
    if required is not None:
        caller = state.keys.lookup(key)
        if not (hmac.compare_digest((key or "").encode(), required.encode()) or (caller and caller.is_admin)):
            raise ApiError(401, "this server's metrics need its metrics key or an admin key", "X-API-Key",
                           {"WWW-Authenticate": "ApiKey"})
    with state.read_sessions() as s:
        for map_id, name, dim in s.execute(select(Map.id, Map.name, Map.descriptor_dim)).all():
            state.metrics.index_vectors.labels(name).set(state.indexes.size(map_id, dim))
        counts = dict(s.execute(select(Job.status, func.count()).group_by(Job.status)).all())
    for status in ("queued", "running", "succeeded", "failed"):
        state.metrics.jobs_by_status.labels(status).set(counts.get(status, 0))
    return Response(generate_latest(state.metrics.registry), media_type=CONTENT_TYPE_LATEST)
