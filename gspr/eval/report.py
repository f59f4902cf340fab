"""Evaluation reports: a JSON record, a markdown table in the paper's layout, a recall@N curve and a hit map.

Figures are drawn with matplotlib's object API on an Agg canvas, so writing a report never touches pyplot's
global state or needs a display.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from gspr.eval.metrics import MethodResult


@dataclass(frozen=True)
class ReportConfig:
    #: the N of the table columns (the paper's AR@1 / AR@5 / AR@10).
    table_ns: tuple[int, ...] = (1, 5, 10)
    #: largest N drawn on the recall curve.
    curve_max_n: int = 25
    #: figure resolution.
    dpi: int = 120


@dataclass(frozen=True)
class EvaluationResult:
    """Several methods evaluated on one split (same queries and database)."""

    split_name: str
    query_xy: np.ndarray  # (Q, 2)
    db_xy: np.ndarray  # (D, 2)
    methods: tuple[MethodResult, ...]

    def __post_init__(self) -> None:
        if not self.methods:
            raise ValueError("methods: at least one method result is needed")
        for m in self.methods:
            if m.recall.num_queries != len(self.query_xy) or m.recall.num_database != len(self.db_xy):
                raise ValueError(f"methods: {m.name} was evaluated on another split ({m.recall.num_queries} queries)")
        names = [m.name for m in self.methods]
        if len(set(names)) != len(names):
            raise ValueError(f"methods: names must be unique, got {names}")

    def to_dict(self) -> dict:
        return {
            "split": self.split_name,
            "num_queries": int(len(self.query_xy)),
            "num_database": int(len(self.db_xy)),
            "methods": [m.to_dict() for m in self.methods],
        }


@dataclass(frozen=True)
class ReportFiles:
    json: Path
    table: Path
    recall_curve: Path
    hit_map: Path


def _table_columns(result: EvaluationResult, config: ReportConfig) -> list[tuple[str, float, int | None]]:
    """(header, radius, N) per column; N None means AR@1%."""
    radii = result.methods[0].recall.radii
    cols = [(f"AR@{n} ({r:g} m)", r, n) for r in radii for n in config.table_ns]
    if result.methods[0].recall.one_percent:
        cols.append((f"AR@1% ({radii[0]:g} m)", radii[0], None))
    return cols


def markdown_table(result: EvaluationResult, config: ReportConfig | None = None) -> str:
    """Rows = methods, columns = AR@1 / AR@5 / AR@10 at each radius (9 m first), then AR@1% and max F1; values
    in percent with two decimals ("-" where a method's ranked lists are shorter than N)."""
    config = config or ReportConfig()
    cols = _table_columns(result, config)
    header = ["Method", *(c[0] for c in cols), f"max F1 ({result.methods[0].recall.radii[0]:g} m)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    for m in result.methods:
        cells = [m.name]
        for _, r, n in cols:
            n_eff = m.recall.one_percent_n if n is None else n
            cells.append(f"{m.recall.recall_at(n_eff, r):.2f}" if m.recall.covers(n_eff) else "-")
        cells.append(f"{m.f1.f1:.3f}" if m.f1 is not None else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _recall_curve(result: EvaluationResult, config: ReportConfig) -> Figure:
    fig = Figure(figsize=(6.0, 4.0), dpi=config.dpi)
    ax = fig.add_subplot()
    for i, m in enumerate(result.methods):
        color = f"C{i}"
        for r, style in zip(m.recall.radii, ("-", "--", ":", "-.")):
            n, rec = m.recall.curve(r)
            keep = n <= config.curve_max_n
            ax.plot(n[keep], rec[keep], style, color=color, label=f"{m.name} ({r:g} m)")
    ax.set_xlabel("N (top-N candidates)")
    ax.set_ylabel("AR@N (%)")
    ax.set_ylim(0, 100)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"Recall@N, {result.split_name}")
    fig.tight_layout()
    return fig


def _hit_map(result: EvaluationResult, config: ReportConfig) -> Figure:
    cols = min(len(result.methods), 3)
    rows = math.ceil(len(result.methods) / cols)
    fig = Figure(figsize=(4.5 * cols, 4.5 * rows), dpi=config.dpi)
    r0 = result.methods[0].recall.radii[0]
    for i, m in enumerate(result.methods):
        ax = fig.add_subplot(rows, cols, i + 1)
        hit = m.recall.first_hit_rank[r0] == 0
        ax.scatter(result.db_xy[:, 0], result.db_xy[:, 1], s=2, c="0.75", label="database")
        ax.scatter(*result.query_xy[hit].T, s=8, c="tab:green", label=f"top-1 hit ({hit.sum()})")
        ax.scatter(*result.query_xy[~hit].T, s=8, c="tab:red", label=f"top-1 miss ({(~hit).sum()})")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{m.name}: AR@1 {m.recall.recall_at(1, r0):.1f}% ({r0:g} m)", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def _save(fig: Figure, path: Path) -> None:
    FigureCanvasAgg(fig)
    fig.savefig(path)


def write_report(
    result: EvaluationResult, out_dir: str | Path, title: str, command: str, config: ReportConfig | None = None
) -> ReportFiles:
    """Write ``report.json``, ``table.md``, ``recall_curve.png`` and ``hit_map.png`` under ``out_dir``.
    ``command`` is the command line that produced the numbers, recorded so that they can be reproduced."""
    config = config or ReportConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = ReportFiles(out / "report.json", out / "table.md", out / "recall_curve.png", out / "hit_map.png")
    table = markdown_table(result, config)
    files.table.write_text(f"# {title}\n\nSplit `{result.split_name}`; command: `{command}`\n\n{table}")
    _save(_recall_curve(result, config), files.recall_curve)
    _save(_hit_map(result, config), files.hit_map)
    payload = {
        "title": title,
        "command": command,
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        **result.to_dict(),
        "files": {k: v.name for k, v in vars(files).items()},
    }
    files.json.write_text(json.dumps(payload, indent=2))
    return files


def _recall(method: dict, key: str) -> dict[str, float]:
    """A report method's AR@N (percent, by str(N)) at the radius ``key``; refuses a radius it lacks."""
    recall = method["recall"].get(key)
    if recall is None:
        raise ValueError(f"reports: {method['name']} has no recall at {key} m")
    return recall


def merged_table(reports: list[dict], ns: tuple[int, ...] = (1, 5, 10), radius_m: float = 9.0) -> str:
    """One table over the rows of several ``report.json`` payloads of one split (an ablation study: one run per
    row), each row with the command that produced it. Refuses reports of different splits."""
    if not reports:
        raise ValueError("reports: at least one report is needed")
    splits = {r["split"] for r in reports}
    if len(splits) != 1:
        raise ValueError(f"reports: they come from different splits {sorted(splits)}; merge one split's reports")
    key = f"{radius_m:g}"
    header = ["Method", *(f"AR@{n} ({key} m)" for n in ns), f"max F1 ({key} m)", "command"]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(ns) + 1) + ["---"]) + "|"]
    for report in reports:
        for m in report["methods"]:
            recall = _recall(m, key)
            cells = [m["name"], *(f"{recall[str(n)]:.2f}" if str(n) in recall else "-" for n in ns),
                     f"{m['f1']['max_f1']:.3f}" if m.get("f1") else "-", f"`{report['command']}`"]
            lines.append("| " + " | ".join(cells) + " |")
    return f"Split `{splits.pop()}`\n\n" + "\n".join(lines) + "\n"


def _hits(method: dict, ns: tuple[int, ...], key: str) -> dict[int, int | None]:
    """Queries found in a method's top N, for each N of ``ns`` (recall is stored as a percentage of its queries;
    None where the ranked lists were shorter than N)."""
    recall = _recall(method, key)
    return {n: None if str(n) not in recall else round(recall[str(n)] * method["num_queries"] / 100) for n in ns}


def _top1(method: dict, key: str) -> list[bool] | None:
    """Per query, whether the method's first result is a true place (None for reports without ranks)."""
    ranks = method.get("first_hit_rank", {}).get(key)
    return None if ranks is None else [r == 0 for r in ranks]


def pooled_table(reports: list[dict], ns: tuple[int, ...] = (1, 5, 10), radius_m: float = 9.0) -> str:
    """One table over reports of *different* splits (towns): per method, its top-1 hits on each split and its
    recall pooled over all of them (hits summed over queries summed), so several small towns read as one
    larger test set. A method missing from a split gets no pooled figures; a split given twice is refused.
    With per-query ranks in every report, the last column pairs each method with the first row's, query by
    query: top-1 hits only it has / only the first row has (the discordant pairs a sign test counts)."""
    if not reports:
        raise ValueError("reports: at least one report is needed")
    splits = [r["split"] for r in reports]
    if len(set(splits)) != len(splits):
        raise ValueError("reports: a split is given twice; pooling would count its queries twice")
    key = f"{radius_m:g}"
    towns = [s.split(":")[0] for s in splits]
    names = list(dict.fromkeys(m["name"] for r in reports for m in r["methods"]))
    rows = {name: [next((m for m in r["methods"] if m["name"] == name), None) for r in reports] for name in names}
    first_top1 = [None if m is None else _top1(m, key) for m in rows[names[0]]]

    def paired(found: list[dict | None]) -> str:
        """'+a / -b' over the splits: top-1 hits of this method the first row lacks, and the reverse."""
        gained = lost = 0
        for mine, theirs in zip(found, first_top1):
            ours = None if mine is None else _top1(mine, key)
            if ours is None or theirs is None:
                return "-"
            gained += sum(a and not b for a, b in zip(ours, theirs))
            lost += sum(b and not a for a, b in zip(ours, theirs))
        return f"+{gained} / -{lost}"

    header = ["Method", *(f"{t} AR@1" for t in towns), *(f"pooled AR@{n} ({key} m)" for n in ns),
              f"top-1 vs {names[0]}"]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    for name, found in rows.items():
        hits = [None if m is None else _hits(m, (1, *ns), key) for m in found]
        cells = [name, *("-" if m is None else f"{h[1]}/{m['num_queries']}" for m, h in zip(found, hits))]
        total = None if None in found else sum(m["num_queries"] for m in found)
        for n in ns:
            found_n = None if total is None else [h[n] for h in hits]
            if found_n is None or None in found_n:
                cells.append("-")
            else:
                cells.append(f"{100 * sum(found_n) / total:.2f} ({sum(found_n)}/{total})")
        cells.append(paired(found))
        lines.append("| " + " | ".join(cells) + " |")
    commands = "\n".join(f"- {t}: `{r['command']}`" for t, r in zip(towns, reports))
    return "\n".join(lines) + "\n\nCommands:\n\n" + commands + "\n"


__all__ = ["EvaluationResult", "ReportConfig", "ReportFiles", "markdown_table", "merged_table", "pooled_table",
           "write_report"]
