"""Decoding window bodies at the edge: every malformed body becomes a WindowValidationError (a 422)."""

from __future__ import annotations

from gspr.data.codec import decode_window
from gspr.data.errors import WindowValidationError
from gspr.data.window import SensorWindow

#: what a codec bug on hostile input can raise instead of a WindowValidationError; never a 500 for bad input.
DECODE_ERRORS = (TypeError, ValueError, OverflowError, KeyError, IndexError, AttributeError, MemoryError)


def decode_body(data: bytes, fmt: str) -> SensorWindow:
    """The body as a validated window whose images are checked but not kept (see ``window_from_wire``): the
    API stores the bytes as received and keeps only the window's facts; the workers decode it in full."""
    try:
        return decode_window(data, fmt, pixels=False)  # type: ignore[arg-type]
    except WindowValidationError:
        raise
    except DECODE_ERRORS as exc:
        raise WindowValidationError("body", f"is not a valid window ({type(exc).__name__}: {exc})") from None
