"""Benchmark the top-k indexes: build time, memory, single-query latency and recall@k against exact search.

    PYTHONPATH=. python bench/index_search.py --json out/index_search.json [--sizes 10000,100000,1000000]
        [--data clustered,uniform] [--queries 500] [--ef-search 64,128,256] [--ef-construction 80]
        [--backends exact,faiss-flat,hnsw,pgvector,pgvector-hnsw] [--slow-queries 50 --slow-from 1000000]

For each data set (``clustered``: a mixture of 1000 Gaussians on the sphere, each spread over its own
16-dimensional subspace, the realistic case; ``uniform``: isotropic unit vectors, the worst case for graphs) and size, it builds ``exact`` (gspr.index.ExactIndex),
``hnsw`` (gspr.index.faiss_index.HNSWIndex) and, as a reference for the exact backend's design choice,
a bare FAISS ``IndexFlatL2``; then times one query at a time (top-k) and measures recall@k against the exact
index. With ``--backends`` naming them, also pgvector on a real PostgreSQL (pgserver): ``pgvector`` is the
service's own table and exact-scan statement (``PgVectorIndex``, bulk-loaded with binary COPY), ``pgvector-hnsw``
pgvector's HNSW index on ``(embedding::vector(dim))`` with the same m / efConstruction as FAISS, its build time,
and the EXPLAIN of both statements; an HNSW build projected (from the measured rate) past ``--pg-hnsw-max-build-s``
is skipped with the reason. Memory is the index's own estimate of its footprint (``memory_bytes``) beside the process RSS growth while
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
from bench._vectors import unit_vectors

BACKENDS = ("exact", "faiss-flat", "hnsw", "pgvector", "pgvector-hnsw")
#: backends that scan every row per query: at --slow-from and above they time only --slow-queries queries.
SLOW_BACKENDS = ("faiss-flat", "pgvector")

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


def bench_one(data: str, n: int, args, pg: PgRun | None = None) -> list[dict]:
    rng = np.random.default_rng(args.seed)
    clusters = CLUSTERS if data == "clustered" else 0
    x = unit_vectors(n + args.queries, args.dim, rng, clusters=clusters, spread=CLUSTER_SPREAD, intrinsic_dim=INTRINSIC_DIM)
    db, queries = x[:n], np.ascontiguousarray(x[n:])
    del x
    ids = np.arange(n, dtype=np.int64)
    rows = []

    def record(backend: str, build_s: float, mem: tuple[float, float], lat: dict, found: np.ndarray, truth, **extra):
        row = {"data": data, "size": n, "backend": backend, "build_s": build_s, "index_mib": mem[0],
               "rss_growth_mib": mem[1], "queries": len(found), **lat,
               "recall_at_k": recall_at_k(found, truth[: len(found)]) if truth is not None else 1.0, **extra}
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

    slow_queries = queries[: args.slow_queries] if n >= args.slow_from else queries
    if "faiss-flat" in args.backends and n <= args.flat_max_size:
        m0, t0 = rss_mib(), time.perf_counter()
        flat = faiss.IndexFlatL2(args.dim)
        flat.add(db)
        build, mem = time.perf_counter() - t0, (n * args.dim * 4 / 2**20, rss_mib() - m0)
        lat, found = latency_ms(lambda q, k: flat.search(q, k)[::-1], slow_queries, args.k)
        record("faiss-flat", build, mem, lat, found, truth)
        del flat
        gc.collect()

    if "hnsw" in args.backends:
        m0, t0 = rss_mib(), time.perf_counter()
        hnsw = HNSWIndex(args.dim, HNSWConfig(m=args.m, ef_construction=args.ef_construction))
        hnsw.add(ids, db)
        build, mem = time.perf_counter() - t0, (hnsw.memory_bytes() / 2**20, rss_mib() - m0)
        for ef in args.ef_search:
            hnsw.set_ef_search(ef)
            lat, found = latency_ms(hnsw.search, queries, args.k)
            record("hnsw", build, mem, lat, found, truth, m=args.m, ef_construction=args.ef_construction, ef_search=ef)
        del hnsw
        gc.collect()

    if pg is not None:
        pg.bench(data, n, ids, db, queries, slow_queries, truth, record, args)
    del db
    gc.collect()
    return rows


class PgRun:
    """pgvector backends on one pgserver PostgreSQL for the whole run, a fresh database per case; remembers the
    HNSW build rate to decide whether a larger build fits the time allowed."""

    def __init__(self, root: Path):
        from bench._pgvector import start_postgres

        self.url, self.stop = start_postgres(root)
        self.hnsw_rate: tuple[int, float] | None = None  # (vectors, seconds) of the largest build so far
        self.skipped: list[dict] = []
        self.plans: dict[str, str] = {}
        self.server: dict | None = None

    def bench(self, data, n, ids, db, queries, slow_queries, truth, record, args) -> None:
        """Load the case into a fresh database, then time the selected pgvector backends through ``record``."""
        from bench._pgvector import PgVectorMap
        from gspr_service.store.db import create_database

        table = PgVectorMap(create_database(self.url, f"bench_{data}_{n}"), args.dim)
        self.server = self.server or table.settings()
        try:
            t0 = time.perf_counter()
            table.load(ids, db)
            load_s = time.perf_counter() - t0
            print(f"{data:9s} {n:>8d} pgvector     COPY {load_s:.1f} s ({n / load_s:.0f} rows/s), "
                  f"{table.table_mib():.0f} MiB with its indexes", flush=True)
            if "pgvector" in args.backends:
                self.plans[f"pgvector {data} {n}"] = table.exact_plan(queries[0], args.k)
                lat, found = latency_ms(table.index.search, slow_queries, args.k)
                record("pgvector", load_s, (table.table_mib(), float("nan")), lat, found, truth,
                       statement="gspr_service.store.pgvector_index.SEARCH_SQL (exact scan)")
            if "pgvector-hnsw" in args.backends:
                self._hnsw(table, data, n, queries, truth, record, args)
        finally:
            table.close()

    def _hnsw(self, table, data, n, queries, truth, record, args) -> None:
        if self.hnsw_rate is not None:
            built, seconds = self.hnsw_rate
            projected = n / (built / seconds)  # a lower bound: HNSW inserts slow down as the graph grows
            if projected > args.pg_hnsw_max_build_s:
                reason = (f"skipped: projected build {projected:.0f} s > --pg-hnsw-max-build-s "
                          f"{args.pg_hnsw_max_build_s:.0f} s at the measured rate {built / seconds:.0f} vectors/s "
                          f"({built} vectors in {seconds:.0f} s)")
                self.skipped.append({"data": data, "size": n, "backend": "pgvector-hnsw", "reason": reason})
                print(f"{data:9s} {n:>8d} pgvector-hnsw {reason}", flush=True)
                return
        build = table.build_hnsw(args.m, args.ef_construction)
        self.hnsw_rate = (n, build)
        plan = table.hnsw_plan(queries[0], args.k)
        self.plans[f"pgvector-hnsw {data} {n}"] = plan
        if "hnsw" not in plan.lower():
            raise RuntimeError(f"the HNSW statement does not use the index:\n{plan}")
        for ef in args.ef_search:
            search = table.hnsw_search(ef)
            try:
                lat, found = latency_ms(search, queries, args.k)
            finally:
                search.close()
            record("pgvector-hnsw", build, (table.index_mib(), float("nan")), lat, found, truth, m=args.m,
                   ef_construction=args.ef_construction, ef_search=ef)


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
    ap.add_argument("--backends", default="exact,faiss-flat,hnsw",
                    help=f"comma-separated, of {','.join(BACKENDS)} (exact, the recall reference, always runs)")
    ap.add_argument("--slow-queries", type=int, default=50,
                    help=f"queries timed for {' and '.join(SLOW_BACKENDS)} at --slow-from vectors and more")
    ap.add_argument("--slow-from", type=int, default=1_000_000)
    ap.add_argument("--pg-hnsw-max-build-s", type=float, default=600.0,
                    help="skip a pgvector HNSW build projected to take longer (from the last build's rate)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    args.backends = [b for b in args.backends.split(",") if b]
    if any(b not in BACKENDS for b in args.backends):
        ap.error(f"--backends: expected some of {','.join(BACKENDS)}, got {','.join(args.backends)}")
    sizes = [int(s) for s in args.sizes.split(",") if s]
    datas = [d for d in args.data.split(",") if d]
    if any(d not in ("clustered", "uniform") for d in datas):
        ap.error(f"--data: expected clustered and/or uniform, got {args.data}")
    args.ef_search = [int(e) for e in args.ef_search.split(",") if e]

    started = time.time()
    load_before = os.getloadavg()
    pg = None
    if {"pgvector", "pgvector-hnsw"} & set(args.backends):
        import tempfile

        pg = PgRun(Path(tempfile.mkdtemp(prefix="gspr-index-pg-")))
    try:
        rows = [row for data in datas for n in sizes for row in bench_one(data, n, args, pg)]
    finally:
        if pg is not None:
            pg.stop()
    report = {
        "benchmark": "index_search",
        "command": "python bench/index_search.py " + " ".join(sys.argv[1:]),
        "machine": {"node": platform.node(), "platform": platform.platform(), "cpus": os.cpu_count(), "faiss_threads": faiss.omp_get_max_threads(), "python": platform.python_version(),
                    "numpy": np.__version__, "faiss": faiss.__version__},
        "params": {"dim": args.dim, "k": args.k, "queries": args.queries, "seed": args.seed,
                   "backends": args.backends, "slow_queries": args.slow_queries, "slow_from": args.slow_from,
                   "queries_note": f"{'/'.join(SLOW_BACKENDS)} time the first {args.slow_queries} queries at "
                                   f"{args.slow_from} vectors and more (every row's 'queries' says how many)",
                   "clusters": CLUSTERS, "cluster_spread": CLUSTER_SPREAD, "intrinsic_dim": INTRINSIC_DIM},
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "wall_s": time.time() - started,
        "results": rows,
    }
    if pg is not None:
        from bench._pgvector import MAINTENANCE_WORK_MEM, PARALLEL_MAINTENANCE_WORKERS

        report["postgres"] = {**(pg.server or {}), "load": "binary COPY, foreign-key checks off for the session",
                              "maintenance_work_mem": MAINTENANCE_WORK_MEM,
                              "max_parallel_maintenance_workers": PARALLEL_MAINTENANCE_WORKERS, "plans": pg.plans}
        report["skipped"] = pg.skipped
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2))
    print(f"wrote {args.json} ({report['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
