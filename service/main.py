"""The FastAPI application: routers, middleware, error handlers, and start-up (migrate, index, workers)."""

from __future__ import annotations

from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic.json_schema import models_json_schema

import gspr
from gspr_service.api.errors import install_error_handlers
from gspr_service.api.middleware import AuthMiddleware, BodyLimitMiddleware, IdempotencyMiddleware, MetricsMiddleware
from gspr_service.api.routes import dashboard, health, jobs, maps, places, queries, traversals
from gspr_service.api.schemas.errors import ErrorResponse
from gspr_service.api.schemas.window import WindowWire
from gspr_service.api.spec import annotate
from gspr_service.core.config import Settings
from gspr_service.core.logs import install_redaction
from gspr_service.core.metrics import ServiceMetrics
from gspr_service.core.security import KeyRing
from gspr_service.jobs.work import WorkFn, describe_window
from gspr_service.state import ServiceState

DESCRIPTION = """Place recognition for autonomous vehicles (GSPR: multimodal 3D Gaussian Splatting).

Send a sensor window (msgpack or JSON, see `WindowWire`) and get the nearest mapped places. Every error is
`{"error": {"field": ..., "message": ...}}`. POSTs accept an `Idempotency-Key` header. Client keys query;
admin keys also build and delete maps (`X-API-Key`)."""


def create_app(settings: Settings | None = None, work: WorkFn = describe_window) -> FastAPI:
    """The service app. ``work`` is what workers run per job (the GSPR pipeline; job-machinery tests pass
    their own function to exercise leases and retries)."""
    settings = settings or Settings()
    metrics = ServiceMetrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        install_redaction()  # the server has configured its loggers by now
        state = ServiceState.start(settings, metrics, work)
        app.state.service = state
        try:
            yield
        finally:
            state.stop()

    app = FastAPI(title="gspr", version=gspr.__version__, description=DESCRIPTION, lifespan=lifespan)
    for r in (health.router, queries.router, jobs.router, places.router, maps.router, traversals.router,
              dashboard.router):
        app.include_router(r)
    install_error_handlers(app)
    # added innermost first: the request meets metrics, then authentication and the body limits (from the
    # headers, before any body is read), then idempotency
    app.add_middleware(IdempotencyMiddleware, sessions=lambda: app.state.service.sessions,
                       ttl_seconds=settings.idempotency_ttl_seconds, stale_seconds=settings.idempotency_stale_seconds)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes,
                       max_json_bytes=settings.max_json_body_bytes,
                       read_timeout_seconds=settings.body_read_timeout_seconds)
    app.add_middleware(AuthMiddleware, keys=KeyRing(settings.client_keys, settings.admin_keys))
    app.add_middleware(MetricsMiddleware, metrics=metrics)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app


def _openapi(app: FastAPI) -> dict[str, Any]:
    """FastAPI's spec plus the schemas referenced by hand (the window wire form, the error body) and the headers
    the middleware reads and writes."""
    if app.openapi_schema is None:
        spec = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        _, defs = models_json_schema([(WindowWire, "validation"), (ErrorResponse, "validation")],
                                     ref_template="#/components/schemas/{model}")
        spec.setdefault("components", {}).setdefault("schemas", {}).update(defs.get("$defs", {}))
        app.openapi_schema = annotate(spec)
    return app.openapi_schema
