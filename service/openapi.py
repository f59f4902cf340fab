"""Write (or check) the committed OpenAPI spec: ``python -m gspr_service.openapi [--check]``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from gspr_service.core.config import Settings
from gspr_service.main import create_app

SPEC_PATH = Path(__file__).resolve().parent.parent / "openapi" / "openapi.json"


def render_spec() -> str:
    """The app's spec as stable, diff-friendly JSON (settings do not enter it)."""
    return json.dumps(create_app(Settings()).openapi(), indent=2, sort_keys=True) + "\n"


def main(argv: list[str]) -> int:
    spec = render_spec()
    if "--check" in argv:
        if not SPEC_PATH.is_file() or SPEC_PATH.read_text() != spec:
            print(f"{SPEC_PATH} is out of date: run python -m gspr_service.openapi", file=sys.stderr)
            return 1
        return 0
    SPEC_PATH.parent.mkdir(parents=True, exist_ok=True)
    SPEC_PATH.write_text(spec)
    print(f"wrote {SPEC_PATH}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
