"""ASGI middleware: request size limit, Idempotency-Key replay, and request metrics.

Order (outermost first): metrics -> body limit -> idempotency -> the app. The body limit wraps ``receive``,
so every reader below it, the idempotency buffer included, is held to the limit.
"""

from __future__ import annotations

import hashlib
import time
from typing import Callable

import anyio
from sqlalchemy.orm import Session, sessionmaker
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.errors import ApiError, error_bytes
from service.core.metrics import ServiceMetrics
from service.core.security import key_digest
from service.store import idempotency

API_KEY_HEADER = "x-api-key"
IDEMPOTENCY_HEADER = "idempotency-key"
MAX_IDEMPOTENCY_KEY = 255


async def send_json(send: Send, status: int, body: bytes, extra: list[tuple[bytes, bytes]] = ()) -> None:
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), *extra]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})


class BodyTooLarge(ApiError):
    def __init__(self, limit: int):
        super().__init__(413, f"request body exceeds the limit of {limit} bytes", "body")


#: methods whose bodies the routes read (the limit is about what the server reads).
BODY_METHODS = {"POST", "PUT", "PATCH"}


class BodyLimitMiddleware:
    """413 before reading when Content-Length is over the limit; 413 while streaming when the bytes are."""

    def __init__(self, app: ASGIApp, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in BODY_METHODS:
            return await self.app(scope, receive, send)
        declared = Headers(scope=scope).get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            # the server (uvicorn/h11) has already rejected a malformed Content-Length
            return await send_json(send, 413, error_bytes(BodyTooLarge(self.max_bytes).message, "body"),
                                   [(b"connection", b"close")])
        seen = 0
        started = False

        async def limited_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise BodyTooLarge(self.max_bytes)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge as exc:
            if started:
                raise
            await send_json(send, 413, error_bytes(exc.message, "body"), [(b"connection", b"close")])


class IdempotencyMiddleware:
    """POSTs carrying ``Idempotency-Key``: the same key and body replay the first response; the same key with
    another body is a 422; a retry while the first is still running is a 409. Keys are per API key."""

    def __init__(self, app: ASGIApp, sessions: Callable[[], sessionmaker[Session]], ttl_seconds: float):
        self.app, self.sessions, self.ttl = app, sessions, ttl_seconds

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "POST":
            return await self.app(scope, receive, send)
        headers = Headers(scope=scope)
        key = headers.get(IDEMPOTENCY_HEADER)
        if key is None:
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
        principal = key_digest(headers.get(API_KEY_HEADER, ""))
        factory = self.sessions()

        def db(fn, *args):
            def run():
                with factory() as s:
                    return fn(s, *args)
            return anyio.to_thread.run_sync(run)

        claim = await db(idempotency.claim, principal, key, digest.hexdigest(), self.ttl)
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

        replayed = False

        async def replay_receive() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        status, content_type, out = 500, None, []

        async def capture_send(message: Message) -> None:
            nonlocal status, content_type
            if message["type"] == "http.response.start":
                status = message["status"]
                content_type = Headers(raw=message.get("headers", [])).get("content-type")
            elif message["type"] == "http.response.body":
                out.append(message.get("body", b""))
            await send(message)

        try:
            await self.app(scope, replay_receive, capture_send)
        except BaseException:
            await db(idempotency.release, principal, key)
            raise
        if status >= 500:
            await db(idempotency.release, principal, key)
        else:
            await db(idempotency.store_response, principal, key, status, content_type, b"".join(out))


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
