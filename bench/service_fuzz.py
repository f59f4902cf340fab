"""A larger schemathesis run than the test suite's: every operation of the committed spec (openapi/openapi.json)
with N generated requests, in process over the ASGI app with its lifespan running (SQLite, local pool).
Prints requests, server errors and spec failures per operation.

    PYTHONPATH=. python bench/service_fuzz.py --examples 200 --json out/service_fuzz.json
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
from dataclasses import asdict
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", type=int, default=200, help="generated requests per operation")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="write the report here")
    args = ap.parse_args()

    from tests.service.api.fuzz import fuzz, known_targets
    from tests.service.conftest import make_settings, running_client
    from tests.service.jobs.work_functions import range_histogram

    with (tempfile.TemporaryDirectory(prefix="gspr-fuzz-") as root,
          running_client(make_settings(Path(root), max_body_bytes=256 * 1024), range_histogram) as client):
        report = fuzz(client.app, known_targets(client), args.examples, args.seed)
    for o in report.operations:
        statuses = " ".join(f"{s}:{n}" for s, n in sorted(o.statuses.items()))
        print(f"{o.operation:64s} {o.cases:5d}  {statuses}  {'FAIL' if o.failure else 'ok'}")
    print(f"{report.cases} requests, {report.server_errors} server errors, {len(report.failures)} operations failing "
          f"a check, {report.seconds:.1f} s")
    for o in report.failures:
        print(f"\n{o.operation}:\n{o.failure}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "examples_per_operation": args.examples, "seed": args.seed, "requests": report.cases,
            "server_errors": report.server_errors, "failing_operations": len(report.failures),
            "seconds": report.seconds, "machine": platform.machine(), "python": platform.python_version(),
            "operations": [asdict(o) for o in report.operations]}, indent=2))
    sys.exit(1 if report.failures or report.server_errors else 0)


if __name__ == "__main__":
    main()
