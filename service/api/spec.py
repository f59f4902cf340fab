"""What the route decorators cannot say in the OpenAPI spec: the headers the middleware reads and writes.

Added once over the generated spec, so every route gets them the same way: ``Idempotency-Key`` on every POST
(and its ``Idempotent-Replayed`` answer), ``WWW-Authenticate`` on 401, ``Retry-After`` on 503, and
``Location`` where a route answers with the URL of the job it created.
"""

from __future__ import annotations

from typing import Any

#: longest Idempotency-Key accepted (the idempotency table's key column)
IDEMPOTENCY_KEY_MAX = 255

IDEMPOTENCY_KEY = {
    "name": "Idempotency-Key", "in": "header", "required": False,
    "schema": {"type": "string", "minLength": 1, "maxLength": IDEMPOTENCY_KEY_MAX},
    "description": "any unique string (a UUID): a retry with the same key and body gets the first answer "
                   "again instead of doing the work twice; the same key with another body is a 422; remembered "
                   "24 h",
}
HEADERS: dict[str, dict[str, Any]] = {
    "Idempotent-Replayed": {"description": "`true` when this answer replays the one first sent for this "
                                           "Idempotency-Key", "schema": {"type": "string", "enum": ["true"]}},
    "WWW-Authenticate": {"description": "`ApiKey`: send the key in the X-API-Key header",
                         "schema": {"type": "string"}},
    "Retry-After": {"description": "seconds to wait before retrying", "schema": {"type": "integer", "minimum": 0}},
    "Location": {"description": "URL of the job created (poll it with GET)", "schema": {"type": "string",
                                                                                      "format": "uri"}},
}
#: probes whose 503 is a state to watch, not a busy database to retry
NO_RETRY_AFTER = frozenset({"/readyz"})
#: (path, method) -> statuses that carry Location
LOCATION = {("/v1/maps/{map}/queries", "post"): ("200", "202")}


def _add_header(response: dict[str, Any], name: str) -> None:
    response.setdefault("headers", {})[name] = HEADERS[name]


def annotate(spec: dict[str, Any]) -> dict[str, Any]:
    """``spec`` with the headers declared (in place; returned for chaining)."""
    for path, ops in spec.get("paths", {}).items():
        for method, op in ops.items():
            responses = op.get("responses", {})
            if method == "post":
                params = op.setdefault("parameters", [])
                if not any(p.get("name") == IDEMPOTENCY_KEY["name"] for p in params):
                    params.append(dict(IDEMPOTENCY_KEY))
                for status, response in responses.items():
                    if status.startswith("2"):
                        _add_header(response, "Idempotent-Replayed")
            for status, name in (("401", "WWW-Authenticate"), ("503", "Retry-After")):
                if status in responses and path not in NO_RETRY_AFTER:
                    _add_header(responses[status], name)
            for status in LOCATION.get((path, method), ()):
                if status in responses:
                    _add_header(responses[status], "Location")
    return spec
