import json

import numpy as np
import pytest

from gspr.eval.metrics import EvalConfig, evaluate_method
from gspr.eval.report import (EvaluationResult, ReportConfig, markdown_table, merged_table, pooled_table,
                              write_report)


def toy_result():
    rng = np.random.default_rng(0)
    db_xy = np.stack([np.arange(0, 300, 3.0), np.zeros(100)], axis=1)
    query_xy = db_xy[::4] + rng.normal(0, 2.0, (25, 2))
    true_rows = np.arange(0, 100, 4)
    cfg = EvalConfig(ns=(1, 5, 10), top_k=12)
    methods = []
    for name, p_first in (("good", 0.8), ("poor", 0.2)):
        ranked = np.stack([rng.permutation(100)[:12] for _ in range(25)])
        lucky = rng.random(25) < p_first
        ranked[lucky, 0] = true_rows[lucky]  # the right place first for these queries
        dist = np.sort(rng.random((25, 12)), axis=1)
        methods.append(evaluate_method(name, query_xy, db_xy, ranked, dist, cfg))
    return EvaluationResult("toy_test", query_xy, db_xy, tuple(methods))


def parse_table(md):
    rows = [line.strip("|").split("|") for line in md.splitlines() if line.startswith("|")]
    header = [c.strip() for c in rows[0]]
    return header, {r[0].strip(): dict(zip(header[1:], (c.strip() for c in r[1:]))) for r in rows[2:]}


def test_write_report_files_and_numbers(tmp_path):
    result = toy_result()
    files = write_report(result, tmp_path / "rep", "Toy evaluation", "gspr eval run --split toy")
    for path in (files.json, files.table, files.recall_curve, files.hit_map):
        assert path.exists() and path.stat().st_size > 0
    for png in (files.recall_curve, files.hit_map):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    header, table = parse_table(files.table.read_text())
    assert header[:7] == ["Method", "AR@1 (9 m)", "AR@5 (9 m)", "AR@10 (9 m)", "AR@1 (18 m)", "AR@5 (18 m)", "AR@10 (18 m)"]
    assert list(table) == ["good", "poor"]
    for m in result.methods:
        for n in (1, 5, 10):
            for r in (9, 18):
                assert float(table[m.name][f"AR@{n} ({r} m)"]) == pytest.approx(m.recall.recall_at(n, r), abs=0.005)
        assert float(table[m.name]["max F1 (9 m)"]) == pytest.approx(m.f1.f1, abs=5e-4)
    # the good method must read better than the poor one in the table, not only in memory
    assert float(table["good"]["AR@1 (9 m)"]) > float(table["poor"]["AR@1 (9 m)"])

    report = json.loads(files.json.read_text())
    assert report["title"] == "Toy evaluation" and report["command"] == "gspr eval run --split toy"
    assert report["num_queries"] == 25 and report["num_database"] == 100
    got = {m["name"]: m for m in report["methods"]}
    assert got["good"]["recall"]["9"]["5"] == result.methods[0].recall.recall_at(5, 9)
    assert got["poor"]["f1"]["max_f1"] == result.methods[1].f1.f1


def test_table_marks_n_beyond_the_ranked_lists():
    result = toy_result()
    _, table = parse_table(markdown_table(result, ReportConfig(table_ns=(1, 20))))
    assert table["good"]["AR@20 (9 m)"] == "-"


def test_mismatched_methods_rejected():
    result = toy_result()
    with pytest.raises(ValueError, match="methods"):
        EvaluationResult("x", result.query_xy[:3], result.db_xy, result.methods)
    with pytest.raises(ValueError, match="methods"):
        EvaluationResult("x", result.query_xy, result.db_xy, (result.methods[0], result.methods[0]))


def test_merged_table_gives_each_report_its_rows_and_command(tmp_path):
    from typer.testing import CliRunner

    from gspr.cli import app

    result = toy_result()
    write_report(result, tmp_path / "a", "run a", "gspr eval run --row a")
    only_poor = EvaluationResult("toy_test", result.query_xy, result.db_xy, result.methods[1:])
    write_report(only_poor, tmp_path / "b", "run b", "gspr eval run --row b")
    out = CliRunner().invoke(app, ["eval", "table", str(tmp_path / "a"), str(tmp_path / "b"), "--out",
                                   str(tmp_path / "t.md"), "--title", "Feature ablations"])
    assert out.exit_code == 0, out.output
    text = (tmp_path / "t.md").read_text()
    assert text.startswith("# Feature ablations") and "Split `toy_test`" in text
    rows = [line.strip("|").split("|") for line in text.splitlines() if line.startswith("| ")][1:]
    assert [(r[0].strip(), r[-1].strip()) for r in rows] == [
        ("good", "`gspr eval run --row a`"), ("poor", "`gspr eval run --row a`"), ("poor", "`gspr eval run --row b`")]
    assert float(rows[0][1]) == pytest.approx(result.methods[0].recall.recall_at(1, 9), abs=0.005)
    other = EvaluationResult("other_split", result.query_xy, result.db_xy, result.methods)
    write_report(other, tmp_path / "c", "run c", "gspr eval run --row c")
    mixed = CliRunner().invoke(app, ["eval", "table", str(tmp_path / "a"), str(tmp_path / "c"), "--out",
                                     str(tmp_path / "u.md")])
    assert mixed.exit_code == 2 and "different splits" in mixed.output and not (tmp_path / "u.md").exists()
    (tmp_path / "d").mkdir()
    missing = CliRunner().invoke(app, ["eval", "table", str(tmp_path / "d"), "--out", str(tmp_path / "v.md")])
    assert missing.exit_code == 2 and "has no readable report.json" in missing.output
    with pytest.raises(ValueError, match="at least one"):
        merged_table([])


def test_pooled_table_sums_hits_over_towns_and_pairs_queries(tmp_path):
    from typer.testing import CliRunner

    from gspr.cli import app

    result = toy_result()  # town a: 25 queries
    write_report(result, tmp_path / "a", "town a", "gspr eval run --data a")
    # town b: 10 queries; "good" finds all of them first, "poor" only the first 3
    rng = np.random.default_rng(7)
    db_xy = np.stack([np.arange(0, 90, 3.0), np.zeros(30)], axis=1)
    query_xy = db_xy[::3] + rng.normal(0, 1.0, (10, 2))
    cfg = EvalConfig(ns=(1, 5, 10), top_k=12)
    own = np.arange(0, 30, 3)
    methods_b = []
    for name, found in (("good", 10), ("poor", 3)):
        ranked = np.stack([rng.permutation(np.setdiff1d(np.arange(30), own[q] + np.arange(-3, 4)))[:12]
                           for q in range(10)])  # nothing within 9 m ...
        ranked[:found, 0] = own[:found]  # ... except each found query's own place, first
        methods_b.append(evaluate_method(name, query_xy, db_xy, ranked, np.sort(rng.random((10, 12)), axis=1), cfg))
    write_report(EvaluationResult("town_b: db t0", query_xy, db_xy, tuple(methods_b)), tmp_path / "b", "town b",
                 "gspr eval run --data b")

    out = CliRunner().invoke(app, ["eval", "table", str(tmp_path / "a"), str(tmp_path / "b"), "--pool", "--out",
                                   str(tmp_path / "p.md"), "--title", "Night towns"])
    assert out.exit_code == 0, out.output
    text = (tmp_path / "p.md").read_text()
    header, table = parse_table(text)
    assert header[1:3] == ["toy_test AR@1", "town_b AR@1"] and header[-1] == "top-1 vs good"
    top1 = {m.name: m.recall.first_hit_rank[9.0] == 0 for m in result.methods}
    good_a, poor_a = int(top1["good"].sum()), int(top1["poor"].sum())
    assert (table["good"]["toy_test AR@1"], table["good"]["town_b AR@1"]) == (f"{good_a}/25", "10/10")
    assert table["poor"]["town_b AR@1"] == "3/10"
    assert table["good"]["pooled AR@1 (9 m)"] == f"{100 * (good_a + 10) / 35:.2f} ({good_a + 10}/35)"
    assert table["poor"]["pooled AR@1 (9 m)"] == f"{100 * (poor_a + 3) / 35:.2f} ({poor_a + 3}/35)"
    gained = int((top1["poor"] & ~top1["good"]).sum())
    lost = int((top1["good"] & ~top1["poor"]).sum()) + 7  # town b: the 7 queries only "good" finds
    assert table["poor"]["top-1 vs good"] == f"+{gained} / -{lost}" and table["good"]["top-1 vs good"] == "+0 / -0"
    assert "`gspr eval run --data b`" in text

    a = json.loads((tmp_path / "a" / "report.json").read_text())
    only_good = {**a, "split": "town_c: db t0", "methods": a["methods"][:1]}
    _, partial = parse_table(pooled_table([a, only_good]))
    assert partial["poor"]["town_c AR@1"] == "-" and partial["poor"]["pooled AR@1 (9 m)"] == "-"
    with pytest.raises(ValueError, match="twice"):
        pooled_table([a, a])
