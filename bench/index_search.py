"""Benchmark the top-k indexes: build time, memory, single-query latency and recall@k against exact search.

    PYTHONPATH=. python bench/index_search.py --json out/index_search.json [--sizes 10000,100000,1000000]
        [--data clustered,uniform] [--queries 500] [--ef-search 64,128,256] [--ef-construction 80]

For each data set (``clustered``: a mixture of 1000 Gaussians on the sphere, each spread over its own
16-dimensional subspace, the realistic case; ``uniform``: isotropic unit vectors, the worst case for graphs) and size, it builds ``exact`` (gspr.index.ExactIndex),
``hnsw`` (gspr.index.faiss_index.HNSWIndex) and, as a reference for the exact backend's design choice,
a bare FAISS ``IndexFlatL2``; then times one query at a time (top-k) and measures recall@k against the exact
index. Memory is the index's own estimate of its footprint (``memory_bytes``) beside the process RSS growth while
building (Linux /proc; below ~32 MiB glibc reuses freed heap, so small cases read near 0). Timings on shared cores are noisy:
compare backends within one run.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import sys
import time
from pathlib import Path

import faiss
import numpy as np

from gspr.index import ExactIndex
from gspr.index.faiss_index import HNSWConfig, HNSWIndex
from gspr.index.synthetic import unit_vectors

#: clustered data: number of clusters, noise norm relative to the unit centres, and the dimension of each
#: cluster's noise subspace (the data's intrinsic dimension).
CLUSTERS = 1000
CLUSTER_SPREAD = 1.5
INTRINSIC_DIM = 16


def rss_mib() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def latency_ms(search, queries: np.ndarray, k: int) -> tuple[dict, np.ndarray]:
    """Per-query latency of ``search(q[None], k)`` and the ids it returned."""
    times, ids = [], []
    search(queries[:1], k)  # warm-up
    for q in queries:
        t0 = time.perf_counter()
        found, _ = search(q[None], k)
        times.append((time.perf_counter() - t0) * 1e3)
        ids.append(found[0])
    t = np.asarray(times)
    return {"p50_ms": float(np.percentile(t, 50)), "p99_ms": float(np.percentile(t, 99)), "mean_ms": float(t.mean())}, np.stack(ids)


def recall_at_k(found: np.ndarray, truth: np.ndarray) -> float:
    return float(np.mean([np.intersect1d(f[f >= 0], t).size / t.size for f, t in zip(found, truth)]))


def bench_one(data: str, n: int, args) -> list[dict]:
    rng = np.random.default_rng(args.seed)
    clusters = CLUSTERS if data == "clustered" else 0
    x = unit_vectors(n + args.queries, args.dim, rng, clusters=clusters, spread=CLUSTER_SPREAD, intrinsic_dim=INTRINSIC_DIM)
    db, queries = x[:n], np.ascontiguousarray(x[n:])
    del x
    ids = np.arange(n, dtype=np.int64)
    rows = []

    def record(backend: str, build_s: float, mem: tuple[float, float], lat: dict, found: np.ndarray, truth, **extra):
        row = {"data": data, "size": n, "backend": backend, "build_s": build_s, "index_mib": mem[0],
               "rss_growth_mib": mem[1], **lat,
               "recall_at_k": recall_at_k(found, truth) if truth is not None else 1.0, **extra}
        rows.append(row)
        print(f"{data:9s} {n:>8d} {backend:12s} build {build_s:7.2f}s  mem {mem[0]:7.1f} MiB  p50 {lat['p50_ms']:7.3f} ms"
              f"  p99 {lat['p99_ms']:7.3f} ms  recall@{args.k} {row['recall_at_k']:.4f}"
              + "".join(f"  {k}={v}" for k, v in extra.items()), flush=True)

    gc.collect()
    m0, t0 = rss_mib(), time.perf_counter()
    exact = ExactIndex(args.dim)
    exact.add(ids, db)
    build, mem = time.perf_counter() - t0, (exact.memory_bytes() / 2**20, rss_mib() - m0)
    t0 = time.perf_counter()
    truth, _ = exact.search(queries, args.k)
    batch_s = time.perf_counter() - t0
    lat, found = latency_ms(exact.search, queries, args.k)
    assert np.array_equal(found, truth), "exact single-query and batch results differ"
    record("exact", build, mem, lat, found, None, batch_query_ms=batch_s / len(queries) * 1e3)
    del exact
    gc.collect()

    if n <= args.flat_max_size:
        m0, t0 = rss_mib(), time.perf_counter()
        flat = faiss.IndexFlatL2(args.dim)
        flat.add(db)
        build, mem = time.perf_counter() - t0, (n * args.dim * 4 / 2**20, rss_mib() - m0)
        lat, found = latency_ms(lambda q, k: flat.search(q, k)[::-1], queries, args.k)
        record("faiss-flat", build, mem, lat, found, truth)
        del flat
        gc.collect()

    m0, t0 = rss_mib(), time.perf_counter()
    hnsw = HNSWIndex(args.dim, HNSWConfig(m=args.m, ef_construction=args.ef_construction))
    hnsw.add(ids, db)
    build, mem = time.perf_counter() - t0, (hnsw.memory_bytes() / 2**20, rss_mib() - m0)
    for ef in args.ef_search:
        hnsw.set_ef_search(ef)
        lat, found = latency_ms(hnsw.search, queries, args.k)
        record("hnsw", build, mem, lat, found, truth, m=args.m, ef_construction=args.ef_construction, ef_search=ef)
    del hnsw, db
    gc.collect()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, required=True, help="write the figures here")
    ap.add_argument("--sizes", default="10000,100000", help="comma-separated database sizes (1000000 fits 24 GB)")
    ap.add_argument("--data", default="clustered,uniform", help="clustered and/or uniform")
    ap.add_argument("--dim", type=int, default=256)
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--queries", type=int, default=500, help="single queries timed per case")
    ap.add_argument("--m", type=int, default=HNSWConfig.m)
    ap.add_argument("--ef-construction", type=int, default=HNSWConfig.ef_construction)
    ap.add_argument("--ef-search", default="64,128,256", help="comma-separated HNSW efSearch values to sweep")
    ap.add_argument("--flat-max-size", type=int, default=100_000,
                    help="time the bare FAISS IndexFlatL2 reference only up to this size (slow single queries)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",") if s]
    datas = [d for d in args.data.split(",") if d]
    if any(d not in ("clustered", "uniform") for d in datas):
        ap.error(f"--data: expected clustered and/or uniform, got {args.data}")
    args.ef_search = [int(e) for e in args.ef_search.split(",") if e]

    started = time.time()
    rows = [row for data in datas for n in sizes for row in bench_one(data, n, args)]
    report = {
        "benchmark": "index_search",
        "command": "python bench/index_search.py " + " ".join(sys.argv[1:]),
        "machine": {"cpus": os.cpu_count(), "faiss_threads": faiss.omp_get_max_threads(), "python": platform.python_version(),
                    "numpy": np.__version__, "faiss": faiss.__version__},
        "params": {"dim": args.dim, "k": args.k, "queries": args.queries, "seed": args.seed,
                   "clusters": CLUSTERS, "cluster_spread": CLUSTER_SPREAD, "intrinsic_dim": INTRINSIC_DIM},
        "wall_s": time.time() - started,
        "results": rows,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.json} ({report['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
