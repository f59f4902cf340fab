"""bench/README.md's generated tables must be what bench/results/*.json give, so a figure cannot drift from the
run that produced it."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _generator(bench: Path):
    spec = importlib.util.spec_from_file_location("make_readme_under_test", bench / "make_readme.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_committed_readme_matches_the_reports():
    generator = _generator(ROOT / "bench")
    assert generator.main(["--check"]) == 0, "bench/README.md is stale: run python bench/make_readme.py"


def test_every_committed_report_is_shown():
    generator = _generator(ROOT / "bench")
    shown = {row.report for row in generator.ROWS}
    reports = {p.name for p in (ROOT / "bench" / "results").glob("*.json")}
    assert reports <= shown, f"reports without a row in bench/make_readme.py ROWS: {sorted(reports - shown)}"


@pytest.fixture()
def bench_copy(tmp_path: Path) -> Path:
    bench = tmp_path / "bench"
    (bench / "results").mkdir(parents=True)
    shutil.copy(ROOT / "bench" / "make_readme.py", bench)
    shutil.copy(ROOT / "bench" / "README.md", bench)
    for report in (ROOT / "bench" / "results").glob("*.json"):
        shutil.copy(report, bench / "results")
    return bench


def test_a_changed_report_makes_the_readme_stale_until_regenerated(bench_copy: Path, capsys):
    path = bench_copy / "results" / "cli_startup.json"
    report = json.loads(path.read_text())
    report["runs"]["gspr --help"]["median_s"] = 0.4321
    path.write_text(json.dumps(report))
    generator = _generator(bench_copy)
    assert generator.main(["--check"]) == 1
    assert "0.432" in capsys.readouterr().out
    assert generator.main([]) == 0
    assert "median 0.432 s" in (bench_copy / "README.md").read_text()
    assert generator.main(["--check"]) == 0


def test_a_hand_edited_figure_is_caught(bench_copy: Path):
    readme = bench_copy / "README.md"
    text = readme.read_text()
    assert "**0 errors**, 121 req/s" in text
    readme.write_text(text.replace("**0 errors**, 121 req/s", "**0 errors**, 150 req/s", 1))
    assert _generator(bench_copy).main(["--check"]) == 1


def test_a_missing_block_is_an_error(bench_copy: Path):
    readme = bench_copy / "README.md"
    readme.write_text(readme.read_text().replace("<!-- end generated: index backends -->", ""))
    with pytest.raises(SystemExit, match="index backends"):
        _generator(bench_copy).main(["--check"])


def test_machine_column_reads_the_recorded_load():
    generator = _generator(ROOT / "bench")
    idle = {"machine": {"cpus": 2}, "load_before": {"1m": 0.4, "5m": 1.0}, "runs": [{"load_average_after": [1.2, 0, 0]}]}
    assert generator.machine_cell(idle) == "2 cores, idle (load 0.4-1.2)"
    busy = {"machine": "vm (x86_64, 2 cores)", "load_average_1m": 6.04}
    assert generator.machine_cell(busy) == "2 cores, shared (load 6.0)"
    assert generator.machine_cell({"machine": {"cores": 2}}) == "2 cores, load not recorded"
