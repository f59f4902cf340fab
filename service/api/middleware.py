"""ASGI middleware: authentication and body limits before any body is read, Idempotency-Key replay, metrics.

Order (outermost first): metrics -> auth -> body limit -> idempotency -> the app. Authentication and the size
limits decide from the headers alone, so an unauthenticated or oversized request is refused without a byte of
its body being read; the body limit then wraps ``receive``, so every reader below it (the idempotency buffer
included) is held to the limits and to the read timeout.
"""

from __future__ import annotations

import hashlib
import re
import time
from typing import Callable

import anyio
from sqlalchemy.orm import Session, sessionmaker
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gspr_service.api.errors import ApiError, error_bytes
from gspr_service.core.metrics import ServiceMetrics
from gspr_service.core.security import KeyRing, Principal
from gspr_service.store import idempotency

API_KEY_HEADER = "x-api-key"
IDEMPOTENCY_HEADER = "idempotency-key"
MAX_IDEMPOTENCY_KEY = 255


async def send_json(send: Send, status: int, body: bytes, extra: list[tuple[bytes, bytes]] = ()) -> None:
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), *extra]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


#: response header that makes the server drop a connection whose request body it did not read.
CLOSE = [(b"connection", b"close")]
#: methods whose bodies the routes read (the limits are about what the server reads).
BODY_METHODS = {"POST", "PUT", "PATCH"}
#: where a request's authenticated caller is left for the middleware and routes below (``request.state``).
PRINCIPAL_STATE = "principal"
#: routes whose body is a sensor window (msgpack, or JSON as a fallback) decoded by the codec in a worker
#: thread; every other JSON body is parsed by FastAPI on the event loop and is held to the small JSON limit.
#: tests/service/api/test_hardening.py checks this against the routes that document a window body.
WINDOW_ROUTES = re.compile(r"^/v1/maps/[^/]+/queries$|^/v1/admin/maps/[^/]+/traversals/[^/]+/windows(/[^/]+)?$")


def takes_window_body(path: str) -> bool:
    return WINDOW_ROUTES.match(path) is not None


def principal_of(scope: Scope) -> Principal | None:
    return (scope.get("state") or {}).get(PRINCIPAL_STATE)


class AuthMiddleware:
    """401 / 403 for requests that carry a body, decided from ``X-API-Key`` before the body is read.

    The routes' own key dependencies stay (they document the keys in the spec and guard bodiless requests);
    this runs first so that an unauthenticated caller cannot make the server buffer or parse anything. Admin
    routes (``/v1/admin/``) need an admin key. The caller found is left in the scope for the idempotency store.
    """

    def __init__(self, app: ASGIApp, keys: KeyRing):
        self.app, self.keys = app, keys

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not scope["path"].startswith("/v1/"):
            return await self.app(scope, receive, send)
        principal = self.keys.lookup(Headers(scope=scope).get(API_KEY_HEADER))
        if principal is not None:
            scope.setdefault("state", {})[PRINCIPAL_STATE] = principal
        if scope["method"] in BODY_METHODS:
            if principal is None:
                known = Headers(scope=scope).get(API_KEY_HEADER)
                message = "unknown API key" if known else "an API key is required"
                return await send_json(send, 401, error_bytes(message, "X-API-Key"),
                                       [(b"www-authenticate", b"ApiKey"), *CLOSE])
            if scope["path"].startswith("/v1/admin/") and not principal.is_admin:
                return await send_json(send, 403, error_bytes("this route needs an admin key", "X-API-Key"), CLOSE)
        return await self.app(scope, receive, send)


class BodyTooLarge(ApiError):
    def __init__(self, limit: int, what: str = "request body"):
        super().__init__(413, f"{what} exceeds the limit of {limit} bytes", "body")


class BodyTimeout(ApiError):
    def __init__(self, seconds: float):
        super().__init__(408, f"the request body was not received: no bytes for {seconds:g} s", "body")


class BodyLimitMiddleware:
    """413 before reading when Content-Length is over the limit; 413 while streaming when the bytes are; 408
    when a body stops arriving. JSON bodies other than windows are held to ``max_json_bytes``: FastAPI parses
    and validates them on the event loop, where a large one would stall every other request."""

    def __init__(self, app: ASGIApp, max_bytes: int, max_json_bytes: int | None = None,
                 read_timeout_seconds: float | None = None):
        self.app, self.max_bytes = app, max_bytes
        self.max_json_bytes = max_bytes if max_json_bytes is None else min(max_json_bytes, max_bytes)
        self.read_timeout = read_timeout_seconds

    def _limit(self, scope: Scope, headers: Headers) -> tuple[int, str]:
        content_type = headers.get("content-type", "").split(";")[0].strip().lower()
        if content_type == "application/json" and not takes_window_body(scope["path"]):
            return self.max_json_bytes, "JSON request body (send bulk data as msgpack)"
        return self.max_bytes, "request body"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in BODY_METHODS:
            return await self.app(scope, receive, send)
        headers = Headers(scope=scope)
        limit, what = self._limit(scope, headers)
        declared = headers.get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            # the server (uvicorn/h11) has already rejected a malformed Content-Length
            return await send_json(send, 413, error_bytes(BodyTooLarge(limit, what).message, "body"), CLOSE)
        seen = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal seen
            if self.read_timeout is None:
                message = await receive()
            else:
                try:
                    with anyio.fail_after(self.read_timeout):
                        message = await receive()
                except TimeoutError:
                    raise BodyTimeout(self.read_timeout) from None
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit, what)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except (BodyTooLarge, BodyTimeout) as exc:
            if started:
                raise
            await send_json(send, exc.status_code, error_bytes(exc.message, "body"), CLOSE)


#: where the idempotency record of a keyed request is left for the route (``request.state``): a route that creates
#: a job links it to the record in the job's own transaction (``gspr_service.store.idempotency.link_job``).
IDEMPOTENCY_STATE = "idempotency"
#: set when the record already names a job (a retry after a crash, or while the first request still waits): the
#: route answers with that job instead of creating another. A route that created a job sets it too: an answer
#: about an unfinished job (202) is then not stored, so every retry answers with the job as it is by then.
IDEMPOTENT_JOB_STATE = "idempotent_job"


class IdempotencyMiddleware:
    """POSTs carrying ``Idempotency-Key`` from an authenticated caller: the same key and body replay the first
    response; the same key with another body is a 422. The response is stored before it is sent, so a retry
    right after it replays it. A request that created a job links the job to its key; a retry before the
    response was stored (the server crashed, or the first request still waits on the job) gets that job. A
    retry while a request without a job runs is a 409, until the record is older than ``stale_seconds`` (its
    server died) and the retry runs the request again. Keys are per API key."""

    def __init__(self, app: ASGIApp, sessions: Callable[[], sessionmaker[Session]], ttl_seconds: float,
                 stale_seconds: float):
        self.app, self.sessions, self.ttl, self.stale = app, sessions, ttl_seconds, stale_seconds

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "POST":
            return await self.app(scope, receive, send)
        headers = Headers(scope=scope)
        key = headers.get(IDEMPOTENCY_HEADER)
        caller = principal_of(scope)
        if key is None or caller is None:  # no key, or a caller the route will refuse: nothing is stored
            return await self.app(scope, receive, send)
        if not key or len(key) > MAX_IDEMPOTENCY_KEY:
            return await send_json(send, 422, error_bytes(f"must be 1 to {MAX_IDEMPOTENCY_KEY} characters",
                                                          "Idempotency-Key"))
        chunks = []
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        digest = hashlib.sha256()
        for part in (scope["method"], scope["path"], scope.get("query_string", b"").decode(),
                     headers.get("content-type", "")):
            digest.update(part.encode() + b"\0")
        digest.update(body)
        principal = caller.digest
        factory = self.sessions()

        def db(fn, *args):
            def run():
                with factory() as s:
                    return fn(s, *args)
            return anyio.to_thread.run_sync(run)

        claim = await db(idempotency.claim, principal, key, digest.hexdigest(), self.ttl, self.stale)
        if claim.outcome == "mismatch":
            return await send_json(send, 422, error_bytes("was already used with a different request", "Idempotency-Key"))
        if claim.outcome == "in_progress":
            return await send_json(send, 409, error_bytes("a request with this key is still in progress",
                                                          "Idempotency-Key"))
        if claim.outcome == "replay":
            out = claim.body or b""
            hdrs = [(b"content-length", str(len(out)).encode()), (b"idempotent-replayed", b"true")]
            if claim.content_type:
                hdrs.append((b"content-type", claim.content_type.encode()))
            await send({"type": "http.response.start", "status": claim.status, "headers": hdrs})
            await send({"type": "http.response.body", "body": out})
            return
        state = scope.setdefault("state", {})
        state[IDEMPOTENCY_STATE] = idempotency.Ref(principal, key)
        if claim.outcome == "resume":
            state[IDEMPOTENT_JOB_STATE] = claim.job_id

        replayed = False

        async def replay_receive() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        start: Message | None = None
        out: list[bytes] = []

        async def store_then_send(message: Message) -> None:
            nonlocal start
            if message["type"] == "http.response.start":
                start = message
                if claim.outcome == "resume":
                    start = {**message, "headers": [*message.get("headers", []), (b"idempotent-replayed", b"true")]}
                return
            if message["type"] != "http.response.body" or start is None:
                return await send(message)
            out.append(message.get("body", b""))
            if message.get("more_body", False):
                return
            status = start["status"]
            if state.get(IDEMPOTENT_JOB_STATE) is not None and (status == 202 or status >= 500):
                pass  # the key stays on its unfinished job: a retry answers with the job as it is then
            elif status >= 500:
                await db(idempotency.release, principal, key)
            else:  # stored before the client can see it: a retry from now on replays it
                content_type = Headers(raw=start.get("headers", [])).get("content-type")
                await db(idempotency.store_response, principal, key, status, content_type, b"".join(out))
            await send(start)
            await send({"type": "http.response.body", "body": b"".join(out)})

        try:
            await self.app(scope, replay_receive, store_then_send)
        except BaseException:
            if state.get(IDEMPOTENT_JOB_STATE) is None:  # a key on a job stays there (see above)
                await anyio.to_thread.run_sync(_release_quietly, factory, principal, key)
            raise


def _release_quietly(factory: sessionmaker[Session], principal: str, key: str) -> None:
    try:
        with factory() as s:
            idempotency.release(s, principal, key)
    except Exception:  # noqa: BLE001 - the request's own error is the one to report
        pass


class MetricsMiddleware:
    """Counts requests and their latency by method, route template and status."""

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics):
        self.app, self.metrics = app, metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        start, status = time.perf_counter(), 500

        async def tracking_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        finally:
            route = getattr(scope.get("route"), "path", "unmatched")
            self.metrics.requests.labels(scope["method"], route, str(status)).inc()
            self.metrics.latency.labels(scope["method"], route).observe(time.perf_counter() - start)
