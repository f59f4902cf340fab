"""The service's typer commands (``gspr serve`` itself runs in tests.service.conftest.live_server)."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from gspr_service.cli import app


def test_serve_names_a_bad_setting():
    result = CliRunner().invoke(app, ["serve", "--executor", "spark"], env={"COLUMNS": "200"})
    assert result.exit_code == 2
    assert "executor (option or GSPR_EXECUTOR)" in result.output and "'local' or 'ray'" in result.output


def test_serve_reads_settings_from_the_environment():
    result = CliRunner().invoke(app, ["serve"], env={"GSPR_WORKERS": "0", "COLUMNS": "200"})
    assert result.exit_code == 2 and "workers (option or GSPR_WORKERS)" in result.output


@pytest.mark.long
def test_demo_ingests_queries_and_reports_recall(sim_dataset, descriptor_model):
    result = CliRunner().invoke(app, ["demo", "--dataset", str(sim_dataset), "--model", str(descriptor_model),
                                      "--queries", "1", "--k", "2"], env={"COLUMNS": "200"})
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert any(line.startswith("query sim-seed1/traversal_01/000001") for line in lines)
    assert sum(line.strip().startswith(("1. place", "2. place")) for line in lines) == 2
    summary = [line for line in lines if "AR@1" in line]
    assert summary and "AR@5" in summary[0] and "AR@10" in summary[0]
