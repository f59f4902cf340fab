"""The service's typer commands (``gspr serve`` itself runs in tests.service.conftest.live_server)."""

from __future__ import annotations

from typer.testing import CliRunner

from service.cli import app


def test_serve_names_a_bad_setting():
    result = CliRunner().invoke(app, ["serve", "--executor", "spark"], env={"COLUMNS": "200"})
    assert result.exit_code == 2
    assert "executor (option or GSPR_EXECUTOR)" in result.output and "'local' or 'ray'" in result.output


def test_serve_reads_settings_from_the_environment():
    result = CliRunner().invoke(app, ["serve"], env={"GSPR_WORKERS": "0", "COLUMNS": "200"})
    assert result.exit_code == 2 and "workers (option or GSPR_WORKERS)" in result.output
