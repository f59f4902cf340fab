"""Domain errors raised below the API layer; gspr_service.api.errors maps them to 409 / 422 naming the field."""

from __future__ import annotations


class FieldError(ValueError):
    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message

    def __reduce__(self):
        # pickled from a worker process: rebuilt from both fields (the default would pass only the joined text)
        return (type(self), (self.field, self.message))


class InvalidInput(FieldError):
    """The request is well-formed but names something unusable (a missing dataset, a wrong pose kind)."""


class Conflict(FieldError):
    """The request contradicts what is stored (a window index re-sent with different content)."""
