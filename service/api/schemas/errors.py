"""The one error shape every non-2xx response has: ``{"error": {"field": ..., "message": ...}}``."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field


class ErrorDetail(BaseModel):
    field: str | None = Field(None, description="the offending field (dotted path, header or parameter), if any")
    message: str


class ErrorResponse(BaseModel):
    error: ErrorDetail


DESCRIPTIONS = {
    400: "Bad request",
    401: "Missing or unknown API key",
    403: "The API key lacks the role this route needs",
    404: "Not found",
    409: "Conflict with the stored state (or an Idempotency-Key request still in progress)",
    413: "Request body larger than the server's limit",
    415: "Unsupported Content-Type",
    422: "Invalid input; the error names the field",
    503: "Not ready, or the database is busy or full (nothing was written; retry after Retry-After)",
}


ERROR_SCHEMA_REF = {"$ref": "#/components/schemas/ErrorResponse"}


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries for these codes: always JSON, also on routes that answer HTML
    (gspr_service.main adds ErrorResponse to the spec's components)."""
    return {c: {"description": DESCRIPTIONS[c], "content": {"application/json": {"schema": ERROR_SCHEMA_REF}}}
            for c in codes}
