"""End-to-end query latency: a sensor window uploaded as msgpack to ``POST /v1/maps/{map}/queries`` and the
answer waited for (``wait`` on the POST, then job polling with ``wait``), on fast-cpu with the shipped model,
against a map ingested from the first drive of the demo's simulated town; the queries are the second drive's
windows (night), relative poses as a vehicle sends them. One query at a time, so each one has a warm worker.

    PYTHONPATH=. python bench/service_query_e2e.py --queries 5 --json out/service_query_e2e.json

Per query: the client's seconds from the upload to the answer, the job's own span (created -> finished), its
stage timings from the job record (``result.timings``) and the rest of the span outside them (dispatch, reading
the window, model calls not timed as a stage, storing the result).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from gspr.client import Client, Job
import numpy as np

from bench._drive import ingest_dataset, simulate
from bench._machine import command, load_average, machine
from gspr.data.codec import encode_window
from gspr.data.dataset import Dataset
from gspr_service.background import BackgroundServer
from gspr_service.core.config import Settings
from gspr_service.main import create_app

ADMIN, CLIENT = "e2e-admin", "e2e-client"


def query(client: Client, body: bytes, k: int, timeout_s: float) -> tuple[float, Job]:
    """(client seconds from upload to answer, the finished job)."""
    t0 = time.perf_counter()
    job = client.wait_job(client.submit_query("e2e", body, k, wait=30), timeout_s, poll=30)
    return time.perf_counter() - t0, job


def summary(values: list[float]) -> dict:
    return {"median": statistics.median(values), "p90": float(np.percentile(values, 90)), "max": max(values)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--queries", type=int, default=5, help="query windows, one at a time")
    ap.add_argument("--frames", type=int, default=12, help="key frames per simulated drive")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--workers", type=int, default=2, help="worker processes (for the map ingest)")
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--preset", default="fast-cpu")
    ap.add_argument("--verify-k", type=int, default=Settings().verify_k,
                    help="candidates verified geometrically per query (0: descriptor only)")
    ap.add_argument("--neighbours", type=int, default=Settings().verify_neighbours,
                    help="places the neighbour search may add after verification (0: off)")
    ap.add_argument("--model", type=Path, help="model weights (default: the shipped model)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds allowed per query and for the ingest x10")
    ap.add_argument("--json", type=Path, help="write the report here")
    args = ap.parse_args()

    root = Path(tempfile.mkdtemp(prefix="gspr-e2e-"))
    dataset = simulate(root / "sim", args.frames, args.seed)
    ds = Dataset(dataset)
    map_traversal, query_traversal = list(ds.traversals)[:2]
    windows = list(ds.windows(query_traversal))[: args.queries]
    if len(windows) < args.queries:
        ap.error(f"--queries: the drive has {len(windows)} windows; raise --frames")
    settings = Settings(data_dir=root / "data", admin_keys=[ADMIN], client_keys=[CLIENT], workers=args.workers,
                        pipeline_preset=args.preset, model_path=args.model, dataset_roots=[dataset.resolve()],
                        verify_k=args.verify_k, verify_neighbours=args.neighbours)
    rows = []
    with BackgroundServer(create_app(settings)) as server, Client(server.url, ADMIN) as admin, \
            Client(server.url, CLIENT) as client:
        admin.create_map("e2e")
        ingest = ingest_dataset(admin, "e2e", map_traversal, dataset, 10 * args.timeout)
        print(f"map: {ingest.windows} windows of {map_traversal} ingested in {ingest.wall_s:.0f} s", flush=True)
        truth = ds.traversals[query_traversal].records
        for window in windows:
            load_before = load_average()
            seconds, job = query(client, encode_window(window.as_query()), args.k, args.timeout)
            if job.status != "succeeded":
                raise RuntimeError(f"query {window.window_id} failed: {job.error}")
            at = truth[int(window.meta["frame"])].gt_pose[:2, 3]
            top = job.places[0].xy
            result = job.result or {}
            row = {"window": window.window_id, "client_s": seconds, "job_s": job.finished_at - job.created_at,
                   "stages_s": result["timings"],
                   "outside_stages_s": job.finished_at - job.created_at - sum(result["timings"].values()),
                   "n_gaussians": result["n_gaussians"], "match": result.get("match"),
                   "top1_m_from_truth": float(np.linalg.norm(top - at)), "load_average_before": load_before}
            rows.append(row)
            stages = ", ".join(f"{k} {v:.2f}" for k, v in row["stages_s"].items())
            print(f"{window.window_id}: {seconds:.2f} s (job {row['job_s']:.2f} s: {stages}); top-1 "
                  f"{row['top1_m_from_truth']:.1f} m from the truth", flush=True)
    client = summary([r["client_s"] for r in rows])
    stage_names = sorted({k for r in rows for k in r["stages_s"]})
    stages = {k: statistics.median(r["stages_s"].get(k, 0.0) for r in rows) for k in stage_names}
    print(f"{len(rows)} queries: median {client['median']:.2f} s, p90 {client['p90']:.2f} s, max {client['max']:.2f} s; "
          "median stages " + ", ".join(f"{k} {v:.2f} s" for k, v in stages.items()))
    report = {"benchmark": "service_query_e2e", "command": command(), "machine": machine(),
              "params": {"preset": args.preset, "model": str(args.model) if args.model else "shipped", "k": args.k,
                         "verify_k": args.verify_k, "neighbours": args.neighbours, "workers": args.workers,
                         "dataset": f"simulated: demo town, seed {args.seed}, {args.frames} frames, 320x180 cameras",
                         "map": map_traversal, "queries_from": query_traversal,
                         "route": "POST /v1/maps/{map}/queries?wait=30 (msgpack), then GET /v1/jobs/{id}?wait=30"},
              "map_ingest": {"windows": ingest.windows, "wall_s": ingest.wall_s},
              "client_s": client, "job_s": summary([r["job_s"] for r in rows]), "median_stages_s": stages,
              "load_average_after": load_average(), "results": rows}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
