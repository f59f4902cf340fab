"""Exceptions and handlers that turn every failure into ``{"error": {"field", "message"}}``."""

from __future__ import annotations

import json
import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import IntegrityError, OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from gspr.data.errors import WindowValidationError
from gspr_service.core.errors import Conflict, InvalidInput

log = logging.getLogger(__name__)


class ApiError(StarletteHTTPException):
    """An HTTP error naming the field at fault. Raised by routes, dependencies and middleware alike."""

    def __init__(self, status_code: int, message: str, field: str | None = None, headers: dict[str, str] | None = None):
        super().__init__(status_code=status_code, detail=message, headers=headers)
        self.field = field
        self.message = message


def error_body(message: str, field: str | None = None) -> dict:
    return {"error": {"field": field, "message": message}}


def error_bytes(message: str, field: str | None = None) -> bytes:
    return json.dumps(error_body(message, field)).encode()


def _location(loc: tuple) -> str:
    parts = [str(p) for p in loc]
    return ".".join(parts) if parts else "body"


async def _api_error(_: Request, exc: ApiError) -> JSONResponse:
    return JSONResponse(error_body(exc.message, exc.field), exc.status_code, headers=exc.headers)


async def _http_error(_: Request, exc: StarletteHTTPException) -> JSONResponse:
    if exc.status_code == 400 and exc.__cause__ is not None:
        # FastAPI's "error parsing the body" (a JSON body that is not UTF-8, say): bad input like any other
        # malformed body, so the documented 422 naming the body
        cause = exc.__cause__
        return JSONResponse(error_body(f"is not valid JSON ({type(cause).__name__}: {cause})"[:500], "body"), 422)
    return JSONResponse(error_body(str(exc.detail)), exc.status_code, headers=exc.headers)


async def _validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
    first = exc.errors()[0] if exc.errors() else {"loc": ("body",), "msg": "invalid request"}
    return JSONResponse(error_body(first["msg"], _location(tuple(first["loc"]))), 422)


async def _window_error(_: Request, exc: WindowValidationError) -> JSONResponse:
    return JSONResponse(error_body(exc.message, exc.field), 422)


async def _invalid(_: Request, exc: InvalidInput) -> JSONResponse:
    return JSONResponse(error_body(exc.message, exc.field), 422)


async def _conflict(_: Request, exc: Conflict) -> JSONResponse:
    return JSONResponse(error_body(exc.message, exc.field), 409)


async def _integrity(_: Request, exc: IntegrityError) -> JSONResponse:
    # only a concurrent writer gets here: every route checks uniqueness before it writes
    log.info("integrity error: %s", exc.orig)
    return JSONResponse(error_body("conflicts with a concurrent request; retry it"), 409)


#: seconds a client is told to wait before retrying a request the database could not take.
DATABASE_RETRY_AFTER_SECONDS = 5


def database_unavailable_message(exc: OperationalError) -> str:
    """Why the database refused, in words: busy (another writer held the lock past SQLite's busy timeout or
    PostgreSQL's lock timeout, or a statement ran past PostgreSQL's statement timeout), full (SQLite's SQLITE_FULL,
    PostgreSQL's class 53 "insufficient resources"), or unreachable."""
    # SQLite rolls a transaction back itself on SQLITE_FULL, so what reaches here can be the failed release
    # of a savepoint ("no such savepoint"), raised while handling the cause: read the whole chain
    causes, seen = [], exc
    while seen is not None and len(causes) < 8:
        causes.append(seen)
        seen = seen.__context__
    text = " ".join(str(getattr(c, "orig", c)) for c in causes).lower()
    code = getattr(exc.orig, "sqlstate", None) or ""
    if "locked" in text or "busy" in text or code in ("55P03", "40P01"):
        return "the database is busy (locked by another writer past the busy timeout); nothing was written, retry"
    if code == "57014":  # PostgreSQL's statement_timeout cancelled the statement
        return "the database is busy (a statement ran past the statement timeout); nothing was written, retry"
    if "full" in text or code.startswith("53"):
        return "the database is out of space; nothing was written, retry once space is freed"
    return "the database is unavailable; retry"  # a connection lost during COMMIT cannot say what was stored


async def _database(_: Request, exc: OperationalError) -> JSONResponse:
    # the request's transaction has been rolled back with its session: nothing of it is stored
    log.warning("database unavailable: %s", exc.orig)
    return JSONResponse(error_body(database_unavailable_message(exc), "database"), 503,
                        headers={"Retry-After": str(DATABASE_RETRY_AFTER_SECONDS)})


async def _unexpected(_: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error", exc_info=exc)
    return JSONResponse(error_body("internal server error"), 500)


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(ApiError, _api_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(WindowValidationError, _window_error)
    app.add_exception_handler(InvalidInput, _invalid)
    app.add_exception_handler(Conflict, _conflict)
    app.add_exception_handler(IntegrityError, _integrity)
    app.add_exception_handler(OperationalError, _database)
    app.add_exception_handler(Exception, _unexpected)
