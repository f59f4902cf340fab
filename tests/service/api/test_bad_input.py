"""Every case of the bad-input catalogue (tests/service/api/bad_input.py) gets its 4xx, naming the field, on a
real app with its lifespan running; docs/bad-input.md is the table those outcomes render to."""

from __future__ import annotations

import pytest

from tests.service.api.bad_input import CASES, DOC_PATH, Outcome, collect, render


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory) -> dict[str, Outcome]:
    return collect(tmp_path_factory.mktemp("bad-input"))


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_input_gets_a_4xx_naming_the_problem(outcomes, case):
    got = outcomes[case.name]
    assert 400 <= got.status < 500
    assert (got.status, got.field) == (case.status, case.field), got
    assert case.message in got.message, got


def test_catalogue_table_is_current(outcomes):
    committed = DOC_PATH.read_text() if DOC_PATH.exists() else ""
    assert committed == render(outcomes), (
        "docs/bad-input.md is stale: regenerate it with `PYTHONPATH=. python -m tests.service.api.bad_input`")
