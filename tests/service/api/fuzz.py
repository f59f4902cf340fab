"""Schemathesis against the committed spec (openapi/openapi.json), in process over the ASGI app.

Every operation of the spec gets ``max_examples`` generated requests (valid and invalid parameters and
bodies, with the admin key); each response must not be a server error and must match the spec: a documented
status code, content type, headers and schema. Used by tests/service/api/test_fuzz.py (a bounded run) and
bench/service_fuzz.py (a larger one).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import hypothesis
import schemathesis
from hypothesis import HealthCheck
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.python.asgi import ASGIClient
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from gspr.data.codec import encode_window
from tests.factories import make_window
from tests.service.conftest import ADMIN, MSGPACK

SPEC_PATH = Path(__file__).resolve().parents[3] / "openapi" / "openapi.json"
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_headers_conformance,
          response_schema_conformance]


@dataclass
class OperationReport:
    operation: str
    cases: int = 0
    statuses: dict[int, int] = field(default_factory=dict)
    failure: str | None = None


@dataclass
class FuzzReport:
    operations: list[OperationReport]
    seconds: float

    @property
    def cases(self) -> int:
        return sum(o.cases for o in self.operations)

    @property
    def server_errors(self) -> int:
        return sum(n for o in self.operations for s, n in o.statuses.items() if s >= 500)

    @property
    def failures(self) -> list[OperationReport]:
        return [o for o in self.operations if o.failure is not None]


def known_targets(client) -> dict[str, str]:
    """A map with a traversal, a place and a job, so that generated requests reach past the 404s: half of
    the cases of every operation but the DELETEs name these instead of random path parameters."""
    assert client.post("/v1/admin/maps", json={"name": "fz", "descriptor_dim": 8}, headers=ADMIN).status_code == 201
    assert client.post("/v1/admin/maps/fz/traversals", json={"name": "db"}, headers=ADMIN).status_code == 201
    r = client.post("/v1/admin/maps/fz/traversals/db/places", headers=ADMIN, json={"places": [
        {"window_index": 0, "timestamp": 1.0, "pose": [1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1],
         "descriptor": [1.0] * 8}]})
    assert r.status_code in (200, 201), r.text
    place_id = client.get("/v1/maps/fz/places/1", headers=ADMIN)
    assert place_id.status_code == 200, place_id.text
    job = client.post("/v1/maps/fz/queries", content=encode_window(make_window().as_query()),
                      headers={**ADMIN, "content-type": MSGPACK})
    assert job.status_code == 202, job.text
    return {"map": "fz", "traversal": "db", "place_id": "1", "job_id": job.json()["id"], "index": "1"}


def fuzz(app, known: dict[str, str], max_examples: int, seed: int = 0) -> FuzzReport:
    """Run every operation of the committed spec against ``app``, whose lifespan the caller runs (a
    ``with TestClient(app)``): the session is not entered, so schemathesis does not start a second one.
    ``known`` maps path parameters to existing names (``known_targets``)."""
    schema = schemathesis.openapi.from_path(SPEC_PATH)
    schema.app = app
    session = ASGIClient(app)
    reports = []
    t0 = time.perf_counter()
    for result in schema.get_all_operations():
        operation = result.ok()
        report = OperationReport(operation.label)
        reports.append(report)
        try:
            _fuzz_operation(operation, session, report, known, max_examples, seed)
        except (Exception, BaseExceptionGroup) as exc:  # noqa: BLE001 - a failed check is a finding; go on
            report.failure = f"{type(exc).__name__}: {exc}"[:4000]
    return FuzzReport(reports, time.perf_counter() - t0)


def _fuzz_operation(operation, session: ASGIClient, report: OperationReport, known: dict[str, str],
                    max_examples: int, seed: int) -> None:
    cases = st.one_of(operation.as_strategy(GenerationMode.POSITIVE), operation.as_strategy(GenerationMode.NEGATIVE))

    @hypothesis.settings(max_examples=max_examples, deadline=None, database=None,
                         suppress_health_check=list(HealthCheck), phases=[hypothesis.Phase.generate])
    @hypothesis.seed(seed)
    @hypothesis.given(case=cases, use_known=st.booleans())
    def run(case, use_known: bool) -> None:
        if use_known and case.method.upper() != "DELETE" and case.path_parameters:
            case.path_parameters = {k: known.get(k, v) for k, v in case.path_parameters.items()}
        response = case.call(session=session, headers=ADMIN)
        report.cases += 1
        report.statuses[response.status_code] = report.statuses.get(response.status_code, 0) + 1
        case.validate_response(response, checks=CHECKS, headers=ADMIN)

    run()
