"""Descriptor fast-path benchmark: top-k latency over real HTTP for in-process exact search (SQLite) and
pgvector (PostgreSQL from pgserver), side by side in one run.

    python bench/service_search.py --places 10000 --queries 200 --json out/service_search.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from gspr.client import Client
from gspr_service.background import BackgroundServer
from gspr_service.core.config import Settings
from bench._loadgen import post_places
from gspr_service.main import create_app

ADMIN = "bench-admin"
#: places per ingest request (about 5 MB of JSON at 256 dims)
BATCH = 300  # places per request: ~1.5 MB of JSON, under the server's 2 MiB JSON limit


def run_backend(name: str, url: str, root: Path, db: np.ndarray, queries: np.ndarray, k: int) -> dict:
    settings = Settings(data_dir=root / name, database_url=url, admin_keys=[ADMIN], descriptor_dim=db.shape[1],
                        max_k=max(100, k))
    with BackgroundServer(create_app(settings)) as server, Client(server.url, ADMIN, timeout=120) as client:
        client.create_map("bench")
        client.create_traversal("bench", "db")
        t = time.perf_counter()
        post_places(client, "bench", "db", db, batch=BATCH)
        ingest_s = time.perf_counter() - t
        index_kind = client.ready()["checks"]["index"]["detail"]
        latencies, correct = [], 0
        for qi, q in enumerate(queries):
            t = time.perf_counter()
            hits = client.query_descriptor("bench", q, k=k)
            latencies.append(time.perf_counter() - t)
            correct += hits[0].window_index == qi  # query qi is a noisy copy of place qi
    return {"backend": name, "index": index_kind, "places": len(db), "ingest_s": ingest_s,
            "ingest_places_per_s": len(db) / ingest_s, "query_median_ms": 1e3 * statistics.median(latencies),
            "query_p95_ms": 1e3 * float(np.percentile(latencies, 95)), "top1_correct": correct / len(queries)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--places", type=int, default=10_000)
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--dim", type=int, default=256)
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--no-postgres", action="store_true", help="only the SQLite + in-process index backend")
    ap.add_argument("--json", type=Path, help="write the report here")
    args = ap.parse_args()

    rng = np.random.default_rng(0)
    db = rng.normal(size=(args.places, args.dim)).astype(np.float32)
    db /= np.linalg.norm(db, axis=1, keepdims=True)
    queries = db[: args.queries] + 0.02 * rng.normal(size=(args.queries, args.dim)).astype(np.float32)
    root = Path(tempfile.mkdtemp(prefix="gspr-bench-"))
    results = [run_backend("sqlite", f"sqlite:///{root / 'bench.sqlite'}", root, db, queries, args.k)]
    if not args.no_postgres:
        from bench._pgvector import start_postgres

        url, stop = start_postgres(root)
        try:
            results.append(run_backend("postgres", url, root, db, queries, args.k))
        finally:
            stop()
    report = {"machine": f"{platform.node()} ({platform.processor() or platform.machine()})",
              "dim": args.dim, "k": args.k, "queries": args.queries, "results": results}
    for r in results:
        print(f"{r['backend']:>8} ({r['index']}): {r['places']} places ingested at {r['ingest_places_per_s']:.0f}/s; "
              f"top-{args.k} median {r['query_median_ms']:.2f} ms, p95 {r['query_p95_ms']:.2f} ms, "
              f"top-1 correct {100 * r['top1_correct']:.0f} %")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
