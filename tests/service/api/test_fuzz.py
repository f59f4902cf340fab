"""Schemathesis over the committed spec, in process: no server error, and every response as the spec says
(status, content type, headers, schema). A bounded run here; ``python bench/service_fuzz.py`` runs more."""

from __future__ import annotations

import pytest

pytest.importorskip("schemathesis", reason="schemathesis is in the test extra (pip install '.[test]')")

from tests.service.api.fuzz import fuzz, known_targets  # noqa: E402
from tests.service.conftest import make_settings, running_client  # noqa: E402

#: generated requests per operation in the test suite (20 operations: about 300 requests, ~20 s here).
EXAMPLES_PER_OPERATION = 15


@pytest.mark.slow
def test_fuzzed_requests_get_no_server_error_and_match_the_spec(tmp_path):
    from tests.service.jobs.work_functions import range_histogram

    with running_client(make_settings(tmp_path, max_body_bytes=256 * 1024), range_histogram) as client:
        report = fuzz(client.app, known_targets(client), EXAMPLES_PER_OPERATION)
    failures = {o.operation: o.failure for o in report.failures}
    assert not failures, "\n\n".join(f"{op}:\n{msg}" for op, msg in failures.items())
    assert report.server_errors == 0
    assert report.cases >= 10 * len(report.operations) // 2  # it did run: a few operations have one case
    reached = {s for o in report.operations for s in o.statuses}
    assert {200, 201, 404, 422} <= reached  # past the 404s into accepted and rejected bodies
