"""Command line for evaluation: build a split from frame records, score descriptors on a split.

Its commands are mounted as ``gspr eval split`` and ``gspr eval score`` (gspr.cli).
"""

from __future__ import annotations

import csv
import shlex
import sys
from pathlib import Path

import numpy as np
import typer

from gspr.eval.splits import FrameTable, Split, SplitConfig, make_split

app = typer.Typer(help="Place-recognition evaluation: splits, AR@N / max F1, reports.", no_args_is_help=True)

#: columns a frames CSV must have.
FRAME_COLUMNS = ("id", "traversal", "index", "x", "y", "timestamp")


def read_frames_csv(path: Path) -> FrameTable:
    """Frame records from a CSV with a header naming at least ``FRAME_COLUMNS`` (timestamp in seconds)."""
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in FRAME_COLUMNS if c not in (reader.fieldnames or ())]
        if missing:
            raise typer.BadParameter(f"{path}: missing columns {missing}", param_hint="FRAMES")
        rows = list(reader)
    try:
        return FrameTable(
            ids=np.array([int(r["id"]) for r in rows], dtype=np.int64),
            traversal=np.array([r["traversal"] for r in rows], dtype=str),
            index=np.array([int(r["index"]) for r in rows], dtype=np.int64),
            xy=np.array([[float(r["x"]), float(r["y"])] for r in rows], dtype=np.float64).reshape(-1, 2),
            timestamp=np.array([float(r["timestamp"]) for r in rows], dtype=np.float64),
        )
    except ValueError as exc:
        raise typer.BadParameter(f"{path}: {exc}", param_hint="FRAMES") from exc


def _names(value: str | None) -> list[str] | None:
    return [v for v in value.split(",") if v] if value else None


@app.command("split")
def split_command(
    frames: Path = typer.Argument(..., exists=True, dir_okay=False, help="CSV: id,traversal,index,x,y,timestamp"),
    out: Path = typer.Option(..., "--out", help="write the split here (.npz or .json)"),
    name: str = typer.Option("split", help="name recorded in the split"),
    db_traversals: str = typer.Option(None, help="comma-separated traversals the database may use"),
    query_traversals: str = typer.Option(None, help="comma-separated traversals the queries may use"),
    time_cutoff: float = typer.Option(None, help="database before, queries at or after this timestamp"),
    db_spacing: float = typer.Option(SplitConfig.db_spacing_m, help="database thinning distance, m"),
    query_spacing: float = typer.Option(SplitConfig.query_spacing_m, help="query thinning distance, m"),
    query_radius: float = typer.Option(SplitConfig.query_db_radius_m, help="max query-to-database distance, m"),
) -> None:
    """Database every 3 m, queries every 9 m with a database frame within 9 m."""
    config = SplitConfig(db_spacing_m=db_spacing, query_spacing_m=query_spacing, query_db_radius_m=query_radius)
    split = make_split(
        read_frames_csv(frames),
        config,
        database_traversals=_names(db_traversals),
        query_traversals=_names(query_traversals),
        time_cutoff=time_cutoff,
        name=name,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".json":
        split.to_json(out)
    else:
        split.save_npz(out)
    typer.echo(f"{split.name}: {split.num_database} database frames, {split.num_queries} queries -> {out}")


def _load_split(path: Path) -> Split:
    return Split.from_json(path) if path.suffix == ".json" else Split.load_npz(path)


def _load_descriptors(path: Path, rows: int, what: str) -> np.ndarray:
    desc = np.load(path, allow_pickle=False)
    if desc.ndim != 2 or desc.shape[0] != rows:
        raise typer.BadParameter(f"{path}: expected ({rows}, dim) {what} descriptors, got {desc.shape}", param_hint="--method")
    return desc


@app.command("score")
def score_command(
    split_path: Path = typer.Argument(..., exists=True, dir_okay=False, help="split written by `split` (.npz/.json)"),
    method: list[str] = typer.Option(
        ..., help="NAME=DB.npy,QUERY.npy: descriptors row-aligned with the split's database / query ids; repeatable"
    ),
    out: Path = typer.Option(..., "--out", help="report directory"),
    title: str = typer.Option("Place-recognition evaluation", help="report title"),
    index: str = typer.Option("exact", help="retrieval index: exact | hnsw"),
) -> None:
    """AR@1/5/10/20/1% at 9 m and 18 m and max F1 for each method; writes report.json, table.md and plots."""
    from gspr.eval.metrics import EvalConfig, evaluate_method, search_topk  # scipy, matplotlib: not for --help
    from gspr.eval.report import EvaluationResult, write_report

    split = _load_split(split_path)
    config = EvalConfig()
    results = []
    for spec in method:
        name, sep, paths = spec.partition("=")
        db_path, comma, q_path = paths.partition(",")
        if not (sep and comma and name):
            raise typer.BadParameter(f"expected NAME=DB.npy,QUERY.npy, got {spec!r}", param_hint="--method")
        db = _load_descriptors(Path(db_path), split.num_database, "database")
        queries = _load_descriptors(Path(q_path), split.num_queries, "query")
        rows, dist = search_topk(db, queries, config.k_for(split.num_database), kind=index)
        results.append(evaluate_method(name, split.query_xy, split.database_xy, rows, dist, config))
    result = EvaluationResult(split.name, split.query_xy, split.database_xy, tuple(results))
    files = write_report(result, out, title, shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]]))
    typer.echo(files.table.read_text())


__all__ = ["app", "read_frames_csv", "score_command", "split_command"]
