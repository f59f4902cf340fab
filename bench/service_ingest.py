"""Ingest throughput of the service in windows per hour, 1 against 2 workers side by side in one run: a simulated
drive (the demo's small town) posted as a dataset traversal through the real HTTP admin API, described by the
in-process worker pool (``GSPR_WORKERS``) with the fast-cpu preset and the shipped model.

    PYTHONPATH=. python bench/service_ingest.py --workers 1,2 --frames 12 --json out/service_ingest.json

Each worker count gets a fresh server and database. The wall time runs from the POST to the last window stored,
so it includes starting the workers and loading the model in each (what a fresh ingest costs); the executor
seconds per window (submit to result, from /metrics) are the steady part.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from gspr.client import Client

from bench._drive import ingest_dataset, job_seconds, simulate
from bench._machine import command, load_average, machine
from gspr_service.background import BackgroundServer
from gspr_service.core.config import Settings
from gspr_service.main import create_app

ADMIN = "ingest-admin"


def ingest_with(workers: int, dataset: Path, traversal: str, root: Path, preset: str, model: Path | None,
                timeout_s: float) -> dict:
    settings = Settings(data_dir=root / f"workers-{workers}", admin_keys=[ADMIN], workers=workers,
                        pipeline_preset=preset, model_path=model, dataset_roots=[dataset.resolve()])
    with BackgroundServer(create_app(settings)) as server, Client(server.url, ADMIN) as client:
        ready = client.ready()
        if not ready["ready"]:
            raise RuntimeError(f"the service is not ready: {ready['checks']}")
        client.create_map("ingest")
        load_before = load_average()
        done = ingest_dataset(client, "ingest", traversal, dataset, timeout_s)
        executor_s, jobs = job_seconds(client, "ingest")
    if done.failed:
        raise RuntimeError(f"{len(done.failed)} windows failed: {done.failed[:3]}")
    return {"workers": workers, "windows": done.windows, "wall_s": done.wall_s,
            "windows_per_hour": 3600 * done.windows / done.wall_s,
            "executor_s_per_window": executor_s / jobs if jobs else None,
            "load_average_before": load_before, "load_average_after": load_average()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts, run one after the other")
    ap.add_argument("--dataset", type=Path, help="a gspr dataset to ingest (default: simulate the demo's town)")
    ap.add_argument("--traversal", help="the dataset's traversal to ingest (default: its first)")
    ap.add_argument("--frames", type=int, default=12, help="key frames of the simulated drive (frames - 2 windows)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--preset", default="fast-cpu")
    ap.add_argument("--model", type=Path, help="model weights (default: the shipped model)")
    ap.add_argument("--timeout", type=float, default=3600.0, help="give up on one ingest after this many seconds")
    ap.add_argument("--json", type=Path, help="write the report here")
    args = ap.parse_args()
    counts = [int(w) for w in args.workers.split(",") if w]
    if not counts or min(counts) < 1:
        ap.error(f"--workers: expected positive worker counts, got {args.workers}")

    from gspr.data.dataset import Dataset

    root = Path(tempfile.mkdtemp(prefix="gspr-ingest-"))
    t0 = time.perf_counter()
    dataset = args.dataset or simulate(root / "sim", args.frames, args.seed)
    sim_s = None if args.dataset else time.perf_counter() - t0
    traversal = args.traversal or next(iter(Dataset(dataset).traversals))
    rows = []
    for w in counts:
        row = ingest_with(w, dataset, traversal, root, args.preset, args.model, args.timeout)
        rows.append(row)
        print(f"{w} worker(s): {row['windows']} windows in {row['wall_s']:.1f} s = {row['windows_per_hour']:.0f} "
              f"windows/hour ({row['executor_s_per_window']:.2f} s of executor time per window; load "
              f"{row['load_average_before']['1m']:.1f} -> {row['load_average_after']['1m']:.1f})", flush=True)
    if len(rows) > 1:
        print(f"speed-up {rows[-1]['workers']} vs {rows[0]['workers']} workers: "
              f"{rows[-1]['windows_per_hour'] / rows[0]['windows_per_hour']:.2f}x")
    report = {"benchmark": "service_ingest", "command": command(), "machine": machine(),
              "params": {"preset": args.preset, "model": str(args.model) if args.model else "shipped",
                         "dataset": str(args.dataset) if args.dataset else
                         f"simulated: demo town, seed {args.seed}, {args.frames} frames, 320x180 cameras",
                         "traversal": traversal, "simulate_s": sim_s,
                         "path": "POST /v1/admin/maps/{map}/traversals with a dataset source; local pool"},
              "results": rows}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
