"""Log hygiene: API keys never reach the access log.

Browsers open the dashboard with ``?api_key=...``; uvicorn's access log writes the full request target, so the
filter below rewrites the key's value before any handler formats the record.
"""

from __future__ import annotations

import logging
import re

#: query parameters whose values are secrets.
SECRET_PARAMS = re.compile(r"((?:^|[?&;])api_key=)[^&;#\s]*", re.IGNORECASE)
REDACTED = "REDACTED"


def redact(text: str) -> str:
    return SECRET_PARAMS.sub(lambda m: m.group(1) + REDACTED, text)


class RedactSecrets(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.msg, str):
            record.msg = redact(record.msg)
        return True


def install_redaction(logger_names: tuple[str, ...] = ("uvicorn.access", "uvicorn.error")) -> None:
    """Add the filter once to each logger (called at start-up, after the server configured its logging)."""
    for name in logger_names:
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactSecrets) for f in logger.filters):
            logger.addFilter(RedactSecrets())
