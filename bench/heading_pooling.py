"""Heading pooling probe: a model's top-N recall when the descriptor is pooled over 1, 2, 4 or 8 headings
(the cloud turned about z, descriptors summed and renormalised), and when each query is instead compared at
every heading (minimum distance), on the windows of one dataset in a scene cache.

    PYTHONPATH=. python bench/heading_pooling.py --model gspr/models/gspr-fast-cpu.pt \
        --cache cache/train-fast-cpu --dataset train-s3 --json out/heading_pooling.json

Database: the dataset's first traversal; queries: every window of its other traversals with a database window
within 9 m (no 9 m thinning: a probe, not the paper's protocol; ``gspr eval run`` is that). The model's own
``headings`` setting is overridden. Recall per query traversal shows the forward / reversed split.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from bench._machine import write_report
from gspr.eval.metrics import recall_at_n
from gspr.gdg.augment import rotate_rows_z
from gspr.gdg.cache import CacheEntry, SceneCache
from gspr.gdg.checkpoint import load_model
from gspr.gdg.model import GDGModel

RADIUS_M = 9.0
NS = (1, 5, 10)


def _descriptors(model: GDGModel, cache: SceneCache, entries: list[CacheEntry], yaw_rad: float = 0.0) -> np.ndarray:
    rows = torch.from_numpy(np.stack([cache.load(e.key)[: model.config.input_rows] for e in entries]))
    rows = rotate_rows_z(rows, yaw_rad) if yaw_rad else rows
    return np.concatenate([model.describe(rows[i : i + 16]) for i in range(0, len(rows), 16)])


def _recall(ranked: np.ndarray, queries: list[CacheEntry], database: list[CacheEntry]) -> dict:
    q_xy = np.array([[e.x, e.y] for e in queries])
    db_xy = np.array([[e.x, e.y] for e in database])
    total = recall_at_n(q_xy, db_xy, ranked, radii=(RADIUS_M,), ns=NS, one_percent=False)
    per = {}
    for name in sorted({e.traversal for e in queries}):
        mask = np.array([e.traversal == name for e in queries])
        per[name] = recall_at_n(q_xy[mask], db_xy, ranked[mask], radii=(RADIUS_M,), ns=(1,), one_percent=False).recall_at(1)
    return {"recall": {str(n): total.recall_at(n) for n in NS}, "ar1_per_traversal": per}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True)
    parser.add_argument("--cache", type=Path, required=True)
    parser.add_argument("--dataset", required=True, help="dataset name as in the cache's traversal names")
    parser.add_argument("--headings", default="1,2,4,8")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    loaded = load_model(args.model)
    cache = SceneCache.open(args.cache)
    entries = [e for e in cache.entries() if e.dataset == args.dataset]
    traversals = sorted({e.traversal for e in entries})
    if len(traversals) < 2:
        sys.exit(f"--dataset: {args.dataset!r} has {len(traversals)} traversals in {args.cache}; need 2 or more")
    database = [e for e in entries if e.traversal == traversals[0]]
    queries = [e for e in entries if e.traversal != traversals[0]]
    db_xy = np.array([[e.x, e.y] for e in database])
    near = cKDTree(db_xy).query(np.array([[e.x, e.y] for e in queries]))[0] <= RADIUS_M
    queries = [q for q, keep in zip(queries, near) if keep]

    report = {"command": " ".join(sys.argv), "machine": platform.platform(), "model": str(args.model),
              "dataset": args.dataset, "database": len(database), "queries": len(queries), "pooled": {}, "min_over_headings": {}}
    t0 = time.perf_counter()
    plain = loaded.with_settings(headings=1)
    db_plain = _descriptors(plain, cache, database)
    for h in (int(x) for x in args.headings.split(",")):
        yaws = [2 * np.pi * k / h for k in range(h)]
        d2 = np.min([((_descriptors(plain, cache, queries, y)[:, None] - db_plain[None]) ** 2).sum(-1) for y in yaws], axis=0)
        report["min_over_headings"][str(h)] = _recall(np.argsort(d2, axis=1)[:, : max(NS)], queries, database)
        pooled = loaded.with_settings(headings=h)
        db, q = _descriptors(pooled, cache, database), _descriptors(pooled, cache, queries)
        d2 = ((q[:, None] - db[None]) ** 2).sum(-1)
        report["pooled"][str(h)] = _recall(np.argsort(d2, axis=1)[:, : max(NS)], queries, database)
        for kind in ("pooled", "min_over_headings"):
            r = report[kind][str(h)]
            per = ", ".join(f"{k.split('/')[-1]} {v:.1f}" for k, v in r["ar1_per_traversal"].items())
            print(f"{kind:18s} headings {h}: AR@1 {r['recall']['1']:.1f} AR@5 {r['recall']['5']:.1f}  ({per})", flush=True)
    report["seconds"] = time.perf_counter() - t0
    print(f"{len(queries)} queries, {len(database)} database windows, {report['seconds']:.0f} s")
    write_report(args.json, report)


if __name__ == "__main__":
    main()
