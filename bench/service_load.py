"""Load test of the service on loopback: N concurrent clients for S seconds against ``gspr serve`` (its embedded
default: SQLite, in-process exact index, local pool, fast-cpu with the shipped model) in a child process.

    PYTHONPATH=. python bench/service_load.py --clients 50 --seconds 60 --places 10000 --json out/service_load.json

Scenarios, one after the other on the same server (``--scenarios``):
- ``descriptor``: the descriptor fast path alone (``POST /v1/maps/{map}/queries:descriptor``, top-k);
- ``mixed``: bench._loadgen.MIXED_MIX of descriptor queries, place and job reads, /metrics, /healthz, /readyz and
  one-place writes through the admin ingest of described places.
The map is pre-filled with ``--places`` clustered unit descriptors through the admin ingest; the jobs read in
the mixed scenario are ``--jobs`` real window queries (``--job-window``, default the nuScenes frame) run before.
Clients are closed-loop (no think time) asyncio tasks in this one process (bench/_loadgen.py): on a 2-core
machine they share the cores with the server, so the report gives the CPU seconds each side used.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from pathlib import Path

import numpy as np

from bench._machine import command, cpu_seconds, load_average, machine
from gspr.client import Client
from bench._vectors import unit_vectors
from gspr_service.background import ServerProcess
from bench._loadgen import (
    DESCRIPTOR_MIX,
    MIXED_MIX,
    LoadConfig,
    LoadTarget,
    post_places,
    run_load,
    sample_place_ids,
)

ADMIN, CLIENT = "load-admin", "load-client"
MAP, DB, WRITES = "bench", "db", "writes"
SCENARIOS = {"descriptor": DESCRIPTOR_MIX, "mixed": MIXED_MIX}
#: clustered map descriptors, as bench/index_search.py generates them.
CLUSTERS, CLUSTER_SPREAD, INTRINSIC_DIM = 1000, 1.5, 16
DEFAULT_JOB_WINDOW = Path("../shared/data/nuscenes_mini_frame")


def query_jobs(client: Client, window_path: Path, n: int, timeout_s: float) -> tuple[str, ...]:
    """Run ``n`` real window queries of the window at ``window_path`` to completion; their job ids."""
    from gspr.cli import load_window
    from gspr.data.codec import encode_window

    body = encode_window(load_window(window_path, 0, 3).as_query())
    deadline = time.monotonic() + timeout_s
    return tuple(client.query(MAP, body, k=10, timeout=max(1.0, deadline - time.monotonic())).id for _ in range(n))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=60.0, help="counted seconds per scenario")
    ap.add_argument("--warmup", type=float, default=2.0, help="seconds of load before counting starts")
    ap.add_argument("--timeout", type=float, default=10.0, help="per-request timeout (s)")
    ap.add_argument("--places", type=int, default=10_000)
    ap.add_argument("--dim", type=int, default=256)
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--scenarios", default="descriptor,mixed")
    ap.add_argument("--jobs", type=int, default=2, help="window queries run first, read in the mixed scenario")
    ap.add_argument("--job-window", type=Path, default=DEFAULT_JOB_WINDOW, help="a window file or recording")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="write the report here")
    args = ap.parse_args()
    scenarios = [s for s in args.scenarios.split(",") if s]
    if any(s not in SCENARIOS for s in scenarios):
        ap.error(f"--scenarios: expected some of {sorted(SCENARIOS)}, got {args.scenarios}")
    if args.jobs and not args.job_window.exists():
        ap.error(f"--job-window: {args.job_window} does not exist (pass one, or --jobs 0 to leave job reads out)")

    import tempfile

    root = Path(tempfile.mkdtemp(prefix="gspr-load-"))
    env = {"GSPR_ADMIN_KEYS": ADMIN, "GSPR_CLIENT_KEYS": CLIENT, "GSPR_DESCRIPTOR_DIM": str(args.dim),
           "GSPR_WORKERS": "1"}
    rng = np.random.default_rng(args.seed)
    db = unit_vectors(args.places, args.dim, rng, clusters=CLUSTERS, spread=CLUSTER_SPREAD, intrinsic_dim=INTRINSIC_DIM)
    results = []
    with ServerProcess(root / "data", env) as server, Client(server.url, ADMIN, timeout=120) as admin:
        admin.create_map(MAP, descriptor_dim=args.dim)
        for name in (DB, WRITES):
            admin.create_traversal(MAP, name)
        t0 = time.perf_counter()
        post_places(admin, MAP, DB, db)
        fill_s = time.perf_counter() - t0
        print(f"{args.places} places ingested in {fill_s:.1f} s", flush=True)
        jobs = query_jobs(admin, args.job_window, args.jobs, timeout_s=600) if args.jobs else ()
        target = LoadTarget(url=server.url, map=MAP, client_key=CLIENT, dim=args.dim, k=args.k,
                            place_ids=sample_place_ids(admin, MAP, 500, args.seed), job_ids=jobs,
                            admin_key=ADMIN, write_traversal=WRITES)
        for i, name in enumerate(scenarios):
            mix = dict(SCENARIOS[name])
            if not jobs:
                mix.pop("job", None)
            config = LoadConfig(clients=args.clients, seconds=args.seconds, timeout_s=args.timeout,
                                warmup_s=args.warmup, seed=args.seed + i, mix=mix)
            load_before, server_cpu, client_cpu = load_average(), cpu_seconds(server.proc.pid), time.process_time()
            result = asyncio.run(run_load(target, config))
            row = {"scenario": name, **result.as_dict(), "load_average_before": load_before,
                   "load_average_after": load_average(),
                   "server_cpu_s": cpu_seconds(server.proc.pid) - server_cpu,
                   "client_cpu_s": time.process_time() - client_cpu}
            results.append(row)
            lat = result.latency
            print(f"{name:>10}: {result.requests} requests, {result.errors} errors, {result.throughput_rps:.1f} req/s; "
                  f"p50 {lat.p50_ms:.1f} ms, p90 {lat.p90_ms:.1f} ms, p99 {lat.p99_ms:.1f} ms, max {lat.max_ms:.1f} ms "
                  f"(server CPU {row['server_cpu_s']:.0f} s, client CPU {row['client_cpu_s']:.0f} s, "
                  f"load {load_before['1m']:.1f} -> {row['load_average_after']['1m']:.1f})", flush=True)
            for kind, s in result.by_kind.items():
                print(f"{'':>12}{kind:>10}: {s.requests:6d} ok, {s.errors} errors, p50 {s.p50_ms:7.1f} ms, "
                      f"p99 {s.p99_ms:7.1f} ms, max {s.max_ms:7.1f} ms")
            for sample in result.error_samples:
                print(f"{'':>12}error: {sample}")
    report = {"benchmark": "service_load", "command": command(), "machine": machine(),
              "server": "gspr serve child process: SQLite, exact in-process index, local pool x1, fast-cpu",
              "client": "one asyncio process, httpx.AsyncClient, closed-loop clients (no think time)",
              "params": {"clients": args.clients, "seconds": args.seconds, "warmup_s": args.warmup,
                         "timeout_s": args.timeout, "places": args.places, "dim": args.dim, "k": args.k,
                         "data": f"clustered unit vectors ({CLUSTERS} clusters, spread {CLUSTER_SPREAD}, "
                                 f"intrinsic dim {INTRINSIC_DIM}); queries uniform unit vectors",
                         "jobs": len(jobs), "job_window": str(args.job_window) if jobs else None,
                         "seed": args.seed},
              "fill_s": fill_s, "results": results}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
