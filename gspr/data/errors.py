"""Errors raised at the data boundary; the service maps them to 4xx responses naming the field."""

from __future__ import annotations


class WindowValidationError(ValueError):
    """A sensor window (or its wire form) is malformed. ``field`` is a dotted path such as
    ``frames[0].cameras[2].K``; ``message`` says what was expected."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message

    def __reduce__(self):
        # pickled from a worker process: rebuilt from both fields (the default would pass only the joined text)
        return (type(self), (self.field, self.message))
